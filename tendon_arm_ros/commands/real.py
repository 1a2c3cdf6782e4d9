"""``tendon-arm real-chain``: convert, calibrate, diagnose and export a real robot's
recordings in one go (``docs/real_data.md``)."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    rc = sub.add_parser("real-chain", help="a real robot's recordings: read them through a "
                                           "mapping, calibrate on train, diagnose, judge on val")
    rc.add_argument("--train", type=Path, required=True, help="training recording (CSV)")
    rc.add_argument("--val", type=Path, required=True, help="validation recording (CSV)")
    rc.add_argument("--mapping", type=Path, required=True, metavar="MAP.yaml",
                    help="column mapping of the files (docs/real_data.md)")
    rc.add_argument("--arm", type=Path, required=True, help="the robot's nominal arm file")
    rc.add_argument("--out", type=Path, required=True, metavar="DIR",
                    help="where the arm files, report.json and figures go")
    rc.add_argument("--fit", default=None, help="calibration parameters (default: "
                                                "registration, series springs, B, offsets)")
    rc.add_argument("--no-figures", action="store_true")
    rc.add_argument("--json", action="store_true", help="print report.json to stdout")
    rc.set_defaults(func=run_real_chain)


def run_real_chain(args: argparse.Namespace) -> int:
    # The chain's linear algebra is thousands of 9 x 9 problems: BLAS threads only contend
    # for the cores (on the shared 2-core host: 555 s wall for 33 s of CPU with the default
    # threads, 47 s with one).  Set before numpy loads; a user's own setting wins.
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    from ..real_robot.chain import run_chain

    def say(msg: str) -> None:
        print(msg, file=sys.stderr)

    report = run_chain(args.train, args.val, args.mapping, args.arm, args.out,
                       fit=args.fit, figures=not args.no_figures, progress=say)
    if args.json:
        print(json.dumps(report.to_dict(), indent=2, default=str))
        return 0
    print(report.table())
    print(report.samples_line())
    print(report.noise_line())
    sel = report.selection
    print(f"selection: the doctor fitted on {sel['fitted_on_groups']} of train's patterns and "
          f"selected on the other {sel['selected_on_groups']} ({sel['selected_on_samples']} "
          f"samples, grouped fold {sel['fold'] + 1} of {sel['folds']}); val only scores")
    if report.patterns:
        print(report.patterns_table())
    reg = report.registration
    print(f"registration (base -> measuring frame): translation "
          f"{[round(1e3 * v, 2) for v in reg['translation_m']]} mm, rotation "
          f"{reg['rotation_deg']:.2f} deg, tip marker {1e3 * reg['tip_marker_offset_m']:.2f} mm "
          "beyond the tip")
    for w in report.calibration.get("warnings", []):
        print(f"  calibration: {w}")
    print(f"doctor: {report.diagnosis['statement']}")
    for w in report.diagnosis.get("warnings", []):
        print(f"  warning: {w}")
    t = report.timing_s
    refit = f", refit {t['refit']:.1f} s" if "refit" in t else ""
    print(f"time: calibrate {t['calibrate']:.1f} s, diagnose {t['diagnose']:.1f} s{refit}, "
          f"total {t['total']:.1f} s")
    print(f"wrote {', '.join(sorted(report.files.values()))}")
    return 0
