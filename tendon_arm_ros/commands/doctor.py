"""``tendon-arm diagnose`` and ``tendon-arm prove``: the mismatch doctor."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

SELECTIONS = ("conditional", "shortlist")  # the doctor's search strategies by name


def register(sub: argparse._SubParsersAction) -> None:
    d = sub.add_parser("diagnose", help="locate a model/recording mismatch, name the missing "
                                        "physics, model it and show the fit improve")
    d.add_argument("recording", help="recording: CSV, or a rosbag2 bag (MCAP or sqlite3)")
    d.add_argument("--arm", default=None, help="arm YAML (default: the package's arm.yaml)")
    d.add_argument("--json", action="store_true", help="print the diagnosis as JSON")
    d.add_argument("--export", metavar="ARM.yaml",
                   help="write the augmented model (arm file with an effects: block)")
    d.add_argument("--report", metavar="DIR", help="write a Markdown/HTML report with figures")
    d.add_argument("--effects", default=None,
                   help="comma-separated candidates to try (default: all thirteen)")
    d.add_argument("--noise-floor", type=float, default=None, metavar="M",
                   help="3-D measurement noise RMS in m (default: measured from repeated "
                        "samples at a hold)")
    d.add_argument("--max-effects", type=int, default=2,
                   help="largest combination forward selection may build (default 2)")
    d.add_argument("--seed", type=int, default=0, help="seed of the held-out pose split")
    d.add_argument("--loss", default="linear", choices=("linear", "soft_l1", "huber", "cauchy"),
                   help="fit loss; soft_l1 for sessions with transients (scale 3 sigma)")
    d.add_argument("--selection", choices=SELECTIONS, default="conditional",
                   help="forward selection conditional on the current model with a second look "
                        "(default), or the older shortlist ranked against the baseline")
    d.add_argument("--no-settle", action="store_true",
                   help="fit every sample (default: only the settled second half of each "
                        "schedule segment, when the recording holds its poses)")
    d.add_argument("--arm-tolerance", type=float, default=None, metavar="REL",
                   help="relative uncertainty of the arm file's B and tendon radii (default: "
                        "the doctor's, 0.005): a rescaling within it is no finding, and the "
                        "parameter intervals carry what it allows; lower it for a calibrated "
                        "arm")
    d.add_argument("--quiet", action="store_true", help="no progress on stderr")
    d.set_defaults(func=run_diagnose)

    p = sub.add_parser("prove", help="diagnose recordings with a concealed effect, blind, and "
                                     "score the doctor")
    p.add_argument("--trials", type=int, default=None,
                   help="number of trials (default 160; with --real 90)")
    p.add_argument("--selection", choices=SELECTIONS, default="conditional",
                   help="the doctor's selection rule (shortlist: the older one, a baseline)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true", help="print the full result as JSON")
    p.add_argument("--jobs", type=int, default=None, help="parallel jobs (default: all cores)")
    p.add_argument("--backend", choices=("loky", "dask", "threading", "sequential"),
                   default="loky", help="joblib backend (dask needs --scheduler)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="dask.distributed scheduler address, e.g. tcp://10.0.0.5:8786")
    p.add_argument("--arm", default=None, help="nominal arm YAML (default: the package's)")
    p.add_argument("--source", choices=("auto", "physics", "augmented"), default="auto",
                   help="generator of the truth (auto: the physics simulator when installed)")
    p.add_argument("--quiet", action="store_true", help="no per-trial progress on stderr")
    real = p.add_argument_group(
        "on a real robot's recording (--real; docs/real_data.md, 'Proof on the real "
        "recordings'): the arm (--arm, default the FTDCR v4's) is calibrated on the "
        "recording once, and each trial conceals a known effect in a random subset of its "
        "patterns, with the robot's own residual underneath")
    real.add_argument("--real", action="store_true",
                      help="prove on a real recording instead of simulated ones")
    real.add_argument("--recording", type=Path, default=None, metavar="THEIR.csv",
                      help="the robot's recording (default: the shared FTDCR v4 train file)")
    real.add_argument("--mapping", type=Path, default=None, metavar="MAP.yaml",
                      help="its column mapping (default: config/robots/opencr_v4_mapping.yaml)")
    real.add_argument("--calibrated", type=Path, default=None, metavar="ARM.yaml",
                      help="a calibrated arm file to use as the reference (with its "
                           "registration, e.g. real-chain's calibrated_arm.yaml) instead of "
                           "calibrating")
    real.add_argument("--reference", choices=("saturated", "diagnosed", "calibrated"),
                      default="saturated",
                      help="what the concealed effects are put on and named against: the "
                           "arm after real-chain's doctor with the robot's own share of "
                           "every stateless actuation and capture candidate fitted on the "
                           "whole recording (default), the arm after real-chain's doctor "
                           "alone, or the calibrated arm alone")
    real.add_argument("--gates", choices=("significance", "relative", "real"),
                      default="significance",
                      help="the doctor's gates in every trial: a held-out improvement "
                           "consistent across the held-out patterns (one-sided Wilcoxon "
                           "signed-rank test, p < 0.01; default), the doctor's relative gates "
                           "(10 %% / 30 %%), or "
                           "real-chain's looser relative ones (3 %% / 5 %%)")
    real.add_argument("--cache", type=Path, default=None, metavar="DIR",
                      help="keep the calibration in DIR for the next run with the same files")
    real.add_argument("--out", type=Path, default=None, metavar="DIR",
                      help="write prove_real.json and prove_real.md there")
    real.add_argument("--candidates", default=None,
                      help="comma-separated effects the doctor tries in every trial (default: "
                           "the nine the prover conceals); only these are concealed")
    real.add_argument("--patterns", type=int, default=None,
                      help="patterns drawn per trial (default 0: every pattern, each trial "
                           "its own held-out split)")
    real.add_argument("--fit-samples", type=int, default=None,
                      help="training rows the doctor fits each candidate on (default 200)")
    p.set_defaults(func=run_prove)


def _search(selection: str):
    """The doctor's search strategy by its name on the command line (None: its default);
    the shortlist is the benchmarks' baseline."""
    if selection == "shortlist":
        from ..bench.shortlist_search import ShortlistSearch

        return ShortlistSearch()
    return None


def _progress(quiet: bool):
    if quiet:
        return None
    return lambda msg: print(msg, file=sys.stderr, flush=True)


def run_diagnose(args: argparse.Namespace) -> int:
    from ..diagnosis.doctor import Doctor
    from ..model.arm_file import load_arm
    from ..recordings import read_recording

    rec = read_recording(args.recording)
    arm = load_arm(args.arm)
    candidates = None
    if args.effects:
        candidates = [e.strip() for e in args.effects.split(",") if e.strip()]
    doc = Doctor(candidates, noise_floor_m=args.noise_floor, max_effects=args.max_effects,
                 seed=args.seed, loss=args.loss, search=_search(args.selection),
                 settle=not args.no_settle,
                 **({} if args.arm_tolerance is None else {"arm_tolerance": args.arm_tolerance}),
                 progress=_progress(args.quiet or args.json)).fit(rec, arm)
    if args.export:
        doc.export(args.export)
    if args.report:
        from ..diagnosis.doctor_report import write_report

        files = write_report(doc, args.report)
        print(f"report: {files.html}", file=sys.stderr)
    d = doc.diagnosis_
    if args.json:
        print(json.dumps(d.to_dict(), indent=2, default=float))
        return 0
    print(f"verdict: {d.verdict if isinstance(d.verdict, str) else ' + '.join(d.verdict)}"
          f" ({d.status.replace('_', ' ')})")
    print(d.statement)
    b = d.baseline
    print(f"baseline: train {b['train_rms_m'] * 1e3:.2f} mm, held-out "
          f"{b['heldout_rms_m'] * 1e3:.2f} mm; final held-out "
          f"{d.final_model['heldout_rms_m'] * 1e3:.2f} mm; noise floor "
          f"{d.noise_floor_m * 1e3:.2f} mm ({d.timing_s:.1f} s)")
    print("candidates:")
    for f in d.findings:
        name = f.effect if isinstance(f.effect, str) else "+".join(f.effect)
        print(f"  {name:24s} held-out {f.heldout_rms_m * 1e3:8.3f} mm  dIC {f.delta_ic:+10.1f}  "
              f"{'ACCEPTED' if f.accepted else 'rejected'}: {f.reason}")
    for w in d.warnings:
        print(f"warning: {w}")
    if args.export:
        print(f"exported: {args.export}")
    return 0


def run_prove(args: argparse.Namespace) -> int:
    from ..diagnosis.prove import prove, report_json

    if args.real:
        args.trials = 90 if args.trials is None else args.trials
    elif args.trials is None:
        args.trials = 160
    if args.trials < 1:
        raise ValueError("--trials must be >= 1")
    if args.real:
        return run_prove_real(args)
    report = prove(args.trials, args.seed, jobs=args.jobs, backend=args.backend,
                   scheduler=args.scheduler, nominal_path=args.arm, source=args.source,
                   progress=_progress(args.quiet or args.json), search=_search(args.selection))
    print(report_json(report) if args.json else report.text())
    return 0


def run_prove_real(args: argparse.Namespace) -> int:
    """``prove --real``: concealed effects in a real recording (real_robot/prove.py)."""
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")  # thousands of 9 x 9 problems: threads only contend
    from ..real_robot import prove as real
    from ..real_robot.chain import REAL_ARM_RULES

    repo = Path(__file__).resolve().parents[2]
    recording = args.recording or (repo.parent / "shared" / "data" / "real" / "opencr_mujoco_v4"
                                   / "tdcr_sysid_20260511-183002_train.csv")
    mapping = args.mapping or repo / "config" / "robots" / "opencr_v4_mapping.yaml"
    arm = Path(args.arm) if args.arm else repo / "config" / "robots" / "opencr_v4.yaml"
    for what, path in (("recording", recording), ("mapping", mapping), ("arm", arm)):
        if not Path(path).exists():
            raise ValueError(f"prove --real: the {what} {path} does not exist (--{what})")
    options = {k: v for k, v in (("patterns", args.patterns),
                                 ("fit_samples", args.fit_samples)) if v is not None}
    if args.candidates:
        options["candidates"] = [c.strip() for c in args.candidates.split(",") if c.strip()]
        # conceal only what the doctor may name
        options["effects"] = [e for e in real.REAL_EFFECTS if e in options["candidates"]]
        if not options["effects"]:
            raise ValueError("prove --real: --candidates holds none of the effects the prover "
                             f"conceals ({', '.join(real.REAL_EFFECTS)})")
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
        options["log_path"] = args.out / "prove_real_trials.jsonl"
    report = real.prove_real(recording, mapping, arm, args.trials, args.seed,
                             jobs=args.jobs or 1, calibrated_path=args.calibrated,
                             diagnosed=args.reference != "calibrated",
                             saturate=None if args.reference == "saturated" else (),
                             rules={"significance": real.TRIAL_RULES, "relative":
                                    real.RELATIVE_RULES, "real": REAL_ARM_RULES}[args.gates],
                             cache_dir=args.cache, progress=_progress(args.quiet or args.json),
                             **options)
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "prove_real.json").write_text(json.dumps(report.to_dict(), indent=2,
                                                             default=float))
        (args.out / "prove_real.md").write_text(report.markdown() + "\n")
    print(json.dumps(report.to_dict(), indent=2, default=float) if args.json else report.text())
    return 0
