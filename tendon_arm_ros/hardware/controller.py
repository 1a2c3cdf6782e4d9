"""The driver's control law, vectorised over the nine channels (pure numpy).

Two nested loops per channel, as on the paper's arm (PD on encoder counts, tension
kept by force feedback):

* inner: PD on encoder counts, ``duty = kp (x_ref - x) - kd v``, saturated to
  ``+-duty_limit``;
* outer: the tension loop moves the position reference,
  ``dx_ref/dt = C (t_ref - t) / tau`` (metres per second), where ``C`` (9x9, m/N) is
  the tendon take-up compliance ``dx/dt`` of the arm plus the tendon spring.  With the
  plant ``t ~ C^-1 x`` this gives every tension mode the same first-order time
  constant ``tau`` although the tip tendons are ~50x softer than the base ones and
  the three tendons of a section are coupled through the section's compression.
* feedforward: while a trajectory runs, the planned tension rate ``r = dt_plan/dt``
  (N/s) moves the reference by the take-up the plan itself needs, ``C r``, plus the
  growth of the inner loop's own following error: holding a tension ``t`` takes a duty
  proportional to ``t``, so the PD loop stands ``beta t`` counts behind its reference.
  ``beta`` (counts/N, a property of the motor: torque per duty against the PD gain) is
  learned per channel by recursive least squares of the following error on the tension
  and the encoder velocity, ``e = beta t + gamma v`` (``gamma``: viscous drag and the D
  term), with exponential forgetting, from every unsaturated sample above a floor:
  while moving as well as holding, so that the first ramp after enable already has it.
  Unlearned, the feedback must supply ``beta r`` and the tension trails the plan by
  ``beta tau / C`` (about 30 ms on the base tendons).  The feedback term then only
  corrects errors, and along a ramp the tension follows the plan in time instead of
  ``tau`` behind it.

Setpoints are limited: ``t_ref`` is clipped to [tension_min, tension_max] (the minimum
keeps tendons from going slack, the maximum is never commanded) and slews at most
``tension_rate_limit``; the reference velocity is clipped to ``position_rate_limit``
and the following error to ``max_following_error`` (anti-windup when a motor stalls
or saturates).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from .protocol import N_CHANNELS
from .sensor_calibration import channel_array

try:  # the compiled tick (hardware/_kernel.pyx), where it was built
    from . import _kernel
except ImportError:
    _kernel = None


def compiled_kernel_available() -> bool:
    """The compiled kernel was built (setup.py: where Cython and a C compiler are)."""
    return _kernel is not None


@dataclass(frozen=True)
class ControllerConfig:
    kp: np.ndarray                      # duty per count
    kd: np.ndarray                      # duty per (count/s)
    metres_per_count: np.ndarray        # (9,)
    tension_min: np.ndarray             # N, minimum pretension held while enabled
    tension_max: np.ndarray             # N, never commanded above
    abort_tension: np.ndarray           # N, measured above this -> fault (motors off)
    tension_time_constant: float = 0.08  # s, tau of the outer loop
    tension_rate_limit: float = 400.0   # N/s slew of the tension setpoint
    position_rate_limit: float = 0.5    # m/s of the position reference
    max_following_error: float = 0.01   # m, |x_ref - x| clamp (kp * this > 1: full duty)
    duty_limit: float = 1.0
    velocity_filter_hz: float = 100.0

    @classmethod
    def from_values(cls, **values) -> ControllerConfig:
        arrays = {"kp": True, "kd": False, "metres_per_count": True, "tension_min": False,
                  "tension_max": True, "abort_tension": True}
        out = {}
        for name, positive in arrays.items():
            out[name] = channel_array(values.pop(name), name, positive=positive)
        if np.any(out["kd"] < 0) or np.any(out["tension_min"] < 0):
            raise ValueError("kd and tension_min must be >= 0")
        if np.any(out["tension_min"] >= out["tension_max"]):
            raise ValueError("tension_min must be below tension_max on every channel")
        if np.any(out["abort_tension"] <= out["tension_max"]):
            raise ValueError("abort_tension must be above tension_max on every channel")
        cfg = cls(**out, **{k: float(v) for k, v in values.items()})
        for name in ("tension_time_constant", "tension_rate_limit", "position_rate_limit",
                     "max_following_error", "velocity_filter_hz"):
            if not getattr(cfg, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(cfg, name)}")
        if not 0 < cfg.duty_limit <= 1:
            raise ValueError(f"duty_limit must be in (0, 1], got {cfg.duty_limit}")
        return cfg


@dataclass(frozen=True)
class ControlOutput:
    duty: np.ndarray              # (9,) in [-duty_limit, duty_limit]
    tension_setpoint: np.ndarray  # (9,) N, the rate-limited setpoint in force
    position_reference: np.ndarray  # (9,) counts
    saturated: np.ndarray         # (9,) bool, duty at its limit
    over_limit: np.ndarray        # (9,) bool, measured tension above abort_tension


@dataclass
class TensionController:
    """Stateful cascade controller; ``step`` is called once per STATE frame."""

    config: ControllerConfig
    compliance: np.ndarray = field(default=None)  # (9, 9) m/N
    #: run :meth:`step` compiled (hardware/_kernel.pyx): None = where it was built; False =
    #: the pure-Python step (the reference the compiled one is tested equal to)
    compiled: bool | None = None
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
    #: a tendon measured below this (N) is slack (_slack_take_up)
    SLACK_N: ClassVar[float] = 0.5

    def __post_init__(self) -> None:
        if self.compliance is None:
            self.compliance = np.eye(N_CHANNELS) * 1e-4
        self.load_following = np.zeros(N_CHANNELS)
        self.velocity_following = np.zeros(N_CHANNELS)
        self._moments = np.zeros((5, N_CHANNELS))
        # the configuration's constants, computed once (step runs at 1 kHz)
        cfg = self.config
        self._max_err = cfg.max_following_error / cfg.metres_per_count
        self._learn_bound = self._max_err / cfg.tension_max
        self._alpha_dt = math.nan  # the dt the velocity filter's gain was computed for
        self._alpha = 0.0
        if self.compiled is None:
            self.compiled = _kernel is not None
        elif self.compiled and _kernel is None:
            raise RuntimeError("the compiled kernel is not built (setup.py: Cython and a C "
                               "compiler); compiled=None runs the pure-Python step")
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

    def _slack_take_up(self, ref_velocity: np.ndarray, drive: np.ndarray,
                       slack: np.ndarray) -> np.ndarray:
        """A slack tendon (measured below ``SLACK_N``) that is to be tensioned is taken up
        at least at its own rate, ``C_ii drive_i``: the take-up model's coupling to its
        section (the others' tensions bend the arm and move its path) holds for a taut
        tendon, and for a slack one it can cancel the take-up.  Without this floor, after
        a stall fault a freed tendon stayed slack for seconds at the pretension while its
        siblings, above it, could not unwind (their coupling to it), and the sections
        chattered between 0 and 5 N (8 N in a starved run)."""
        own = np.diagonal(self.compliance) * drive
        lift = slack & (own > 0) & (own > ref_velocity)
        return np.where(lift, own, ref_velocity) if np.count_nonzero(lift) else ref_velocity

    def clip_command(self, tension_command: np.ndarray) -> np.ndarray:
        """The command within [tension_min, tension_max] (the limits are never left)."""
        cfg = self.config
        return np.minimum(np.maximum(tension_command, cfg.tension_min), cfg.tension_max)

    def step(self, counts: np.ndarray, tension: np.ndarray, tension_command: np.ndarray,
             dt: float, enabled: bool, tension_rate: np.ndarray | None = None
             ) -> ControlOutput:
        """One tick.  ``tension_rate`` (9,) N/s is the planned rate of ``tension_command``
        (the slope of the trajectory being executed; None or zeros for a constant command).

        Written for its rate (1 kHz on nine channels): every operation is one numpy call
        on the (9,) arrays, none of the slow generic helpers (``np.clip``, ``np.where``),
        and arrays handed out are never written to afterwards (no copies).  Equal to the
        direct form (test/reference_controller.py; test_controller.py checks it).  The
        compiled kernel, where it runs, is this arithmetic in C (tested equal to it).
        """
        if self.compiled:
            return ControlOutput(*_kernel.controller_step(
                self, counts, tension, tension_command, float(dt), enabled, tension_rate))
        cfg = self.config
        counts = np.array(counts, dtype=float)  # a copy: kept as the last counts
        tension = np.asarray(tension, dtype=float)
        dt = min(max(float(dt), 1e-4), 0.05)
        last = self._last_counts if self._last_counts is not None else counts
        if dt != self._alpha_dt:
            self._alpha_dt = dt
            self._alpha = 1.0 - np.exp(-2 * np.pi * cfg.velocity_filter_hz * dt)
        self.velocity = self.velocity + self._alpha * ((counts - last) / dt - self.velocity)
        self._last_counts = counts
        over = tension > cfg.abort_tension
        if not enabled or not self._active:
            # bumpless: the next enable starts from where the arm is
            self.x_ref = counts
            self.t_ref = self.clip_command(tension)
            self._active = enabled
            if not enabled:
                zeros = np.zeros(N_CHANNELS)
                return ControlOutput(zeros, self.t_ref, self.x_ref,
                                     np.zeros(N_CHANNELS, bool), over)
        target = self.clip_command(tension_command)
        step_max = cfg.tension_rate_limit * dt
        gap = target - self.t_ref
        self.t_ref = self.t_ref + np.minimum(np.maximum(gap, -step_max), step_max)
        drive = (self.t_ref - tension) / cfg.tension_time_constant
        rate = None
        if tension_rate is not None and np.count_nonzero(tension_rate):
            rate = self._feedforward_rate(tension_rate, tension_command, target, gap, step_max)
            drive += rate
        ref_velocity = self.compliance @ drive
        slack = tension < self.SLACK_N
        if np.count_nonzero(slack):
            ref_velocity = self._slack_take_up(ref_velocity, drive, slack)
        limit = cfg.position_rate_limit
        ref_velocity = np.minimum(np.maximum(ref_velocity, -limit), limit)
        advance = ref_velocity / cfg.metres_per_count
        if rate is not None:
            advance += self.load_following * rate
        max_err = self._max_err
        x_ref = self.x_ref + advance * dt
        self.x_ref = x_ref = np.minimum(np.maximum(x_ref, counts - max_err), counts + max_err)
        following = x_ref - counts
        duty = cfg.kp * following - cfg.kd * self.velocity
        saturated = np.abs(duty) >= cfg.duty_limit
        learn = tension > self.LEARN_FLOOR_N
        if np.count_nonzero(learn):
            learn &= ~saturated & (np.abs(following) < 0.99 * max_err)  # not at the clamp
            if np.count_nonzero(learn):
                self._learn_following(learn, tension, following, dt)
        duty = np.minimum(np.maximum(duty, -cfg.duty_limit), cfg.duty_limit)
        return ControlOutput(duty, self.t_ref, x_ref, saturated, over)

    def _learn_following(self, learn: np.ndarray, tension: np.ndarray,
                         following: np.ndarray, dt: float) -> None:
        """One recursive least-squares step of ``e = beta t + gamma v`` on the channels
        in ``learn`` (exponentially weighted moments, solved in closed form per channel)."""
        t, v, e = tension, self.velocity, following
        w = min(dt / self.LEARN_TIME_CONSTANT_S, 1.0)
        m = self._moments
        sample = np.array([t * t, t * v, v * v, t * e, v * e])
        np.copyto(m, m + w * (sample - m), where=learn)
        tt, tv, vv, te, ve = m
        vv = vv + self.LEARN_VELOCITY_RIDGE
        det = tt * vv - tv * tv
        ok = learn & (tt > self.LEARN_FLOOR_N ** 2) & (det > 0)
        if not np.count_nonzero(ok):
            return
        beta = np.divide(vv * te - tv * ve, det, out=np.zeros(N_CHANNELS), where=ok)
        gamma = np.divide(tt * ve - tv * te, det, out=np.zeros(N_CHANNELS), where=ok)
        beta = np.minimum(np.maximum(beta, 0.0), self._learn_bound)
        self.load_following = np.where(ok, beta, self.load_following)
        self.velocity_following = np.where(ok, gamma, self.velocity_following)

    def _feedforward_rate(self, tension_rate, tension_command, target, gap, step_max
                          ) -> np.ndarray:
        """The planned rate where the setpoint really follows it: not where the command
        is clipped to the tension limits (the setpoint stands still there), nor where the
        setpoint is still slewing to catch up with the command (its rate is the slew limit,
        and feedback alone is the tested step response)."""
        cfg = self.config
        rate = np.asarray(tension_rate, dtype=float)
        if np.count_nonzero(np.isfinite(rate)) != rate.size:
            rate = np.nan_to_num(rate, nan=0.0, posinf=0.0, neginf=0.0)
        limit = cfg.tension_rate_limit
        rate = np.minimum(np.maximum(rate, -limit), limit)
        follows = (np.abs(gap) <= step_max) & (np.asarray(tension_command) == target)
        return rate * follows


def take_up_compliance(tendon_lengths_fn, tensions: np.ndarray, tendon_stiffness: np.ndarray,
                       step: float = 0.5) -> np.ndarray:
    """``dx/dt`` (9x9, m/N): tendon take-up needed per newton, arm plus tendon spring.

    ``tendon_lengths_fn(T (M, 9)) -> (M, 9)`` path lengths; a forward difference of
    ``step`` newtons (tensions are never negative) over all nine channels in one call.
    """
    t = np.maximum(np.asarray(tensions, dtype=float), 0.0)
    probes = np.vstack([t, t + step * np.eye(N_CHANNELS)])
    lengths = np.asarray(tendon_lengths_fn(probes))
    dl_dt = (lengths[1:] - lengths[0]).T / step  # column j: d lengths / d t_j
    return -dl_dt + np.diag(1.0 / np.asarray(tendon_stiffness, dtype=float))


def interpolate_efforts(times: np.ndarray, efforts: np.ndarray, t: float) -> np.ndarray:
    """Linear interpolation of a (N, 9) effort trajectory at time ``t`` (held at the ends)."""
    times = np.asarray(times, dtype=float)
    if t <= times[0]:
        return efforts[0].copy()
    if t >= times[-1]:
        return efforts[-1].copy()
    k = int(np.searchsorted(times, t, side="right"))
    w = (t - times[k - 1]) / (times[k] - times[k - 1])
    return (1 - w) * efforts[k - 1] + w * efforts[k]
