"""The main job: the whole stack on the mock hardware, the paper's line and a helix.

Starts the stack in a :class:`~tendon_arm_ros.nodes.session.StackSession` (mock,
driver, fk, ik as separate processes) and runs each path as a path job
(``apps/path_jobs.py``): the ik node plans it (``path_request``; waypoints outside the
bounded workspace are clipped to the closest reachable tip and reported), the driver
executes it (``execute``), and the planned tip (FK of the planned tensions) is compared
with the mock's measured tip at every waypoint's scheduled time.  The helix executed is
the paper's shape scaled into the workspace (``reachable_helix``); the paper's own helix
is planned too and its reach reported.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tendon_arm_ros import interfaces as api
from tendon_arm_ros.model.task_paths import paper_helix, paper_line, reachable_helix

from ..nodes.session import MockSettings, StackMonitor, StackSession, mock_stack_config
from .metrics import rms
from .path_jobs import JobResult, ReachReport, execute_ready, plan_only, run_job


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
    # The IK's cap (N; None = the arm file's 300 N), a margin below the driver's 300 N
    # limit and its 330 N abort limit, for the tension loop's transients.
    tension_max: float | None = 250.0
    paper_helix: bool = True           # also plan (not execute) the paper's own helix
    mock: MockSettings = field(default_factory=MockSettings)  # link timeout, capture rates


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


def tension_cap(options: DemoOptions) -> float:
    """The plan's tension cap (N): the option, else the arm file's limit."""
    if options.tension_max is not None:
        return float(options.tension_max)
    from tendon_arm_ros.model.arm_file import load_arm

    return float(load_arm().limits.tension_max)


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


def run_demo(options: DemoOptions, log: Callable[[str], None] = print) -> DemoResult:
    """Run the stack, plan and execute the jobs; always stops every process."""
    jobs = [("line", paper_line(options.points))]
    if options.helix:
        # ``points`` waypoints over the first ``helix_fraction`` of the helix
        total = max(2, round(options.points / options.helix_fraction))
        jobs.append(("helix", reachable_helix(total)[: options.points]))
    ik = {"speed": options.speed, "unreachable_policy": "clip"}
    if options.tension_max is not None:
        ik["tension_max"] = float(options.tension_max)
    config = mock_stack_config(options.namespace, mock=options.mock,
                               overrides={"ik_node": ik})
    result = DemoResult()
    session = StackSession(config, env=options.env, domain_id=options.domain_id,
                           log_dir=options.log_dir, node_name="tendon_arm_demo")
    cap = tension_cap(options)
    try:
        log("starting mock hardware, driver, fk and ik ...")
        session.start()
        monitor = StackMonitor(session)
        session.wait(lambda: monitor.stack_ready() and execute_ready(session),
                     options.startup_timeout_s, "the driver's tendon_states and "
                     "/diagnostics, the mock's measured_tip and the ik node")
        for name, targets in jobs:
            result.jobs.append(run_job(session, monitor, name, targets,
                                       settle_s=options.settle_s, tension_cap=cap, log=log))
        if options.paper_helix:
            result.reports.append(plan_only(session, monitor, "paper helix",
                                            paper_helix(150), log))
    finally:
        codes = session.close()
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
            f"{job.tension_lag_s:.2f} s; the driver started it {job.start_delay_s:.2f} s "
            "after its stamp",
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
