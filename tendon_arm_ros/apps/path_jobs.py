"""A path job on a running stack: the ik node plans a path, the driver executes it, the
mock's motion capture measures it; what the main job and the loop each run.

:func:`run_job` compares, for every waypoint, the planned tip (FK of the planned
tensions) with the measured tip at the waypoint's scheduled time, and records what the
driver did meanwhile; :func:`plan_only` asks for a plan and reports its reach.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .. import interfaces as api
from ..nodes.session import SessionError, StackMonitor, StackSession
from .metrics import (
    best_lag,
    commanded_path,
    distance_to_polyline,
    resample,
    rms,
    rms_distance,
    robust_resample,
)

#: A plan of a long path on the augmented model takes a while on a shared machine (s).
PLAN_TIMEOUT_S = 120.0


@dataclass
class JobResult:
    name: str
    targets: np.ndarray            # (N, 3) requested
    planned: np.ndarray            # (N, 3) FK of the planned tensions
    times: np.ndarray              # (N,) s from the trajectory start
    measured: np.ndarray           # (N, 3) measured tip at each waypoint's time
    measured_track: np.ndarray     # (K, 3) every measured tip sample during the run
    reach_residual: np.ndarray     # (N,) |planned - target| (the IK's clipping)
    final_error_m: float           # |measured - planned| after settling at the last point
    link_losses: int | None = None  # the driver's link losses during the motion
    faults: list[str] = field(default_factory=list)  # faults the driver latched meanwhile
    lag_s: float = 0.0             # time shift that best aligns measured with planned
    lagged_rms_m: float = 0.0      # tracking RMS after that shift
    tension_lag_s: float = 0.0     # the same for the measured tensions against the plan's
    path_deviation: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (K,) m
    fk_track: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # fk_node tips
    fk_vs_measured_m: float = float("nan")  # RMS |fk_node tip - measured tip| while moving
    peak_tension: float = float("nan")  # N, largest measured tension during the motion
    peak_joint: str = ""
    tension_cap: float = float("nan")   # N, the largest tension in the plan's limits
    start_delay_s: float = 0.0     # the driver started it this long after its stamp

    @property
    def tracking_error(self) -> np.ndarray:
        return np.linalg.norm(self.measured - self.planned, axis=1)

    @property
    def rms_m(self) -> float:
        return rms(self.tracking_error)

    @property
    def max_m(self) -> float:
        return float(self.tracking_error.max())

    @property
    def path_rms_m(self) -> float:
        return rms(self.path_deviation)


@dataclass
class ReachReport:
    """A path that is planned, not executed: how much of it the bounded IK reaches."""

    name: str
    targets: np.ndarray
    reach_residual: np.ndarray     # (N,) |planned - target|
    tolerance_m: float = 1e-3

    @property
    def reachable_fraction(self) -> float:
        return float(np.mean(self.reach_residual <= self.tolerance_m))

    @property
    def worst_index(self) -> int:
        return int(np.argmax(self.reach_residual))


def execute_ready(session: StackSession) -> bool:
    """The ik node's ``execute`` service is there."""
    from std_srvs.srv import Trigger

    return session.client(Trigger, api.EXECUTE).service_is_ready()


def _request_plan(session: StackSession, monitor: StackMonitor, name: str,
                  targets: np.ndarray, with_trajectory: bool) -> tuple[object, np.ndarray]:
    """Publish ``targets`` on ``path_request``; the ik node's plan and the planned tips."""
    from nav_msgs.msg import Path as PathMsg

    m = monitor.m
    n_plans, n_paths = monitor.count("plans"), monitor.count("paths")
    request = m.path_from_positions(targets, None, session.node.get_clock().now().to_msg())
    session.publisher(PathMsg, api.PATH_REQUEST, m.COMMAND_QOS).publish(request)
    session.wait(lambda: monitor.count("paths") > n_paths and
                 (not with_trajectory or monitor.count("plans") > n_plans),
                 PLAN_TIMEOUT_S, f"the {name} plan")
    planned = np.array([m.position_of(ps) for ps in monitor.latest("paths").poses])
    if len(planned) != len(targets):
        raise SessionError(f"{name}: the ik node planned {len(planned)} of {len(targets)} "
                           "waypoints (unreachable_policy is not clip?)")
    return monitor.latest("plans"), planned


def run_job(session: StackSession, monitor: StackMonitor, name: str, targets: np.ndarray,
            *, settle_s: float, tension_cap: float,
            log: Callable[[str], None] = print) -> JobResult:
    """Plan ``targets`` (N, 3), enable the motors and execute the plan, record it for
    ``settle_s`` after its last point, and measure it; ``tension_cap`` (N) is the plan's
    limit the peak tension is reported against."""
    from std_srvs.srv import Trigger

    m = monitor.m
    log(f"{name}: planning {len(targets)} waypoints ...")
    plan, planned = _request_plan(session, monitor, name, targets, with_trajectory=True)
    planned_tensions, times = m.tensions_from_trajectory(plan, api.JOINT_NAMES)
    reach = np.linalg.norm(planned - targets, axis=1)
    n_sent = monitor.count("sent")
    losses_before = monitor.link_losses
    faults_before = monitor.count("faults")
    # a lost link (a scheduler stall of the shared host) leaves the driver's motors off
    # until enable: enable before every motion, as a user would
    session.enable_motors(True)
    result = session.call(Trigger, api.EXECUTE, Trigger.Request(), timeout=30.0)
    if not result.success:
        raise SessionError(f"{name}: execute failed: {result.message}")
    session.wait(lambda: monitor.count("sent") > n_sent, 10.0,
                 f"the {name} trajectory on the wire")
    stamped = m.stamp_to_seconds(monitor.latest("sent").header.stamp)
    # the schedule the driver runs: from its stamp, or from its receipt when it came
    # later than the driver's start window (a loaded machine), as the driver reports it
    with contextlib.suppress(SessionError):
        session.wait(lambda: monitor.started_at(stamped) is not None, 5.0,
                     f"the driver's feedback on the {name} trajectory")
    driver_start = monitor.started_at(stamped)
    start = stamped if driver_start is None else max(driver_start, stamped)
    start_delay = start - stamped
    end = start + float(times[-1]) + settle_s
    log(f"{name}: executing, {times[-1]:.1f} s ({result.message})"
        + (f"; the driver started it {start_delay:.2f} s after its stamp"
           if start_delay > 0.05 else ""))
    session.wait(lambda: session.now() > end + 0.2
                 and len(monitor.between("measured", end, np.inf)[0]) > 0,
                 float(times[-1]) + settle_s + 60.0, f"the end of the {name} motion")
    t, p = monitor.between("measured", start, end + 0.2)
    if len(t) < 10:
        raise SessionError(f"{name}: only {len(t)} measured_tip samples during the motion")
    measured = robust_resample(t, p, start + times)
    final = p[t >= end - 0.3]
    final_error = float(np.linalg.norm(final.mean(axis=0) - planned[-1])) if len(final) \
        else float("nan")
    lag, lagged = best_lag(t, p, start + times, planned)
    # where a lag comes from: the tension loop (tensions late) or after it (shape, sensing)
    tt, tensions = monitor.between("tensions", start, end + 0.2)
    tension_lag = best_lag(tt, tensions, start + times, planned_tensions)[0] \
        if len(tt) > 10 else float("nan")
    # the fk node's tip (FK of the driver's measured tensions) against the mock's motion
    # capture: how much of the error is tension tracking, how much model and sensing
    tf, pf = monitor.between("fk_tips", start, end + 0.2)
    fk_vs = rms_distance(pf, resample(t, p, tf)) if len(tf) > 10 else float("nan")
    moving = (t >= start + times[0]) & (t <= start + times[-1])
    deviation = distance_to_polyline(p[moving], commanded_path(planned_tensions))
    # diagnostics come at 1 Hz: wait for one sent after the motion, so losses at its end count
    with contextlib.suppress(SessionError):
        session.wait(lambda: monitor.diagnostics_at > end + 0.2, 5.0,
                     "the driver's diagnostics")
    losses = None if losses_before is None or monitor.link_losses is None else \
        monitor.link_losses - losses_before
    peak, peak_joint = monitor.peak_tension(start, end)
    return JobResult(name=name, targets=targets, planned=planned, times=times,
                     measured=measured, measured_track=p, reach_residual=reach,
                     final_error_m=final_error, link_losses=losses,
                     faults=monitor.faults_since(faults_before), lag_s=lag,
                     tension_lag_s=tension_lag, lagged_rms_m=lagged,
                     path_deviation=deviation, fk_track=pf, fk_vs_measured_m=fk_vs,
                     peak_tension=peak, peak_joint=peak_joint, tension_cap=tension_cap,
                     start_delay_s=start_delay)


def plan_only(session: StackSession, monitor: StackMonitor, name: str, targets: np.ndarray,
              log: Callable[[str], None] = print) -> ReachReport:
    """Ask the ik node for a plan of ``targets`` and report its reach; nothing runs."""
    log(f"{name}: planning {len(targets)} waypoints (not executed) ...")
    _plan, planned = _request_plan(session, monitor, name, targets, with_trajectory=False)
    return ReachReport(name, targets, np.linalg.norm(planned - targets, axis=1))
