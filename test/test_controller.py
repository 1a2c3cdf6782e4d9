"""The cascade tension controller: step responses, saturation, limits, interpolation."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tendon_arm_ros import sim
from tendon_arm_ros.hardware.controller import (
    ControllerConfig,
    TensionController,
    interpolate_efforts,
    take_up_compliance,
)
from tendon_arm_ros.hardware.defaults import DRIVER_DEFAULTS, METRES_PER_COUNT
from tendon_arm_ros.model import kinematics as kin
from tendon_arm_ros.model.arm_file import load_arm

ARM = load_arm()


def _config(**over) -> ControllerConfig:
    values = dict(kp=DRIVER_DEFAULTS["kp"], kd=DRIVER_DEFAULTS["kd"],
                  metres_per_count=METRES_PER_COUNT, tension_min=2.0, tension_max=300.0,
                  abort_tension=330.0)
    values.update(over)
    return ControllerConfig.from_values(**values)


def _closed_loop(command, seconds: float = 1.2, delay_ticks: int = 2,
                 config: ControllerConfig | None = None, rate=None):
    """The controller on the simulated plant (no serial): true tension history (N, 9).

    ``command`` is a (9,) constant or a function of the time (s) giving the (9,)
    command; ``rate`` likewise the planned tension rate handed to the controller."""
    provider = sim.ModelShapeProvider(ARM)
    plant = sim.TendonPlant(provider)
    ctl = TensionController(config or _config())
    stiffness = np.full(9, 2e4)
    pipeline = [np.zeros(9)] * delay_ticks  # frames in flight on the link
    history, duties = [], []
    for k in range(int(seconds * 1000)):
        if k % 10 == 0:
            plant.set_shape(provider.solve(plant.tension))
        if k % 20 == 0:
            ctl.set_compliance(take_up_compliance(lambda t: kin.tendon_lengths(ARM, t),
                                                  ctl.t_ref, stiffness))
        counts = np.floor(plant.angle / (2 * np.pi) * 16384)
        now = k * 1e-3
        cmd = command(now) if callable(command) else command
        planned_rate = rate(now) if callable(rate) else rate
        out = ctl.step(counts, plant.tension, cmd, 1e-3, True, tension_rate=planned_rate)
        pipeline.append(out.duty)
        plant.step(pipeline.pop(0), 1e-3)
        history.append(plant.tension.copy())
        duties.append(out.duty)
    return np.array(history), np.array(duties)


def _settle_time(history: np.ndarray, command: np.ndarray) -> np.ndarray:
    tol = np.maximum(0.02 * command, 0.2)
    outside = np.abs(history - command) > tol
    return np.array([(np.flatnonzero(outside[:, i]).max() + 1) * 1e-3
                     if outside[:, i].any() else 0.0 for i in range(9)])


def test_step_response_settles_on_all_nine_channels() -> None:
    command = np.array([40, 10, 25, 15, 30, 5, 8, 12, 20.0])
    history, _ = _closed_loop(command)
    settle = _settle_time(history, command)
    assert np.all(settle < 1.0), f"settle times {settle}"
    overshoot = (history.max(axis=0) - command) / command
    assert np.all(overshoot < 0.10), f"overshoot {overshoot}"


def test_tolerates_link_latency() -> None:
    command = np.full(9, 20.0)
    history, _ = _closed_loop(command, delay_ticks=8)
    assert np.all(_settle_time(history, command) < 1.0)


# a planned trajectory: hold, ramp the nine tendons in different directions, hold
_RAMP_START, _RAMP_END = 1.0, 2.0  # after a hold: the loop learns its load following
_RAMP_FROM = np.array([20, 60, 20, 30, 10, 40, 8, 25, 15.0])
_RAMP_TO = np.array([70, 20, 45, 5, 50, 40, 30, 5, 35.0])


def _ramp(now: float) -> np.ndarray:
    u = np.clip((now - _RAMP_START) / (_RAMP_END - _RAMP_START), 0.0, 1.0)
    return _RAMP_FROM + u * (_RAMP_TO - _RAMP_FROM)


def _ramp_rate(now: float) -> np.ndarray:
    inside = _RAMP_START <= now < _RAMP_END
    return (_RAMP_TO - _RAMP_FROM) / (_RAMP_END - _RAMP_START) * inside


def _lag_s(history: np.ndarray, plan, window: tuple[float, float]) -> float:
    """The time shift that best aligns the measured tensions with the plan in ``window``."""
    times = np.arange(len(history)) * 1e-3
    sel = (times >= window[0]) & (times <= window[1])
    lags = np.arange(0.0, 0.2, 1e-3)
    errors = [np.sqrt(np.mean((history[sel] - np.array([plan(t - lag) for t in times[sel]]))
                              ** 2)) for lag in lags]
    return float(lags[int(np.argmin(errors))])


def test_feedforward_follows_a_ramp_in_time() -> None:
    """Without the planned rate the loop trails a ramp by about its time constant; with it
    the tensions follow the plan in time, within a fraction of a newton mid-ramp."""
    window = (_RAMP_START + 0.25, _RAMP_END)
    times = np.arange(int(2.4 * 1000)) * 1e-3
    plan = np.array([_ramp(t) for t in times])
    mid = (times >= window[0]) & (times <= window[1])
    lagging, _ = _closed_loop(_ramp, seconds=2.4)
    following, _ = _closed_loop(_ramp, seconds=2.4, rate=_ramp_rate)
    lag_without, lag_with = _lag_s(lagging, _ramp, window), _lag_s(following, _ramp, window)
    error_without = np.abs(lagging[mid] - plan[mid]).max()
    error_with = np.abs(following[mid] - plan[mid]).max()
    assert lag_without > 0.06, f"feedback alone lags {lag_without} s"
    assert lag_with <= 0.01, f"with feedforward the tensions still lag {lag_with} s"
    assert error_with < 0.15 * error_without, (error_with, error_without)
    assert error_with < 0.6, f"mid-ramp error with feedforward {error_with} N"
    # and it does not overshoot where the ramp stops
    settle = _settle_time(following, _RAMP_TO)
    assert np.all(settle < _RAMP_END + 0.3), f"settle times {settle}"
    overshoot = np.abs(following[times > _RAMP_END] - _RAMP_TO).max()
    assert overshoot < 2.0, f"{overshoot} N past the end of the ramp"


def test_feedforward_ignored_where_the_command_is_clipped_or_slewing() -> None:
    cfg = _config(tension_rate_limit=100.0)
    fed, plain = TensionController(cfg), TensionController(cfg)
    for ctl in (fed, plain):
        ctl.set_compliance(np.eye(9) * 1e-4)
        ctl.step(np.zeros(9), np.full(9, 10.0), np.full(9, 10.0), 1e-3, True)
    # channels 0-2 ask for more than tension_max, 3-5 jump far (the setpoint slews),
    # 6-8 follow the plan: only those get the feedforward
    command = np.r_[np.full(3, 400.0), np.full(3, 200.0), np.full(3, 10.05)]
    rate = np.full(9, 50.0)
    a = fed.step(np.zeros(9), np.full(9, 10.0), command, 1e-3, True, tension_rate=rate)
    b = plain.step(np.zeros(9), np.full(9, 10.0), command, 1e-3, True)
    moved = a.position_reference - b.position_reference
    np.testing.assert_allclose(moved[:6], 0.0, atol=1e-12)
    assert np.all(moved[6:] > 0)
    # a non-finite rate is no feedforward, never a non-finite duty
    bad = fed.step(np.zeros(9), np.full(9, 10.0), command, 1e-3, True,
                   tension_rate=np.full(9, np.nan))
    assert np.all(np.isfinite(bad.duty))


def test_duty_saturates() -> None:
    ctl = TensionController(_config(duty_limit=0.6))
    out = ctl.step(np.zeros(9), np.zeros(9), np.full(9, 10.0), 1e-3, True)
    for _ in range(500):  # the reference runs ahead of a motor that does not move
        out = ctl.step(np.zeros(9), np.zeros(9), np.full(9, 300.0), 1e-3, True)
    assert np.all(np.abs(out.duty) <= 0.6) and out.saturated.all()


def test_disabled_gives_zero_duty_and_bumpless_enable() -> None:
    ctl = TensionController(_config())
    counts = np.arange(9) * 100.0
    out = ctl.step(counts, np.full(9, 5.0), np.full(9, 50.0), 1e-3, False)
    assert np.all(out.duty == 0)
    out = ctl.step(counts, np.full(9, 5.0), np.full(9, 50.0), 1e-3, True)
    # the first enabled step starts from the measured state: tiny duty, not a jump
    assert np.all(np.abs(out.duty) < 0.05)
    np.testing.assert_allclose(out.tension_setpoint, 5.0 + 400.0 * 1e-3)


def test_setpoint_rate_limited_and_clipped() -> None:
    ctl = TensionController(_config(tension_rate_limit=100.0))
    ctl.step(np.zeros(9), np.full(9, 2.0), np.full(9, 2.0), 1e-3, True)
    for _ in range(100):
        out = ctl.step(np.zeros(9), np.full(9, 2.0), np.full(9, 1e6), 1e-3, True)
    np.testing.assert_allclose(out.tension_setpoint, 2.0 + 100 * 100.0 * 1e-3)
    for _ in range(5000):
        out = ctl.step(np.zeros(9), np.full(9, 2.0), np.full(9, 1e6), 1e-3, True)
    assert np.all(out.tension_setpoint <= 300.0)
    out = ctl.step(np.zeros(9), np.full(9, 2.0), np.zeros(9), 1.0, True)
    assert np.all(out.tension_setpoint >= 2.0)  # the pretension floor


def test_over_limit_flagged() -> None:
    ctl = TensionController(_config())
    out = ctl.step(np.zeros(9), np.r_[np.full(8, 10.0), 331.0], np.full(9, 10.0), 1e-3, True)
    assert out.over_limit.tolist() == [False] * 8 + [True]


@settings(max_examples=60, deadline=None)
@given(st.lists(st.lists(st.floats(allow_nan=True, allow_infinity=True),
                         min_size=9, max_size=9), min_size=1, max_size=30),
       st.lists(st.floats(-500, 500), min_size=9, max_size=9),
       st.floats(1e-5, 0.2))
def test_limits_never_exceeded_under_random_commands(commands, tensions, dt) -> None:
    cfg = _config()
    ctl = TensionController(cfg)
    counts = np.zeros(9)
    for c in commands:
        cmd = np.nan_to_num(np.asarray(c), nan=0.0, posinf=1e9, neginf=-1e9)
        # the raw values as a planned rate: NaN, inf and huge rates included
        out = ctl.step(counts, np.asarray(tensions), cmd, dt, True, tension_rate=np.asarray(c))
        assert np.all(np.isfinite(out.duty))
        assert np.all(np.abs(out.duty) <= cfg.duty_limit)
        assert np.all(out.tension_setpoint <= cfg.tension_max)
        assert np.all(out.tension_setpoint >= cfg.tension_min)
        assert np.all(np.abs(out.position_reference - counts)
                      <= cfg.max_following_error / cfg.metres_per_count + 1e-6)
        counts = counts + out.duty * 50


@pytest.mark.parametrize("bad, message", [
    ({"tension_min": 400.0}, "tension_min must be below"),
    ({"abort_tension": 100.0}, "abort_tension must be above"),
    ({"kp": [1.0] * 8}, "expected 1 or 9 values"),
    ({"kp": [float("nan")] * 9}, "finite"),
    ({"tension_time_constant": 0.0}, "tension_time_constant must be > 0"),
    ({"duty_limit": 2.0}, "duty_limit"),
])
def test_config_rejected_with_reason(bad, message) -> None:
    with pytest.raises(ValueError, match=message):
        _config(**bad)


def test_compliance_is_positive_and_couples_a_section() -> None:
    c = take_up_compliance(lambda t: kin.tendon_lengths(ARM, t), np.full(9, 10.0),
                           np.full(9, 2e4))
    assert np.all(np.diag(c) > 0)
    assert np.all(np.linalg.eigvalsh(0.5 * (c + c.T)) > 0)
    # the tip tendons share the tip's compression: strongly coupled
    assert c[6, 7] > 0.3 * c[6, 6]


def test_interpolate_efforts() -> None:
    times = np.array([0.0, 1.0, 3.0])
    efforts = np.array([np.zeros(9), np.full(9, 10.0), np.full(9, 30.0)])
    np.testing.assert_allclose(interpolate_efforts(times, efforts, -1.0), 0.0)
    np.testing.assert_allclose(interpolate_efforts(times, efforts, 0.5), 5.0)
    np.testing.assert_allclose(interpolate_efforts(times, efforts, 2.0), 20.0)
    np.testing.assert_allclose(interpolate_efforts(times, efforts, 9.0), 30.0)


def _follow_plan(times: np.ndarray, efforts: np.ndarray, feedforward: bool,
                 seconds: float) -> tuple[np.ndarray, np.ndarray]:
    """Execute a tension trajectory with the controller on the simulated plant, as the
    driver does (linear interpolation, the segment's slope as the planned rate); the
    plant's tip (its quasi-static shape) at every millisecond."""
    provider = sim.ModelShapeProvider(ARM)
    plant = sim.TendonPlant(provider)
    ctl = TensionController(_config())
    pipeline = [np.zeros(9)] * 2
    tips, stamps = [], []
    for k in range(int(seconds * 1000)):
        now = k * 1e-3
        if k % 10 == 0:
            shape = provider.solve(plant.tension)
            plant.set_shape(shape)
        if k % 20 == 0:
            ctl.set_compliance(take_up_compliance(lambda t: kin.tendon_lengths(ARM, t),
                                                  ctl.t_ref, np.full(9, 2e4)))
        command = interpolate_efforts(times, efforts, now)
        rate = None
        if feedforward:
            seg = int(np.searchsorted(times, now, side="right"))
            inside = 0 < seg < len(times)
            rate = (efforts[seg] - efforts[seg - 1]) / (times[seg] - times[seg - 1]) \
                if inside else np.zeros(9)
        counts = np.floor(plant.angle / (2 * np.pi) * 16384)
        out = ctl.step(counts, plant.tension, command, 1e-3, True, tension_rate=rate)
        pipeline.append(out.duty)
        plant.step(pipeline.pop(0), 1e-3)
        if k % 10 == 0:
            tips.append(shape.tip_position)
            stamps.append(now)
    return np.array(stamps), np.array(tips)


def test_the_tip_follows_a_planned_line_in_time_with_feedforward() -> None:
    """The paper's line at 0.15 m/s, planned by the IK and timed like the ik node does:
    with feedforward the tip is where the plan says at the waypoint times (the residue is
    the 10 ms shape update of the simulated arm); feedback alone trails by ~0.1 s."""
    from tendon_arm_ros.model.ik import IKSolver
    from tendon_arm_ros.model.task_paths import straight_line
    from tendon_arm_ros.model.timing import time_parameterise

    W = straight_line((-0.05, 0.35, -1.25), (0.2, 0.0, -1.3), 40)
    path = IKSolver(ARM, tension_min=2.0, tension_max=250.0).solve_path(W)
    assert path.all_converged
    times = time_parameterise(path.tip_positions, 0.15, 1.0, tensions=path.tensions,
                              tension_rate=60.0)
    # start from the first point, held (as the driver's ramp to points[0] leaves it)
    times = np.r_[0.0, times]
    efforts = np.vstack([path.tensions[:1], path.tensions])
    seconds = times[-1] + 0.3
    errors = {}
    for ff in (False, True):
        stamps, tips = _follow_plan(times, efforts, ff, seconds)
        at = np.stack([np.interp(times[2:], stamps, tips[:, k]) for k in range(3)], axis=1)
        errors[ff] = float(np.sqrt(np.mean(np.sum((at - path.tip_positions[1:]) ** 2,
                                                  axis=1))))
    assert errors[True] < 0.25 * errors[False], errors
    assert errors[True] < 2e-3, errors  # m RMS at the waypoint times


def test_velocity_estimate_is_a_first_order_low_pass() -> None:
    """The encoder velocity behind the D term: a steady count rate is approached from
    below without overshoot, as exp(-2 pi f t) (the filter's exact discrete form)."""
    cfg = _config()
    ctl = TensionController(cfg)
    rate, dt = 1000.0, 1e-3  # counts per second
    tension = np.full(9, 10.0)
    estimates = []
    for k in range(200):
        ctl.step(np.full(9, rate * k * dt), tension, tension, dt, True)
        estimates.append(ctl.velocity[0])
    est = np.array(estimates)
    assert np.all(np.diff(est) >= -1e-9) and est.max() <= rate * (1 + 1e-12)
    t = np.arange(200) * dt  # the first tick has no previous count: rate 0 until then
    np.testing.assert_allclose(est, rate * (1 - np.exp(-2 * np.pi * cfg.velocity_filter_hz
                                                         * t)), rtol=1e-9, atol=1e-9)


def test_learned_load_following_stays_within_the_following_error() -> None:
    """The load-following gain learned while a tension is held never asks more than the
    maximum following error at the tension limit, however far the motor lags."""
    cfg = _config()
    ctl = TensionController(cfg)
    counts, tension = np.zeros(9), np.full(9, 10.0)
    ctl.step(counts, tension, tension, 1e-3, True)  # enabled: t_ref = 10 N, x_ref = counts
    ctl.x_ref = counts + 1500.0  # the motor lags its reference (duty 0.75: not saturated)
    for _ in range(3000):
        ctl.step(counts, tension, tension, 1e-3, True)
    bound = cfg.max_following_error / cfg.metres_per_count / cfg.tension_max
    assert np.all(ctl.load_following <= bound * (1 + 1e-12))
    assert np.all(ctl.load_following >= 0.99 * bound)  # it did learn, up to the bound


def test_feedforward_follows_the_first_ramp_after_enable_without_a_hold() -> None:
    """The load following is learned while moving too: a ramp that starts right after
    enable, from pretension (below the learning floor: nothing to learn there), is
    followed in time in its second half; learned only while held, it trailed by
    ``beta tau / C``, about 30 ms on the base tendons."""
    start, end = 0.1, 1.6
    low = np.full(9, 2.0)
    high = np.array([120, 80, 60, 90, 40, 70, 30, 45, 25.0])

    def plan(now: float) -> np.ndarray:
        return low + np.clip((now - start) / (end - start), 0.0, 1.0) * (high - low)

    def plan_rate(now: float) -> np.ndarray:
        return (high - low) / (end - start) * (start <= now < end)

    history, _ = _closed_loop(plan, seconds=end + 0.3, rate=plan_rate)
    lag = _lag_s(history, plan, (0.5 * (start + end), end))
    assert lag <= 0.01, f"the first ramp's tensions lag the plan by {lag} s"


def test_the_controller_equals_its_direct_form() -> None:
    """The 1 kHz controller (written for its rate) gives exactly what the direct numpy
    form gives (test/reference_controller.py, the controller before the rewrite), step by
    step, on the simulated plant under a random mix of what the driver hands it: step
    commands inside and outside the limits, planned rates (some beyond the rate limit,
    one not finite), disabled spells, dt jitter and compliance updates.  Every branch is
    visited: clipped commands, slewing, feedforward, saturation, learning, disabled."""
    from reference_controller import ReferenceTensionController

    rng = np.random.default_rng(26)
    provider = sim.ModelShapeProvider(ARM)
    plant = sim.TendonPlant(provider)
    fast = TensionController(_config(), compiled=False)
    reference = ReferenceTensionController(_config())
    stiffness = np.full(9, 2e4)
    command, rate, enabled = np.full(9, 2.0), None, True
    seen = {"learned": False, "saturated": False, "clipped": False, "rate": False,
            "disabled": False}
    for k in range(3000):
        if k % 10 == 0:
            plant.set_shape(provider.solve(plant.tension))
        if k % 20 == 0:
            c = take_up_compliance(lambda t: kin.tendon_lengths(ARM, t), fast.t_ref, stiffness)
            fast.set_compliance(c)
            reference.set_compliance(c)
        if k % 150 == 0:
            command = rng.uniform(0.0, 40.0, 9)
            if rng.random() < 0.3:  # one beyond the cap or below the floor
                command[rng.integers(9)] = rng.choice([-5.0, 0.5, 320.0])
            seen["clipped"] |= bool(np.any((command < 2.0) | (command > 300.0)))
            rate = None if rng.random() < 0.3 else rng.uniform(-600.0, 600.0, 9)
            if rate is not None and rng.random() < 0.2:
                rate[rng.integers(9)] = np.nan
            enabled = rng.random() > 0.15
        counts = np.floor(plant.angle / (2 * np.pi) * 16384)
        tension = plant.tension + rng.normal(0.0, 0.03, 9)
        dt = 1e-3 * (1.0 + (rng.random() < 0.05) * rng.integers(1, 30))
        a = fast.step(counts, tension, command, dt, enabled, tension_rate=rate)
        b = reference.step(counts, tension, command, dt, enabled, tension_rate=rate)
        for name in ("duty", "tension_setpoint", "position_reference", "saturated",
                     "over_limit"):
            assert np.array_equal(getattr(a, name), getattr(b, name)), (k, name)
        for name in ("x_ref", "t_ref", "velocity", "load_following", "velocity_following",
                     "_moments"):
            assert np.array_equal(getattr(fast, name), getattr(reference, name)), (k, name)
        plant.step(a.duty, dt)
        seen["learned"] |= bool(np.any(fast.load_following > 0))
        seen["saturated"] |= bool(a.saturated.any())
        seen["rate"] |= rate is not None and enabled
        seen["disabled"] |= not enabled
    assert all(seen.values()), seen


def test_the_compiled_kernel_is_built() -> None:
    """scripts/setup.sh (pip install) builds hardware/_kernel.pyx: the driver runs it."""
    from tendon_arm_ros.hardware.controller import compiled_kernel_available

    assert compiled_kernel_available(), "hardware/_kernel.pyx was not built (setup.py)"
    assert TensionController(_config()).compiled


def test_the_compiled_step_equals_the_python_step() -> None:
    """The compiled step (hardware/_kernel.pyx) against the pure-Python step, its
    reference, under the same random mix as above, both fed the same inputs each step.
    Everything that does not pass through the 9x9 compliance product is equal bit for
    bit (the setpoint, the velocity, the saturation and over-limit flags); what does (the
    duty, the position reference, the learned following) agrees to rounding: numpy hands
    the product to BLAS, which sums in an order of its own."""
    rng = np.random.default_rng(26)
    provider = sim.ModelShapeProvider(ARM)
    plant = sim.TendonPlant(provider)
    compiled = TensionController(_config(), compiled=True)
    python = TensionController(_config(), compiled=False)
    stiffness = np.full(9, 2e4)
    command, rate, enabled = np.full(9, 2.0), None, True
    seen = {"learned": False, "saturated": False, "clipped": False, "rate": False,
            "disabled": False, "non-finite rate": False, "at the cap": False}
    for k in range(3000):
        if k % 10 == 0:
            plant.set_shape(provider.solve(plant.tension))
        if k % 20 == 0:
            c = take_up_compliance(lambda t: kin.tendon_lengths(ARM, t), python.t_ref,
                                   stiffness)
            compiled.set_compliance(c)
            python.set_compliance(c)
        if k % 150 == 0:
            command = rng.uniform(0.0, 40.0, 9)
            if rng.random() < 0.4:  # one beyond the cap, one below the floor
                high, low = rng.choice(9, 2, replace=False)
                command[high], command[low] = 320.0, rng.choice([-5.0, 0.5])
                seen["clipped"] = True
            rate = None if rng.random() < 0.3 else rng.uniform(-600.0, 600.0, 9)
            if rate is not None and (rng.random() < 0.2 or not seen["non-finite rate"]):
                rate[rng.integers(9)] = rng.choice([np.nan, np.inf])
                seen["non-finite rate"] = True
            enabled = rng.random() > 0.15
            if 1200 <= k < 2400:  # long enough at 400 N/s for the setpoint to reach the cap
                command[0], enabled = 320.0, True
        counts = np.floor(plant.angle / (2 * np.pi) * 16384)
        tension = plant.tension + rng.normal(0.0, 0.03, 9)
        dt = 1e-3 * (1.0 + (rng.random() < 0.05) * rng.integers(1, 30))
        a = compiled.step(counts, tension, command, dt, enabled, tension_rate=rate)
        b = python.step(counts, tension, command, dt, enabled, tension_rate=rate)
        for name in ("tension_setpoint", "saturated", "over_limit"):
            assert np.array_equal(getattr(a, name), getattr(b, name)), (k, name)
        for name in ("t_ref", "velocity"):
            assert np.array_equal(getattr(compiled, name), getattr(python, name)), (k, name)
        np.testing.assert_allclose(a.duty, b.duty, rtol=1e-12, atol=1e-13, err_msg=str(k))
        np.testing.assert_allclose(a.position_reference, b.position_reference, rtol=1e-14,
                                   atol=0, err_msg=str(k))
        for name in ("x_ref", "load_following", "velocity_following", "_moments"):
            np.testing.assert_allclose(getattr(compiled, name), getattr(python, name),
                                       rtol=1e-10, atol=1e-14, err_msg=f"{k} {name}")
        plant.step(b.duty, dt)
        seen["learned"] |= bool(np.any(python.load_following > 0))
        seen["saturated"] |= bool(b.saturated.any())
        seen["rate"] |= rate is not None and enabled
        seen["disabled"] |= not enabled
        seen["at the cap"] |= bool(python.t_ref[0] == 300.0)
    assert all(seen.values()), seen
