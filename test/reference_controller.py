"""The tension controller's step as it was before the lean rewrite (ad7b145's
``hardware/controller.py``, vectorised numpy in the most direct form): the reference the
driver's controller is tested equal to (test_controller.py)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from tendon_arm_ros.hardware.controller import ControllerConfig, ControlOutput
from tendon_arm_ros.hardware.protocol import N_CHANNELS


@dataclass
class ReferenceTensionController:
    """Stateful cascade controller; ``step`` is called once per STATE frame."""

    config: ControllerConfig
    compliance: np.ndarray = field(default=None)  # (9, 9) m/N
    x_ref: np.ndarray = field(init=False)
    t_ref: np.ndarray = field(init=False)
    velocity: np.ndarray = field(init=False)
    _last_counts: np.ndarray | None = field(init=False, default=None)
    _active: bool = field(init=False, default=False)
    #: counts of following error per newton held (a motor property: survives reset)
    load_following: np.ndarray = field(init=False)
    #: counts of following error per count/s of motor speed (drag and the D term)
    velocity_following: np.ndarray = field(init=False)
    _moments: np.ndarray = field(init=False)  # (5, 9): <tt>, <tv>, <vv>, <te>, <ve>

    # the following error is regressed on samples above this tension (N: a slack tendon
    # carries no load), forgetting with this time constant (s); the ridge ((counts/s)^2)
    # keeps gamma at 0 while the motor stands still, where only beta is seen
    LEARN_FLOOR_N: ClassVar[float] = 5.0
    LEARN_TIME_CONSTANT_S: ClassVar[float] = 0.5
    LEARN_VELOCITY_RIDGE: ClassVar[float] = 100.0

    def __post_init__(self) -> None:
        if self.compliance is None:
            self.compliance = np.eye(N_CHANNELS) * 1e-4
        self.load_following = np.zeros(N_CHANNELS)
        self.velocity_following = np.zeros(N_CHANNELS)
        self._moments = np.zeros((5, N_CHANNELS))
        self.reset()

    def reset(self) -> None:
        """Forget references and velocity (after a reconnect or a fault)."""
        self.x_ref = np.zeros(N_CHANNELS)
        self.t_ref = np.zeros(N_CHANNELS)
        self.velocity = np.zeros(N_CHANNELS)
        self._last_counts = None
        self._active = False

    def set_compliance(self, compliance: np.ndarray) -> None:
        c = np.asarray(compliance, dtype=float)
        if c.shape != (N_CHANNELS, N_CHANNELS) or not np.all(np.isfinite(c)):
            raise ValueError(f"compliance must be a finite {N_CHANNELS}x{N_CHANNELS} array")
        self.compliance = c

    def clip_command(self, tension_command: np.ndarray) -> np.ndarray:
        cfg = self.config
        return np.clip(tension_command, cfg.tension_min, cfg.tension_max)

    def step(self, counts: np.ndarray, tension: np.ndarray, tension_command: np.ndarray,
             dt: float, enabled: bool, tension_rate: np.ndarray | None = None
             ) -> ControlOutput:
        """One tick.  ``tension_rate`` (9,) N/s is the planned rate of ``tension_command``
        (the slope of the trajectory being executed; None or zeros for a constant command).
        """
        cfg = self.config
        counts = np.asarray(counts, dtype=float)
        tension = np.asarray(tension, dtype=float)
        dt = float(np.clip(dt, 1e-4, 0.05))
        if self._last_counts is None:
            self._last_counts = counts.copy()
        raw_v = (counts - self._last_counts) / dt
        alpha = 1.0 - np.exp(-2 * np.pi * cfg.velocity_filter_hz * dt)
        self.velocity += alpha * (raw_v - self.velocity)
        self._last_counts = counts.copy()
        over = tension > cfg.abort_tension
        if not enabled:
            # bumpless: the next enable starts from where the arm is
            self.x_ref = counts.copy()
            self.t_ref = np.clip(tension, cfg.tension_min, cfg.tension_max)
            self._active = False
            zeros = np.zeros(N_CHANNELS)
            return ControlOutput(zeros, self.t_ref.copy(), self.x_ref.copy(),
                                 np.zeros(N_CHANNELS, bool), over)
        if not self._active:
            self.x_ref = counts.copy()
            self.t_ref = np.clip(tension, cfg.tension_min, cfg.tension_max)
            self._active = True
        target = self.clip_command(tension_command)
        step_max = cfg.tension_rate_limit * dt
        gap = target - self.t_ref
        self.t_ref = self.t_ref + np.clip(gap, -step_max, step_max)
        rate = np.zeros(N_CHANNELS) if tension_rate is None else \
            self._feedforward_rate(tension_rate, tension_command, target, gap, step_max)
        drive = (self.t_ref - tension) / cfg.tension_time_constant + rate
        ref_velocity = self.compliance @ drive
        # a slack tendon to be tensioned: at least its own take-up rate
        own = np.diagonal(self.compliance) * drive
        ref_velocity = np.where((tension < 0.5) & (own > 0) & (own > ref_velocity), own,
                                ref_velocity)
        ref_velocity = np.clip(ref_velocity, -cfg.position_rate_limit, cfg.position_rate_limit)
        self.x_ref = self.x_ref + (ref_velocity / cfg.metres_per_count
                                   + self.load_following * rate) * dt
        max_err = cfg.max_following_error / cfg.metres_per_count
        self.x_ref = np.clip(self.x_ref, counts - max_err, counts + max_err)
        duty = cfg.kp * (self.x_ref - counts) - cfg.kd * self.velocity
        saturated = np.abs(duty) >= cfg.duty_limit
        following = self.x_ref - counts
        learn = (tension > self.LEARN_FLOOR_N) & ~saturated & \
            (np.abs(following) < 0.99 * max_err)  # not held at the anti-windup clamp
        if learn.any():
            self._learn_following(learn, tension, following, dt, max_err)
        duty = np.clip(duty, -cfg.duty_limit, cfg.duty_limit)
        return ControlOutput(duty, self.t_ref.copy(), self.x_ref.copy(), saturated, over)

    def _learn_following(self, learn: np.ndarray, tension: np.ndarray,
                         following: np.ndarray, dt: float, max_err: np.ndarray) -> None:
        """One recursive least-squares step of ``e = beta t + gamma v`` on the channels
        in ``learn`` (exponentially weighted moments, solved in closed form per channel)."""
        t, v, e = tension, self.velocity, following
        w = min(dt / self.LEARN_TIME_CONSTANT_S, 1.0)
        sample = np.stack([t * t, t * v, v * v, t * e, v * e])
        self._moments = np.where(learn, self._moments + w * (sample - self._moments),
                                 self._moments)
        tt, tv, vv, te, ve = self._moments
        vv = vv + self.LEARN_VELOCITY_RIDGE
        det = tt * vv - tv * tv
        ok = learn & (tt > self.LEARN_FLOOR_N ** 2) & (det > 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            beta = (vv * te - tv * ve) / det
            gamma = (tt * ve - tv * te) / det
        self.load_following = np.where(
            ok, np.clip(beta, 0.0, max_err / self.config.tension_max), self.load_following)
        self.velocity_following = np.where(ok, gamma, self.velocity_following)

    def _feedforward_rate(self, tension_rate, tension_command, target, gap, step_max
                          ) -> np.ndarray:
        """The planned rate where the setpoint really follows it: not where the command
        is clipped to the tension limits (the setpoint stands still there), nor where the
        setpoint is still slewing to catch up with the command (its rate is the slew limit,
        and feedback alone is the tested step response)."""
        cfg = self.config
        rate = np.nan_to_num(np.asarray(tension_rate, dtype=float), nan=0.0, posinf=0.0,
                             neginf=0.0)
        rate = np.clip(rate, -cfg.tension_rate_limit, cfg.tension_rate_limit)
        follows = (np.abs(gap) <= step_max) & (np.asarray(tension_command) == target)
        return np.where(follows, rate, 0.0)
