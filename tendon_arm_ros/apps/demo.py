"""The main job: the whole stack on the mock hardware, the paper's line and a helix.

Starts the stack through :class:`~tendon_arm_ros.nodes.bringup.Stack` (mock, driver,
fk, ik as separate processes), asks the ik node to plan each path (``path_request``;
waypoints outside the bounded workspace are clipped to the closest reachable tip and
reported), executes it through the driver (``execute``) and records the mock's
``measured_tip`` and the driver's ``tendon_states``.  For every waypoint it compares
the planned tip (FK of the planned tensions) with the measured tip at the waypoint's
scheduled time.  The helix executed is the paper's shape scaled into the workspace
(``reachable_helix``); the paper's own helix is planned too and its reach reported.
"""

from __future__ import annotations

import contextlib
import os
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tendon_arm_ros import interfaces as api
from tendon_arm_ros.model.trajectory import paper_helix, paper_line, reachable_helix

from ..nodes.bringup import Stack, StackConfig
from .metrics import (
    best_lag,
    commanded_path,
    distance_to_polyline,
    resample,
    rms,
    rms_distance,
    robust_resample,
)


class DemoError(RuntimeError):
    """The demo could not run a step; the text says which and why."""


@dataclass
class DemoOptions:
    namespace: str = api.NAMESPACE
    points: int = 150
    speed: float = 0.15                # m/s along the planned tip path
    helix: bool = True
    helix_fraction: float = 1.0        # the first fraction of the helix (quick: a quarter)
    output: Path = Path("out/demo.png")
    log_dir: Path | None = Path("out/demo_logs")
    # pass criteria: planned vs measured tip at the waypoint times, distance from the
    # commanded path (both RMS per path), the peak measured tension over the plan's cap
    max_rms_error_m: float = 0.003
    max_path_rms_m: float = 0.002
    max_peak_over_cap: float = 0.05
    # recorded after the last waypoint; shorter than the driver's command_timeout (1 s),
    # after which a finished trajectory is a stale command and the driver holds pretension
    settle_s: float = 0.6
    startup_timeout_s: float = 60.0
    env: dict[str, str] | None = None  # for the children (ROS_DOMAIN_ID, ...)
    domain_id: int | None = None
    print_every: int = 1               # waypoint rows printed (every k-th)
    # The driver's link timeout against the mock (s; None = the driver's 50 ms default).
    # The simulated device is a Python process on the host, not a microcontroller: in 7
    # of 10 demo runs here its 1 kHz loop stalled 22-74 ms at least once (the mock logs
    # each stall), and twice that exceeded 50 ms and the driver rightly went safe.  The
    # demo keeps 150 ms against the mock; the driver's default for an arm stays 50 ms.
    mock_link_timeout: float | None = 0.15
    # The IK's cap (N; None = the arm file's 300 N), a margin below the driver's 300 N
    # limit and its 330 N abort limit, for the tension loop's transients.
    tension_max: float | None = 250.0
    paper_helix: bool = True           # also plan (not execute) the paper's own helix
    # The mock's motion capture at its defaults (50 Hz shapes, 100 Hz samples): stamped
    # with its acquisition time, so the waypoint-time comparison interpolates between
    # samples of known age.  Faster shapes (200 Hz, as before the stamps) cost the
    # device process (SCHED_FIFO, as are the driver's threads) CPU it does not need.
    mock_shape_rate: float = 50.0
    mock_marker_rate: float = 100.0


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


@dataclass
class DemoResult:
    jobs: list[JobResult] = field(default_factory=list)
    figure: Path | None = None
    reports: list[ReachReport] = field(default_factory=list)

    def failures(self, options: DemoOptions) -> list[str]:
        """Why the run misses its targets (empty: it passes)."""
        out = []
        for j in self.jobs:
            if j.rms_m > options.max_rms_error_m:
                out.append(f"{j.name}: planned vs measured tip at the waypoint times "
                           f"{j.rms_m * 1e3:.2f} mm RMS > {options.max_rms_error_m * 1e3:g} mm")
            if j.path_rms_m > options.max_path_rms_m:
                out.append(f"{j.name}: {j.path_rms_m * 1e3:.2f} mm RMS from the commanded path "
                           f"> {options.max_path_rms_m * 1e3:g} mm")
            limit = j.tension_cap * (1 + options.max_peak_over_cap)
            if not j.peak_tension <= limit:
                out.append(f"{j.name}: peak tension {j.peak_tension:.1f} N on {j.peak_joint} "
                           f"> {limit:.1f} N (the plan's cap + "
                           f"{options.max_peak_over_cap:.0%})")
            if j.faults:
                out.append(f"{j.name}: the driver latched {'; '.join(j.faults)}")
            if j.link_losses:
                out.append(f"{j.name}: the driver lost its link {j.link_losses} times")
        return out

    @property
    def rms_m(self) -> float:
        return rms(np.concatenate([j.tracking_error for j in self.jobs]))

    @property
    def max_m(self) -> float:
        return max(j.max_m for j in self.jobs)

    @property
    def path_rms_m(self) -> float:
        return rms(np.concatenate([j.path_deviation for j in self.jobs]))


class _Recorder:
    """The demo's rclpy side: a node, its subscriptions and clients, spun in a thread."""

    def __init__(self, namespace: str, domain_id: int | None) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseStamped
        from nav_msgs.msg import Path as PathMsg
        from rclpy.context import Context
        from rclpy.executors import MultiThreadedExecutor
        from sensor_msgs.msg import JointState
        from std_srvs.srv import SetBool, Trigger
        from trajectory_msgs.msg import JointTrajectory

        from ..nodes import messages as m

        self.m = m
        self.context = Context()
        if domain_id is None:
            rclpy.init(context=self.context)
        else:
            rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node("tendon_arm_demo", namespace=namespace,
                                      context=self.context)
        self.executor = MultiThreadedExecutor(num_threads=3, context=self.context)
        self.executor.add_node(self.node)
        self._lock = threading.Lock()
        self.measured: list[tuple[float, np.ndarray]] = []
        self.fk_tips: list[tuple[float, np.ndarray]] = []  # fk_node: FK of measured tensions
        self.states = 0
        self.tensions: list[tuple[float, np.ndarray]] = []  # measured, from tendon_states
        self.diagnostics_at = 0.0  # receipt time (node clock) of the last /diagnostics
        self.plans: list = []
        self.paths: list = []
        self.sent: list = []
        self.link_losses: int | None = None
        self.faults: list[str] = []      # latched driver faults seen in /diagnostics
        n = self.node
        n.create_subscription(DiagnosticArray, api.DIAGNOSTICS, self._on_diagnostics,
                              m.DIAGNOSTICS_QOS)
        n.create_subscription(PoseStamped, api.MEASURED_TIP, self._on_measured, m.STATE_QOS)
        n.create_subscription(PoseStamped, api.TIP_POSE, self._on_fk_tip, m.STATE_QOS)
        n.create_subscription(JointState, api.TENDON_STATES, self._on_state, m.STATE_QOS)
        n.create_subscription(JointTrajectory, api.PLANNED_TRAJECTORY,
                              lambda msg: self._append(self.plans, msg), m.PLAN_QOS)
        n.create_subscription(PathMsg, api.PLANNED_PATH,
                              lambda msg: self._append(self.paths, msg), m.PLAN_QOS)
        n.create_subscription(JointTrajectory, api.EXECUTED_TRAJECTORY,
                              lambda msg: self._append(self.sent, msg), m.PLAN_QOS)
        self.request_pub = n.create_publisher(PathMsg, api.PATH_REQUEST, m.COMMAND_QOS)
        self.execute = n.create_client(Trigger, api.EXECUTE)
        self.reset_fault = n.create_client(Trigger, api.RESET_FAULT)
        self.enable = n.create_client(SetBool, api.ENABLE)
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        from rclpy.executors import ExternalShutdownException

        with contextlib.suppress(ExternalShutdownException):
            self.executor.spin()

    def _append(self, box: list, msg) -> None:
        with self._lock:
            box.append(msg)

    def _on_measured(self, msg) -> None:
        with self._lock:
            self.measured.append((self.m.stamp_to_seconds(msg.header.stamp),
                                  self.m.position_of(msg)))

    def _on_diagnostics(self, msg) -> None:
        self.diagnostics_at = self.now()
        for status in msg.status:
            if status.message.startswith(("fault", "emergency")):
                with self._lock:
                    if not self.faults or self.faults[-1] != status.message:
                        self.faults.append(status.message)
            for kv in status.values:
                if kv.key == "link_losses":
                    self.link_losses = int(kv.value)

    def _on_fk_tip(self, msg) -> None:
        with self._lock:
            self.fk_tips.append((self.m.stamp_to_seconds(msg.header.stamp),
                                 self.m.position_of(msg)))

    def _on_state(self, msg) -> None:
        try:  # by joint name; measured, so a slack tendon may read a little below 0 N
            effort = self.m.tensions_from_joint_state(msg, api.JOINT_NAMES,
                                                      negative_tolerance=1.0)
        except ValueError:
            effort = None
        with self._lock:
            self.states += 1
            if effort is not None:
                self.tensions.append((self.m.stamp_to_seconds(msg.header.stamp), effort))

    def peak_tension(self, t0: float, t1: float) -> tuple[float, str]:
        """The largest measured tension (N) between t0 and t1, and its joint."""
        with self._lock:
            rows = [e for t, e in self.tensions if t0 <= t <= t1]
        if not rows:
            return float("nan"), ""
        peaks = np.max(rows, axis=0)
        k = int(np.argmax(peaks))
        return float(peaks[k]), api.JOINT_NAMES[k]

    def count(self, box: list) -> int:
        with self._lock:
            return len(box)

    def measured_between(self, t0: float, t1: float, source: str = "measured"
                         ) -> tuple[np.ndarray, np.ndarray]:
        with self._lock:
            rows = [(t, p) for t, p in getattr(self, source) if t0 <= t <= t1]
        if not rows:
            return np.zeros(0), np.zeros((0, 3))
        return np.array([t for t, _ in rows]), np.array([p for _, p in rows])

    def now(self) -> float:
        return self.node.get_clock().now().nanoseconds * 1e-9

    def close(self) -> None:
        self.executor.remove_node(self.node)
        self.executor.shutdown(timeout_sec=5.0)
        self._thread.join(timeout=5.0)
        self.node.destroy_node()
        if self.context.ok():
            self.context.shutdown()


def _wait(predicate, timeout: float, what: str, stack: Stack | None = None) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        if stack is not None and stack.exited():
            dead = ", ".join(f"{n} (exit {c})" for n, c in stack.exited().items())
            raise DemoError(f"while waiting for {what}: {dead} stopped")
        if time.monotonic() > deadline:
            raise DemoError(f"timed out after {timeout:.0f} s waiting for {what}")
        time.sleep(0.02)


def _run_job(rec: _Recorder, stack: Stack, name: str, targets: np.ndarray,
             options: DemoOptions, log) -> JobResult:
    m = rec.m
    n_plans = rec.count(rec.plans)
    request = m.path_from_positions(targets, None, rec.node.get_clock().now().to_msg())
    log(f"{name}: planning {len(targets)} waypoints ...")
    rec.request_pub.publish(request)
    _wait(lambda: rec.count(rec.plans) > n_plans and rec.count(rec.paths) > n_plans,
          120.0, f"the {name} plan", stack)
    plan, path = rec.plans[-1], rec.paths[-1]
    planned_tensions, times = m.tensions_from_trajectory(plan, api.JOINT_NAMES)
    planned = np.array([m.position_of(ps) for ps in path.poses])
    if len(planned) != len(targets):
        raise DemoError(f"{name}: the ik node planned {len(planned)} of {len(targets)} "
                        "waypoints (unreachable_policy is not clip?)")
    reach = np.linalg.norm(planned - targets, axis=1)
    n_sent = rec.count(rec.sent)
    losses_before = rec.link_losses
    faults_before = rec.count(rec.faults)
    from std_srvs.srv import SetBool, Trigger

    # a lost link (a scheduler stall of the shared host) leaves the driver's motors off
    # until enable: enable before every motion, as a user would
    _wait(rec.enable.service_is_ready, 10.0, f"the driver's {rec.enable.srv_name}", stack)
    enabled = rec.enable.call_async(SetBool.Request(data=True))
    _wait(enabled.done, 10.0, f"the driver's {rec.enable.srv_name}", stack)
    future = rec.execute.call_async(Trigger.Request())
    _wait(future.done, 30.0, f"the {name} execute service", stack)
    result = future.result()
    if not result.success:
        raise DemoError(f"{name}: execute failed: {result.message}")
    _wait(lambda: rec.count(rec.sent) > n_sent, 10.0, f"the {name} trajectory on the wire",
          stack)
    start = m.stamp_to_seconds(rec.sent[-1].header.stamp)
    end = start + float(times[-1]) + options.settle_s
    log(f"{name}: executing, {times[-1]:.1f} s ({result.message})")
    _wait(lambda: rec.now() > end + 0.2 and len(rec.measured_between(end, np.inf)[0]) > 0,
          float(times[-1]) + options.settle_s + 60.0, f"the end of the {name} motion", stack)
    t, p = rec.measured_between(start, end + 0.2)
    if len(t) < 10:
        raise DemoError(f"{name}: only {len(t)} measured_tip samples during the motion")
    at = start + times
    measured = robust_resample(t, p, at)
    final = p[t >= end - 0.3]
    final_error = float(np.linalg.norm(final.mean(axis=0) - planned[-1])) if len(final) \
        else float("nan")
    lag, lagged = best_lag(t, p, start + times, planned)
    # where a lag comes from: the tension loop (tensions late) or after it (shape, sensing)
    tt, tensions = rec.measured_between(start, end + 0.2, source="tensions")
    tension_lag = best_lag(tt, tensions, start + times, planned_tensions)[0] \
        if len(tt) > 10 else float("nan")
    # the fk node's tip (FK of the driver's measured tensions) against the mock's motion
    # capture: how much of the error is tension tracking, how much model and sensing
    tf, pf = rec.measured_between(start, end + 0.2, source="fk_tips")
    fk_vs = float("nan")
    if len(tf) > 10:
        fk_vs = rms_distance(pf, resample(t, p, tf))
    moving = (t >= start + times[0]) & (t <= start + times[-1])
    deviation = distance_to_polyline(p[moving], commanded_path(planned_tensions))
    # diagnostics come at 1 Hz: wait for one sent after the motion, so losses at its end count
    with contextlib.suppress(DemoError):
        _wait(lambda: rec.diagnostics_at > end + 0.2, 5.0, "the driver's diagnostics", stack)
    losses = None if losses_before is None or rec.link_losses is None else \
        rec.link_losses - losses_before
    peak, peak_joint = rec.peak_tension(start, end)
    return JobResult(name=name, targets=targets, planned=planned, times=times,
                     measured=measured, measured_track=p, reach_residual=reach,
                     final_error_m=final_error, link_losses=losses,
                     faults=rec.faults[faults_before:], lag_s=lag, tension_lag_s=tension_lag,
                     lagged_rms_m=lagged, path_deviation=deviation, fk_track=pf,
                     fk_vs_measured_m=fk_vs, peak_tension=peak, peak_joint=peak_joint,
                     tension_cap=_tension_cap(options))


def _tension_cap(options: DemoOptions) -> float:
    if options.tension_max is not None:
        return float(options.tension_max)
    from tendon_arm_ros.model.params import load_arm

    return float(load_arm().limits.tension_max)


def _plan_only(rec: _Recorder, stack: Stack, name: str, targets: np.ndarray, log
               ) -> ReachReport:
    """Ask the ik node for a plan of ``targets`` and report its reach; nothing runs."""
    m = rec.m
    n_paths = rec.count(rec.paths)
    log(f"{name}: planning {len(targets)} waypoints (not executed) ...")
    rec.request_pub.publish(m.path_from_positions(targets, None,
                                                  rec.node.get_clock().now().to_msg()))
    _wait(lambda: rec.count(rec.paths) > n_paths, 120.0, f"the {name} plan", stack)
    planned = np.array([m.position_of(ps) for ps in rec.paths[-1].poses])
    if len(planned) != len(targets):
        raise DemoError(f"{name}: the ik node planned {len(planned)} of {len(targets)} "
                        "waypoints (unreachable_policy is not clip?)")
    return ReachReport(name, targets, np.linalg.norm(planned - targets, axis=1))


def _call_driver(client, request, stack: Stack | None, timeout_s: float = 10.0):
    """One call of a driver service, waiting for it as an operator's client does."""
    _wait(client.service_is_ready, timeout_s, f"the driver's {client.srv_name}", stack)
    future = client.call_async(request)
    _wait(future.done, timeout_s, f"the driver's {client.srv_name}", stack)
    return future.result()


def _recover_driver(rec: _Recorder, stack: Stack, log) -> None:
    """reset_fault (a latched fault turns the motors off) and enable the motors again."""
    from std_srvs.srv import SetBool, Trigger

    for client, request in ((rec.reset_fault, Trigger.Request()),
                            (rec.enable, SetBool.Request(data=True))):
        log(f"{client.srv_name}: {_call_driver(client, request, stack).message}")


def plot(result: DemoResult, output: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    output.parent.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(len(result.jobs), 2, figsize=(11, 5 * len(result.jobs)),
                             squeeze=False)
    for row, job in zip(axes, result.jobs, strict=True):
        for ax, (i, j, view) in zip(row, [(0, 1, "top (x-y)"), (0, 2, "side (x-z)")],
                                    strict=True):
            ax.plot(job.targets[:, i], job.targets[:, j], "k--", lw=1, label="requested")
            ax.plot(job.planned[:, i], job.planned[:, j], "C0-", lw=2,
                    label="planned (FK of IK tensions)")
            if len(job.fk_track):
                ax.plot(job.fk_track[:, i], job.fk_track[:, j], "C2-", lw=1, alpha=0.8,
                        label="FK of measured tensions (fk_node tip_pose)")
            ax.plot(job.measured_track[:, i], job.measured_track[:, j], "C1.", ms=2,
                    alpha=0.5, label="measured (mock motion capture)")
            ax.plot(job.measured[:, i], job.measured[:, j], "C3x", ms=4,
                    label="measured at waypoint times")
            ax.set_xlabel("xyz"[i] + " (m)")
            ax.set_ylabel("xyz"[j] + " (m)")
            ax.set_aspect("equal", adjustable="datalim")
            ax.grid(True, alpha=0.3)
            # two lines: one is wider than a panel and ran off the figure's right edge
            ax.set_title(f"{job.name}, {view}\n{job.path_rms_m * 1e3:.1f} mm RMS from the "
                         f"plan ({job.rms_m * 1e3:.1f} mm at the waypoint times)", fontsize=10)
        row[0].legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(output, dpi=110)
    plt.close(fig)
    return output


def run_demo(options: DemoOptions, log=print) -> DemoResult:
    """Run the stack, plan and execute the jobs; always stops every process."""
    jobs = [("line", paper_line(options.points))]
    if options.helix:
        # ``points`` waypoints over the first ``helix_fraction`` of the helix
        total = max(2, round(options.points / options.helix_fraction))
        jobs.append(("helix", reachable_helix(total)[: options.points]))
    ik = {"speed": options.speed, "unreachable_policy": "clip"}
    if options.tension_max is not None:
        ik["tension_max"] = float(options.tension_max)
    driver = {} if options.mock_link_timeout is None else \
        {"link_timeout": options.mock_link_timeout}
    mock = {"shape_rate": float(options.mock_shape_rate),
            "marker_rate": float(options.mock_marker_rate)}
    config = StackConfig(namespace=options.namespace,
                         overrides={"ik_node": ik, "driver_node": driver,
                                    "mock_hardware_node": mock})
    env = dict(os.environ if options.env is None else options.env)
    if options.domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(options.domain_id)
    domain = int(env["ROS_DOMAIN_ID"]) if env.get("ROS_DOMAIN_ID") else None
    result = DemoResult()
    stack = Stack(config, env=env, log_dir=options.log_dir)
    rec = None
    try:
        log("starting mock hardware, driver, fk and ik ...")
        stack.start()
        rec = _Recorder(options.namespace, domain)
        _wait(lambda: rec.states > 5 and rec.count(rec.measured) > 5
              and rec.execute.service_is_ready() and rec.link_losses is not None,
              options.startup_timeout_s, "the driver's tendon_states and /diagnostics, the "
              "mock's measured_tip and the ik node", stack)
        for name, targets in jobs:
            result.jobs.append(_run_job(rec, stack, name, targets, options, log))
        if options.paper_helix:
            result.reports.append(_plan_only(rec, stack, "paper helix", paper_helix(150),
                                             log))
    finally:
        if rec is not None:
            rec.close()
        codes = stack.stop()
        log("stopped " + ", ".join(f"{n} ({c})" for n, c in codes.items()))
    result.figure = plot(result, options.output)
    return result


def summary_lines(result: DemoResult, print_every: int = 1) -> list[str]:
    lines = []
    for job in result.jobs:
        lines.append(f"== {job.name}: {len(job.targets)} waypoints, "
                     f"{job.times[-1]:.1f} s ==")
        lines.append("  k    t(s)   planned x,y,z (m)            measured x,y,z (m)"
                     "           error(mm)  reach(mm)")
        for k in range(0, len(job.targets), max(print_every, 1)):
            pl, me = job.planned[k], job.measured[k]
            lines.append(
                f"{k:3d} {job.times[k]:7.2f}  {pl[0]:+.4f} {pl[1]:+.4f} {pl[2]:+.4f}  "
                f"{me[0]:+.4f} {me[1]:+.4f} {me[2]:+.4f}  {job.tracking_error[k] * 1e3:8.2f}"
                f"  {job.reach_residual[k] * 1e3:8.1f}")
        clipped = int(np.sum(job.reach_residual > 1e-3))
        pad = " " * (len(job.name) + 4)
        lines += [
            f"  {job.name}: planned vs measured tip at the waypoint times: RMS "
            f"{job.rms_m * 1e3:.2f} mm, max {job.max_m * 1e3:.2f} mm",
            f"{pad}the measured tip lags the plan by {job.lag_s:.2f} s; without the lag: "
            f"RMS {job.lagged_rms_m * 1e3:.2f} mm; the measured tensions lag it by "
            f"{job.tension_lag_s:.2f} s",
            f"{pad}distance of the measured tip from the planned path: RMS "
            f"{job.path_rms_m * 1e3:.2f} mm, max {job.path_deviation.max() * 1e3:.2f} mm",
            f"{pad}settled at the last waypoint: {job.final_error_m * 1e3:.2f} mm; fk_node "
            f"tip vs measured tip: RMS {job.fk_vs_measured_m * 1e3:.2f} mm",
            f"{pad}{clipped} of {len(job.targets)} waypoints clipped to the reachable workspace "
            f"(max {job.reach_residual.max() * 1e3:.1f} mm from the request)",
            f"{pad}peak measured tension {job.peak_tension:.1f} N on {job.peak_joint} "
            f"(plan's cap {job.tension_cap:g} N)",
            f"{pad}driver during the motion: "
            f"{'?' if job.link_losses is None else job.link_losses} link losses, faults: "
            f"{'; '.join(job.faults) or 'none'}",
        ]
    for report in result.reports:
        k = report.worst_index
        lines.append(
            f"  {report.name} (planned, not executed): "
            f"{report.reachable_fraction:.0%} of {len(report.targets)} waypoints reachable "
            f"within {report.tolerance_m * 1e3:g} mm; worst waypoint {k} at "
            f"{np.round(report.targets[k], 3).tolist()} m is "
            f"{report.reach_residual[k] * 1e3:.1f} mm from the closest reachable tip")
    if result.jobs:
        lines.append(f"overall ({sum(len(j.targets) for j in result.jobs)} waypoints): "
                     f"planned vs measured at the waypoint times RMS {result.rms_m * 1e3:.2f} "
                     f"mm, max {result.max_m * 1e3:.2f} mm; distance from the planned path "
                     f"RMS {result.path_rms_m * 1e3:.2f} mm")
    if result.figure is not None:
        lines.append(f"figure: {result.figure}")
    return lines
