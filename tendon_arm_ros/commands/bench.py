"""``tendon-arm bench``: every benchmark, each beside a baseline from the same run."""

from __future__ import annotations

import argparse
import importlib
import json
import sys

# each section's modules, each with run(quick) -> rows; the ROS halves live in apps/
SECTIONS = {
    "model": ("tendon_arm_ros.bench.model", "tendon_arm_ros.bench.tension_solve"),
    "hardware": ("tendon_arm_ros.bench.hardware", "tendon_arm_ros.apps.bench_hardware"),
    "physics": ("tendon_arm_ros.bench.physics",),
    "nodes": ("tendon_arm_ros.apps.bench_nodes",),
    "diagnosis": ("tendon_arm_ros.bench.diagnosis",),
    "prove": ("tendon_arm_ros.bench.prove",),
}
OPT_IN = {"prove"}  # two full prover runs: only when asked for by --section


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="run the benchmarks (ratios against same-run baselines)")
    p.add_argument("--section", action="append", choices=SECTIONS,
                   help="run only this section (repeatable); default: all but prove")
    p.add_argument("--quick", action="store_true", help="fewer repetitions (smoke run)")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.set_defaults(func=run)


def _fmt(v: float | None) -> str:
    if v is None:
        return "-"
    a = abs(v)
    if a != 0 and (a < 1e-3 or a >= 1e6):
        return f"{v:.3g}"
    return f"{v:.4g}"


def run(args: argparse.Namespace) -> int:
    rows = []
    for name in args.section or [s for s in SECTIONS if s not in OPT_IN]:
        print(f"bench: running {name} ...", file=sys.stderr, flush=True)
        for module_name in SECTIONS[name]:
            try:
                module = importlib.import_module(module_name)
            except ModuleNotFoundError as exc:
                if exc.name == module_name:
                    print(f"bench: {module_name} of section {name!r} not available",
                          file=sys.stderr)
                    continue
                raise
            rows.extend(module.run(quick=args.quick))
    if args.json:
        print(json.dumps([r.to_dict() for r in rows], indent=2))
        return 0
    header = ("section", "benchmark", "value", "unit", "baseline", "baseline value", "ratio",
              "target")
    table = [header] + [
        (r.section, r.name, _fmt(r.value), r.unit, r.baseline_name, _fmt(r.baseline_value),
         (f"{r.ratio:.1f}x" if r.ratio is not None else "-"), r.target)
        for r in rows
    ]
    widths = [max(len(str(row[i])) for row in table) for i in range(len(header))]
    for k, row in enumerate(table):
        print("  ".join(str(c).ljust(w) for c, w in zip(row, widths, strict=True)).rstrip())
        if k == 0:
            print("  ".join("-" * w for w in widths))
    return 0
