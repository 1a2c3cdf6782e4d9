"""``tendon-arm convert | record | calibrate | report``: recordings and calibration.

Heavy imports (scipy, matplotlib, rosbags, rclpy) happen inside the functions.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ..interfaces import NAMESPACE
from . import CommandLineError


def register(sub: argparse._SubParsersAction) -> None:
    cv = sub.add_parser("convert", help="convert a recording (rosbag2 bag or CSV) to CSV or a bag")
    cv.add_argument("recording", type=Path, help="bag directory, .mcap, .db3 or .csv")
    out = cv.add_mutually_exclusive_group(required=True)
    out.add_argument("--csv", type=Path, metavar="OUT.csv", help="write the CSV schema")
    out.add_argument("--bag", type=Path, metavar="OUT_DIR", help="write a rosbag2 bag")
    cv.add_argument("--storage", choices=("mcap", "sqlite3"), default="mcap",
                    help="storage of --bag (default mcap)")
    cv.add_argument("--mapping", type=Path, metavar="MAP.yaml",
                    help="read a third-party CSV through this column mapping (which column "
                         "is which tendon, units, sign, markers; docs/real_data.md)")
    _bag_read_args(cv)
    cv.set_defaults(func=run_convert)

    rec = sub.add_parser("record", help="drive the arm through the excitation schedule and "
                                        "record tensions and markers into an MCAP bag")
    rec.add_argument("--out", type=Path, required=True, metavar="BAG_DIR",
                     help="new bag directory to create")
    rec.add_argument("--arm", type=Path, help="arm file for the schedule's tension levels "
                                               "(default: the package's Table I arm)")
    rec.add_argument("--start-mock", action="store_true",
                     help="start mock_hardware_node and driver_node as subprocesses first")
    rec.add_argument("--physics", type=Path, metavar="FILE",
                     help="with --start-mock: the mock's physics_file parameter")
    rec.add_argument("--namespace", default=NAMESPACE)
    rec.add_argument("--hold", type=float, default=1.0, help="s at each pose (default 1.0)")
    rec.add_argument("--ramp", type=float, default=0.5, help="s of ramp into each pose (0.5)")
    rec.add_argument("--steps", type=int, default=4, help="load steps per tendon (4)")
    rec.add_argument("--sweep-angles", type=int, default=12, help="bending planes (12)")
    rec.add_argument("--combined", type=int, default=16, help="random multi-section poses (16)")
    rec.add_argument("--cycles", type=int, default=2, help="repetitions of the schedule (2)")
    rec.add_argument("--parts", default="pretension,tendon_steps,plane_sweep,combined",
                     help="schedule parts, comma separated")
    rec.add_argument("--max-poses", type=int, help="stop after this many poses (short sessions)")
    rec.add_argument("--rate", type=float, default=50.0, help="command rate in Hz (50)")
    rec.add_argument("--stations", help="marker stations when nothing publishes them, e.g. "
                                        "'1:0.5,1:1,2:1,3:1'")
    rec.add_argument("--timeout", type=float, default=20.0,
                     help="s to wait for the driver's tendon_states before giving up (20)")
    rec.add_argument("--seed", type=int, default=0)
    rec.add_argument("--record-only", action="store_true",
                     help="do not command anything: record whatever drives the arm (e.g. an "
                          "IK execute) until Ctrl-C or --duration")
    rec.add_argument("--duration", type=float, metavar="S",
                     help="with --record-only: stop after S seconds")
    rec.set_defaults(func=run_record)

    cal = sub.add_parser("calibrate", help="fit arm parameters to a recording")
    cal.add_argument("recording", type=Path, help="bag directory, .mcap, .db3 or .csv")
    cal.add_argument("--arm", type=Path, help="initial arm file (default: Table I)")
    cal.add_argument("--fit", default="B,plane_offset",
                     help="parameters: B, K, plane_offset, radius, optionally with a section "
                          "(B1, plane_offset3); comma separated (default B,plane_offset)")
    cal.add_argument("--segments", action="append", metavar="SECTION:K",
                     help="split SECTION into K constant-curvature segments with their own B "
                          "(repeatable)")
    cal.add_argument("--loss", default="linear",
                     choices=("linear", "soft_l1", "huber", "cauchy", "arctan"))
    cal.add_argument("--f-scale", type=float, default=0.005,
                     help="robust loss scale in m (default 0.005)")
    cal.add_argument("--bootstrap", type=int, default=50,
                     help="bootstrap refits over pose groups (default 50, 0 = off)")
    cal.add_argument("--folds", type=int, default=5, help="grouped held-out folds (5)")
    cal.add_argument("--out-arm", type=Path, metavar="FILE.yaml", help="write the fitted arm")
    cal.add_argument("--json", nargs="?", const="-", metavar="FILE",
                     help="JSON summary to FILE (or stdout without FILE)")
    cal.add_argument("--report", type=Path, metavar="DIR", help="write the report into DIR")
    cal.add_argument("--settle", type=float, default=0.0, metavar="S",
                     help="use only samples at least S s after their schedule segment began "
                          "(leaves out ramps and motion; needs segments; default 0 = all)")
    cal.add_argument("--progress", action="store_true", help="show a progress bar")
    _bag_read_args(cal)
    cal.set_defaults(func=run_calibrate)

    rep = sub.add_parser("report", help="report of one or more arm files against a recording")
    rep.add_argument("recording", type=Path)
    rep.add_argument("--arm", type=Path, action="append", required=True,
                     help="arm file to draw (repeatable; label = file name)")
    rep.add_argument("--out", type=Path, required=True, metavar="DIR")
    rep.add_argument("--title", default="Model vs recording")
    _bag_read_args(rep)
    rep.set_defaults(func=run_report)


def _bag_read_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--tolerance", type=float, default=None,
                   help="bag time matching tolerance in s (default 0.05)")


def _read(args: argparse.Namespace):
    from ..recordings import read_recording

    opts = {} if args.tolerance is None else {"tolerance": args.tolerance}
    rec = read_recording(args.recording, **opts)
    if rec.skipped or rec.skipped.notes:
        print(f"{args.recording}: {rec.skipped.summary()}"
              + "".join(f"; {n}" for n in rec.skipped.notes), file=sys.stderr)
    return rec


def run_convert(args: argparse.Namespace) -> int:
    from ..recordings import write_bag, write_csv

    if args.mapping is not None:
        from ..recordings.third_party import read_third_party

        rec = read_third_party(args.recording, args.mapping)
        if rec.skipped:
            print(f"{args.recording}: {rec.skipped.summary()}", file=sys.stderr)
    else:
        rec = _read(args)
    if args.csv:
        write_csv(rec, args.csv)
        print(f"wrote {args.csv}: {rec.n_samples} samples, {rec.n_markers} markers")
    else:
        write_bag(rec, args.bag, storage=args.storage)
        print(f"wrote {args.bag} ({args.storage}): {rec.n_samples} samples")
    return 0


def run_calibrate(args: argparse.Namespace) -> int:
    from ..calibration.arm_fit import Calibrator
    from ..model.arm_file import load_arm

    rec = _read(args)
    if args.settle > 0:
        if rec.segment is None:
            raise CommandLineError(f"{args.recording}: --settle needs schedule segments "
                               "(a 'segment' column or /tendon_arm/schedule_segment)")
        keep = rec.settled(args.settle)
        print(f"{args.recording}: --settle {args.settle}: using {int(keep.sum())} of "
              f"{rec.n_samples} samples", file=sys.stderr)
        rec = rec.select(keep)
    arm = load_arm(args.arm)
    cal = Calibrator(arm, args.fit, segments=args.segments, loss=args.loss,
                     f_scale=args.f_scale, n_bootstrap=args.bootstrap, n_folds=args.folds,
                     progress=args.progress).fit(rec)
    res = cal.result_
    summary = res.to_dict()
    if args.out_arm:
        res.arm.save(args.out_arm)
        summary["fitted_arm_file"] = str(args.out_arm)
    if args.report:
        from ..diagnosis.arm_report import calibration_report

        files = calibration_report(args.report, rec, res)
        summary["report"] = {"markdown": str(files.markdown), "html": str(files.html)}
    if args.json:
        text = json.dumps(summary, indent=2)
        if args.json == "-":
            print(text)
        else:
            Path(args.json).write_text(text + "\n")
    if args.json != "-":
        _print_summary(summary)
    return 0


def _print_summary(s: dict) -> None:
    print(f"calibrated {len(s['parameters'])} parameters on {s['n_samples']} samples "
          f"({s['n_pose_groups']} pose groups) in {s['fit_seconds']:.2f} s")
    for p in s["parameters"]:
        boot = p["ci95_bootstrap"]
        print(f"  {p['name']:<16} {p['initial']:>12.6g} -> {p['value']:<12.6g} {p['unit']:<6} "
              f"95% CI {p['ci95_jacobian'][0]:.6g} .. {p['ci95_jacobian'][1]:.6g}"
              + (f" (bootstrap {boot[0]:.6g} .. {boot[1]:.6g})" if boot else ""))
    ho = s["heldout_rms_m"]
    print(f"  RMS before {s['rms_before_m'] * 1e3:.3f} mm, train {s['rms_train_m'] * 1e3:.3f} mm"
          + (f", held-out {ho * 1e3:.3f} mm" if ho is not None else ""))
    for w in s["warnings"]:
        print(f"  warning: {w}")
    if "fitted_arm_file" in s:
        print(f"  fitted arm: {s['fitted_arm_file']}")
    if "report" in s:
        print(f"  report: {s['report']['html']}")


def run_report(args: argparse.Namespace) -> int:
    from ..diagnosis.arm_report import render_report
    from ..model.factory import load_model

    rec = _read(args)
    models = {}
    for path in args.arm:
        label = path.stem
        while label in models:
            label += "'"
        models[label] = load_model(path)
    files = render_report(args.out, rec, models, title=args.title)
    print(f"report: {files.markdown} and {files.html}")
    return 0


def run_record(args: argparse.Namespace) -> int:
    from ..model.arm_file import load_arm
    from ..recordings.excitation_schedule import ScheduleOptions, build_schedule

    if args.physics and not args.start_mock:
        raise CommandLineError("--physics applies only with --start-mock")
    if args.out.exists():
        raise CommandLineError(f"{args.out}: already exists; choose a new bag directory")
    if not args.rate > 0:
        raise CommandLineError(f"--rate must be > 0, got {args.rate}")
    if args.duration is not None and not (args.record_only and args.duration > 0):
        raise CommandLineError("--duration needs --record-only and a value > 0 s")
    stations = None
    if args.stations:
        stations = parse_stations_arg(args.stations)
    arm = load_arm(args.arm)
    schedule = build_schedule(arm, ScheduleOptions(
        hold=args.hold, ramp=args.ramp, steps=args.steps, sweep_angles=args.sweep_angles,
        combined=args.combined, cycles=args.cycles, seed=args.seed,
        parts=tuple(p.strip() for p in args.parts.split(",") if p.strip())))
    if args.max_poses:
        schedule = schedule.truncated(args.max_poses)
    from ..nodes.recorder import record_session  # rclpy, imported only here

    return record_session(args.out, schedule, namespace=args.namespace,
                          start_mock=args.start_mock, physics_file=args.physics,
                          rate=args.rate, marker_stations=stations,
                          state_timeout=args.timeout, drive=not args.record_only,
                          duration=args.duration)


def parse_stations_arg(text: str):
    import numpy as np

    rows = []
    for tok in text.split(","):
        sec, sep, frac = tok.partition(":")
        try:
            rows.append((int(sec), float(frac)))
        except ValueError:
            raise CommandLineError(f"--stations {tok!r}: expected SECTION:FRACTION, "
                               "e.g. 3:1.0") from None
        if not sep or rows[-1][0] < 1 or not 0 < rows[-1][1] <= 1:
            raise CommandLineError(f"--stations {tok!r}: need section >= 1 and fraction in (0, 1]")
    return np.array(rows, dtype=float)
