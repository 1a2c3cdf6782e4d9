"""Close the loop: diagnose the arm from a run, plan with the diagnosis, run again.

The demonstration a lab shows a visitor (``tendon-arm loop``):

1. the mock hardware runs with a *hidden* ``physics:`` block (by default a base tilted
   10 degrees with the backbone's self-weight, plus capstan friction at the spacers);
   the ik and fk nodes know only the nominal arm file;
2. the paper's line and the reachable helix are planned with the nominal model and
   executed through the real driver, recorded as they run (``tendon-arm record
   --record-only``);
3. the same session then runs the doctor's identification schedule through the driver
   (``tendon-arm record``: tendon steps, a plane sweep and combined poses, each held),
   and the mismatch doctor diagnoses the two recordings together against the nominal
   arm file and exports the augmented model.  Both are needed: the holds pin the
   static loads down, and the path runs are where the tendons load and unload at high
   tension along the bends, the hysteresis that friction leaves (at the holds of a short
   schedule friction moves the markers by less than the noise).  The motors are off
   while the doctor computes;
4. the ik and fk nodes are switched to the exported model (a parameter set, as an
   operator would do), the driver is reset and enabled, and the same paths are
   executed again.

Printed and plotted: the tip error at the waypoint times (measured tip against the
requested waypoint) before and after, per path, with the doctor's verdict between.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from tendon_arm_ros import interfaces as api
from tendon_arm_ros.model.arm_file import load_arm
from tendon_arm_ros.model.params import ArmParams
from tendon_arm_ros.model.task_paths import paper_line, reachable_helix

from ..nodes.session import (
    MockSettings,
    SessionError,
    StackMonitor,
    StackSession,
    mock_stack_config,
    stop_process,
)
from .path_jobs import JobResult, execute_ready, run_job


def tilted_weight_and_friction(tilt_deg: float = 10.0, friction: float = 0.03) -> dict:
    """The default hidden physics: the base tilted by ``tilt_deg`` about +y (gravity no
    longer along the backbone), the backbone's self-weight, and tendon friction."""
    a = np.radians(tilt_deg)
    return {
        "gravity": {"vector": [float(9.81 * np.sin(a)), 0.0, float(-9.81 * np.cos(a))],
                    "linear_density": [0.06, 0.04, 0.02]},
        "friction": {"coefficient": float(friction)},
    }


REACHED_M = 1e-3


@dataclass
class LoopOptions:
    namespace: str = api.NAMESPACE
    points: int = 60
    speed: float = 0.15
    paths: tuple[str, ...] = ("line", "helix")  # PATHS keys, run in this order
    arm: ArmParams | None = None          # nominal arm (default: Table I, consistent rule)
    hidden: dict | None = None            # the mock's physics: block
    effects: list[str] | None = None      # the doctor's candidates (None: its library)
    max_effects: int = 3
    # every sample the doctor reads is settled or smoothly moving (the ramps are left
    # out), so plain least squares: a robust loss would discount exactly the path samples
    # around the reversals where friction shows
    loss: str = "linear"
    max_samples: int = 1200               # the doctor reads at most this many samples
    path_rate_hz: float = 10.0            # path-run samples per second the doctor reads
    path_block_s: float = 1.0             # path runs are held out in blocks this long
    hold_s: float = 1.5                   # identification schedule: hold per pose
    ramp_s: float = 0.4
    steps: int = 1                        # load steps per tendon
    sweep_angles: int = 3                 # bending planes per section
    combined_poses: int = 4
    parts: tuple[str, ...] = ("pretension", "tendon_steps", "plane_sweep", "combined")
    work_dir: Path = Path("out/loop")
    output: Path = Path("out/loop.png")
    tension_max: float = 250.0
    settle_s: float = 0.6
    env: dict[str, str] | None = None
    domain_id: int | None = None
    startup_timeout_s: float = 60.0
    log_dir: Path | None = None
    mock: MockSettings = field(default_factory=MockSettings)  # as the main job runs it


@dataclass
class PhaseResult:
    label: str                            # "nominal model" / "doctor's model"
    jobs: list[JobResult] = field(default_factory=list)

    def errors(self, job: JobResult) -> np.ndarray:
        """Measured tip against the *requested* waypoint, at the waypoint times."""
        return np.linalg.norm(job.measured - job.targets, axis=1)

    def rms_m(self, job: JobResult, keep: np.ndarray | None = None) -> float:
        e = self.errors(job) if keep is None else self.errors(job)[keep]
        return float(np.sqrt(np.mean(e ** 2)))


@dataclass
class LoopResult:
    before: PhaseResult
    after: PhaseResult
    verdict: object = None
    statement: str = ""
    claimed_rms_m: dict = field(default_factory=dict)  # the diagnosis' before/after claim
    exported: Path | None = None
    bag: Path | None = None
    figure: Path | None = None
    seconds: dict = field(default_factory=dict)

    def scored(self, index: int) -> np.ndarray:
        """Waypoints both plans reach (a clipped waypoint measures the workspace, not the
        model): their planning models put the tip within 1 mm of the request."""
        b, a = self.before.jobs[index], self.after.jobs[index]
        return (b.reach_residual <= REACHED_M) & (a.reach_residual <= REACHED_M)

    def rows(self) -> list[tuple[str, float, float, float, int, int]]:
        """(path, before mm, after mm, reduction %, scored, waypoints) per path."""
        out = []
        for k, (b, a) in enumerate(zip(self.before.jobs, self.after.jobs, strict=True)):
            keep = self.scored(k)
            if not keep.any():
                continue
            rb, ra = self.before.rms_m(b, keep) * 1e3, self.after.rms_m(a, keep) * 1e3
            out.append((b.name, rb, ra, 100.0 * (1.0 - ra / rb) if rb > 0 else 0.0,
                        int(keep.sum()), len(keep)))
        return out


def quick_options(**overrides) -> LoopOptions:
    """The suite's short loop: the line alone at 20 waypoints, and an identification
    schedule of three bending planes per section and four combined poses, each held 1 s
    (no tendon steps).  It runs every step of the loop; it is too short to show friction
    (the path runs show it, along the helix), so the suite runs it with the weight alone
    hidden, and ``tendon-arm loop`` is the demonstration of both."""
    quick = dict(points=20, paths=("line",), hold_s=1.0, ramp_s=0.3, sweep_angles=3,
                 combined_poses=4, parts=("pretension", "plane_sweep", "combined"))
    return LoopOptions(**{**quick, **overrides})


def _write_files(options: LoopOptions, work: Path) -> tuple[ArmParams, Path, Path]:
    nominal = options.arm or load_arm().with_variant("consistent")
    nominal_file = work / "nominal_arm.yaml"
    nominal.save(nominal_file)
    hidden = options.hidden if options.hidden is not None else tilted_weight_and_friction()
    data = nominal.to_dict()
    data["physics"] = hidden
    hidden_file = work / "hidden_physics.yaml"
    hidden_file.write_text(yaml.safe_dump(data, sort_keys=False))
    return nominal, nominal_file, hidden_file


def _identification_session(bag: Path, nominal_file: Path, options: LoopOptions, env: dict,
                            log_path: Path) -> None:
    """``tendon-arm record`` through the running driver: the doctor's excitation schedule
    (tendon steps, a plane sweep, combined poses, each held), recorded into ``bag``."""
    cmd = [sys.executable, "-c",
           "import sys; from tendon_arm_ros.cli import main; sys.exit(main())",
           "record", "--out", str(bag), "--arm", str(nominal_file),
           "--namespace", options.namespace, "--hold", f"{options.hold_s:g}",
           "--ramp", f"{options.ramp_s:g}", "--steps", str(options.steps),
           "--sweep-angles", str(options.sweep_angles),
           "--combined", str(options.combined_poses), "--parts", ",".join(options.parts),
           "--cycles", "1", "--rate", "40",
           "--timeout", "40"]
    with log_path.open("w") as fh:
        proc = subprocess.run(cmd, env=env, stdout=fh, stderr=subprocess.STDOUT,
                              timeout=600)
    if proc.returncode != 0:
        tail = log_path.read_text()[-1500:]
        raise SessionError(f"the identification session failed (exit {proc.returncode}): {tail}")


def _start_path_recording(bag: Path, options: LoopOptions, env: dict, log_path: Path,
                          timeout_s: float = 40.0) -> subprocess.Popen:
    """``tendon-arm record --record-only``: records whatever drives the arm (the ik
    node's executions) until it is interrupted; returns once it records."""
    cmd = [sys.executable, "-c",
           "import sys; from tendon_arm_ros.cli import main; sys.exit(main())",
           "record", "--out", str(bag), "--record-only", "--namespace", options.namespace,
           "--timeout", "40"]
    fh = log_path.open("w")
    proc = subprocess.Popen(cmd, env=env, stdout=fh, stderr=subprocess.STDOUT)
    deadline = time.monotonic() + timeout_s
    while "recording without driving" not in log_path.read_text():
        if proc.poll() is not None or time.monotonic() > deadline:
            _stop_recording(proc)
            raise SessionError(f"the path recording did not start: "
                            f"{log_path.read_text()[-1500:]}")
        time.sleep(0.1)
    return proc


def _stop_recording(proc: subprocess.Popen, timeout_s: float = 30.0) -> None:
    """Ctrl-C, as a user ends ``record --record-only``: the bag is closed on the way out."""
    stop_process(proc, timeout_s)
    if proc.returncode not in (0, 130):
        raise SessionError(f"the path recording ended with exit {proc.returncode}")


def session_recording(paths_bag: Path, identification_bag: Path, options: LoopOptions):
    """What the doctor reads, from the two bags (:func:`compose_session`)."""
    from tendon_arm_ros.recordings import read_recording

    return compose_session(read_recording(paths_bag), read_recording(identification_bag),
                           options)


def compose_session(paths, holds, options: LoopOptions):
    """The path runs (``path_rate_hz`` samples a second, held out in ``path_block_s``
    blocks) and then the settled second half of every identification pose, at most
    ``max_samples`` in all, as one recording in time order."""
    from tendon_arm_ros.diagnosis.doctor import settled_samples
    from tendon_arm_ros.recordings import concatenate, time_blocks

    settled = settled_samples(holds)
    if settled is not None:
        holds = holds.select(settled)
    dt = float(np.median(np.diff(paths.time))) if paths.n_samples > 1 else 1.0
    paths = paths.select(np.arange(0, paths.n_samples,
                                   max(1, round(1.0 / (options.path_rate_hz * dt)))))
    budget = max(1, options.max_samples - paths.n_samples)
    holds = holds.select(np.arange(0, holds.n_samples,
                                   max(1, int(np.ceil(holds.n_samples / budget)))))
    session = concatenate([time_blocks(paths, options.path_block_s), holds],
                          source="loop session (path runs + identification holds)")
    session.metadata["path_samples"] = str(paths.n_samples)
    return session


def _diagnose(recording, nominal_file: Path, options: LoopOptions, work: Path, env: dict,
              log) -> tuple[dict, Path]:
    """``tendon-arm diagnose`` on the session, as a user runs it, in a process of its own
    at a lower priority (the driver keeps its link while the doctor computes)."""
    from tendon_arm_ros.recordings import write_csv

    session = write_csv(recording, work / "loop_session.csv")
    log(f"doctor: {recording.n_samples} samples ({recording.metadata.get('path_samples')} "
        f"from the path runs), {recording.n_markers} markers")
    exported = work / "fitted_arm.yaml"
    cmd = ["nice", "-n", "10", sys.executable, "-c",
           "import sys; from tendon_arm_ros.cli import main; sys.exit(main())",
           "diagnose", str(session), "--arm", str(nominal_file), "--json", "--quiet",
           "--loss", options.loss, "--max-effects", str(options.max_effects),
           "--no-settle", "--export", str(exported)]
    if options.effects:
        cmd += ["--effects", ",".join(options.effects)]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=900)
    if proc.returncode != 0 or not exported.is_file():
        raise SessionError(f"tendon-arm diagnose failed (exit {proc.returncode}): "
                        f"{(proc.stderr or proc.stdout)[-1500:]}")
    (work / "diagnosis.json").write_text(proc.stdout)
    return json.loads(proc.stdout), exported


def _run_phase(session: StackSession, monitor: StackMonitor, label: str, jobs,
               options: LoopOptions, log) -> PhaseResult:
    phase = PhaseResult(label)
    for name, targets in jobs:
        job = run_job(session, monitor, name, targets, settle_s=options.settle_s,
                      tension_cap=options.tension_max, log=log)
        if job.link_losses or job.faults:
            raise SessionError(f"{label}, {name}: the driver went safe during the motion "
                               f"({job.link_losses} link losses, faults {job.faults})")
        phase.jobs.append(job)
    return phase


def run_closed_loop(options: LoopOptions, log=print) -> LoopResult:
    work = options.work_dir
    work.mkdir(parents=True, exist_ok=True)
    _nominal, nominal_file, hidden_file = _write_files(options, work)
    jobs = _jobs(options.points, options.paths)
    ik = {"speed": options.speed, "unreachable_policy": "clip",
          "tension_max": float(options.tension_max)}
    config = mock_stack_config(options.namespace, arm_file=str(nominal_file),
                               physics_file=str(hidden_file), mock=options.mock,
                               overrides={"ik_node": ik})
    session = StackSession(config, env=options.env, domain_id=options.domain_id,
                           log_dir=options.log_dir, node_name="tendon_arm_loop")
    env = session.env
    bag = work / "identification_bag"
    paths_bag = work / "path_runs_bag"
    for old in (bag, paths_bag):
        if old.exists():
            shutil.rmtree(old)
    seconds: dict[str, float] = {}
    t0 = time.monotonic()
    try:
        log("starting the mock (hidden physics), driver, fk and ik (nominal arm file) ...")
        session.start()
        monitor = StackMonitor(session)
        session.wait(lambda: monitor.stack_ready() and execute_ready(session),
                     options.startup_timeout_s, "the stack")
        recorder = _start_path_recording(paths_bag, options, env, work / "record_paths.log")
        try:
            before = _run_phase(session, monitor, "nominal model", jobs, options, log)
        finally:
            _stop_recording(recorder)
        seconds["run (nominal)"] = time.monotonic() - t0
        t1 = time.monotonic()
        log("identification session: the excitation schedule through the driver, recorded")
        _identification_session(bag, nominal_file, options, env, work / "record.log")
        seconds["record"] = time.monotonic() - t1
        t1 = time.monotonic()
        # the motors off while the doctor computes, as an operator leaves an arm that
        # waits for minutes: a holding arm keeps the whole stack busy (the simulated rod
        # re-solved for every tension wobble), and the doctor shares the machine with it
        log(f"{api.ENABLE} (False): {session.enable_motors(False)}")
        recording = session_recording(paths_bag, bag, options)
        diagnosis, exported = _diagnose(recording, nominal_file, options, work, env, log)
        seconds["diagnose"] = time.monotonic() - t1
        log(f"doctor: {diagnosis.get('statement', '')}")
        t2 = time.monotonic()
        # whatever happened to the driver meanwhile (a link loss turns the motors off and
        # keeps them off), the operator resets and enables it before the next run
        session.recover_driver(log)
        session.set_parameters(f"{options.namespace}/{api.IK_NODE}",
                               {"arm_file": str(exported)})
        session.set_parameters(f"{options.namespace}/{api.FK_NODE}",
                               {"model_file": str(exported)})
        after = _run_phase(session, monitor, "doctor's model", jobs, options, log)
        seconds["run (doctor's model)"] = time.monotonic() - t2
    finally:
        codes = session.close()
        log("stopped " + ", ".join(f"{n} ({c})" for n, c in codes.items()))
    seconds["total"] = time.monotonic() - t0
    result = LoopResult(before=before, after=after, verdict=diagnosis.get("verdict"),
                        statement=diagnosis.get("statement", ""),
                        claimed_rms_m=_claimed(diagnosis), exported=exported, bag=bag,
                        seconds=seconds)
    result.figure = plot(result, options.output)
    write_result(result, work / "loop_result.json")
    return result


def write_result(result: LoopResult, path: Path) -> Path:
    """Every waypoint of both phases (requested, planned, measured tips in metres, times
    in seconds) with the summary rows, for a reader who wants more than the table."""
    def job(j: JobResult) -> dict:
        return {"name": j.name, "times_s": j.times.tolist(), "targets_m": j.targets.tolist(),
                "planned_m": j.planned.tolist(), "measured_m": j.measured.tolist(),
                "reach_residual_m": j.reach_residual.tolist(), "lag_s": j.lag_s,
                "lagged_rms_m": j.lagged_rms_m, "start_delay_s": j.start_delay_s}

    data = {"rows": [dict(zip(("path", "before_mm", "after_mm", "reduction_pct", "scored",
                               "waypoints"), r, strict=True)) for r in result.rows()],
            "verdict": result.verdict, "statement": result.statement,
            "claimed_rms_m": result.claimed_rms_m, "seconds": result.seconds,
            "before": [job(j) for j in result.before.jobs],
            "after": [job(j) for j in result.after.jobs]}
    path.write_text(json.dumps(data, indent=1))
    return path


#: the paths the loop can run: name -> waypoints for a number of points
PATHS = {"line": paper_line, "helix": reachable_helix}


def _jobs(points: int, paths: tuple[str, ...]) -> list[tuple[str, np.ndarray]]:
    return [(name, PATHS[name](points)) for name in paths]


def _claimed(diagnosis: dict) -> dict:
    """The held-out RMS the diagnosis claims for its baseline and its final model (m)."""
    return {"baseline": (diagnosis.get("baseline") or {}).get("heldout_rms_m"),
            "final": (diagnosis.get("final_model") or {}).get("heldout_rms_m")}


def summary_lines(result: LoopResult) -> list[str]:
    lines = ["", "tip error at the waypoint times (measured tip vs requested waypoint, RMS):",
             f"  {'path':<8}{'nominal model':>16}{'doctor model':>16}{'reduction':>12}"]
    for name, before, after, red, scored, total in result.rows():
        lines.append(f"  {name:<8}{before:>13.2f} mm{after:>13.2f} mm{red:>11.0f} %"
                     f"   ({scored} of {total} waypoints reached by both plans)")
    for b, a in zip(result.before.jobs, result.after.jobs, strict=True):
        lines.append(
            f"  {b.name}: the measured tip lags the plan by {b.lag_s:.2f} s / {a.lag_s:.2f} s "
            f"(without the lag, against the plan: {b.lagged_rms_m * 1e3:.2f} mm / "
            f"{a.lagged_rms_m * 1e3:.2f} mm); the tensions lag it by {b.tension_lag_s:.2f} s "
            f"/ {a.tension_lag_s:.2f} s; fk_node tip vs measured {b.fk_vs_measured_m * 1e3:.2f}"
            f" mm / {a.fk_vs_measured_m * 1e3:.2f} mm; the driver started it "
            f"{b.start_delay_s:.2f} s / {a.start_delay_s:.2f} s after its stamp")
    verdict = result.verdict if isinstance(result.verdict, str) else \
        " + ".join(map(str, result.verdict or []))
    base, final = result.claimed_rms_m.get("baseline"), result.claimed_rms_m.get("final")
    if base and final:
        lines += ["", f"the doctor's claim (its held-out samples): {base * 1e3:.2f} mm -> "
                      f"{final * 1e3:.2f} mm RMS ({100 * (1 - final / base):.0f} % lower)"]
    lines += ["", f"doctor's verdict: {verdict}", f"  {result.statement}",
              f"exported model: {result.exported}",
              "time: " + ", ".join(f"{k} {v:.0f} s" for k, v in result.seconds.items())]
    if result.figure:
        lines.append(f"figure: {result.figure}")
    return lines


def plot(result: LoopResult, output: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    output.parent.mkdir(parents=True, exist_ok=True)
    n = len(result.before.jobs)
    fig, axes = plt.subplots(n, 3, figsize=(15, 4.8 * n), squeeze=False)
    for k, (row, b, a) in enumerate(zip(axes, result.before.jobs, result.after.jobs,
                                        strict=True)):
        keep = result.scored(k)  # the printed table's waypoints, so the numbers agree
        for ax, (i, j, view) in zip(row[:2], [(0, 1, "top (x-y)"), (0, 2, "side (x-z)")],
                                    strict=True):
            ax.plot(b.targets[:, i], b.targets[:, j], "k--", lw=1, label="requested")
            ax.plot(b.measured[:, i], b.measured[:, j], "C3.-", ms=3, lw=0.8,
                    label="measured, nominal model "
                          f"({result.before.rms_m(b, keep) * 1e3:.1f} mm)")
            ax.plot(a.measured[:, i], a.measured[:, j], "C2.-", ms=3, lw=0.8,
                    label="measured, doctor's model "
                          f"({result.after.rms_m(a, keep) * 1e3:.1f} mm)")
            if not keep.all():
                ax.plot(b.targets[~keep, i], b.targets[~keep, j], "kx", ms=5,
                        label=f"outside the workspace, not scored ({int((~keep).sum())})")
            ax.set_xlabel("xyz"[i] + " (m)")
            ax.set_ylabel("xyz"[j] + " (m)")
            ax.set_aspect("equal", adjustable="datalim")
            ax.grid(True, alpha=0.3)
            ax.set_title(f"{b.name}, {view}", fontsize=10)
        row[0].legend(loc="best", fontsize=8)
        ax = row[2]
        ax.plot(b.times, result.before.errors(b) * 1e3, "C3-", label="nominal model")
        ax.plot(a.times, result.after.errors(a) * 1e3, "C2-", label="doctor's model")
        if not keep.all():
            ax.plot(a.times[~keep], result.after.errors(a)[~keep] * 1e3, "kx", ms=5,
                    label="outside the workspace, not scored")
        ax.set_xlabel("time from the trajectory start (s)")
        ax.set_ylabel("tip error at the waypoint (mm)")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
        ax.set_title(f"{b.name}: tip error at the waypoint times", fontsize=10)
    verdict = result.verdict if isinstance(result.verdict, str) else \
        " + ".join(map(str, result.verdict or []))
    fig.suptitle(f"closing the loop: the doctor's verdict '{verdict}'", fontsize=12)
    fig.tight_layout()
    fig.savefig(output, dpi=100)
    plt.close(fig)
    return output
