"""``tendon-arm bench``: every benchmark, each beside a baseline from the same run; with
``--write-docs`` the run becomes ``docs/benchmarks.md`` (``bench/suite.py``)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ..bench.suite import DEFAULT_SECTIONS, OPT_IN, SECTIONS

DOCS = Path("docs/benchmarks.md")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="run the benchmarks (ratios against same-run baselines)")
    p.add_argument("--section", action="append", choices=SECTIONS,
                   help="run only this section (repeatable); default: all but "
                        f"{', '.join(sorted(OPT_IN))}")
    p.add_argument("--quick", action="store_true", help="fewer repetitions (smoke run)")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.add_argument("--write-docs", nargs="?", type=Path, const=DOCS, metavar="FILE",
                   help=f"write the run's table, date and commit to FILE (default {DOCS}, "
                        "run from the checkout); needs every default section, not --quick")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..bench import suite
    from . import CommandLineError

    sections = args.section or list(DEFAULT_SECTIONS)
    if args.write_docs is not None and (args.quick or
                                        not set(DEFAULT_SECTIONS) <= set(sections)):
        raise CommandLineError("--write-docs writes one full run: every section but "
                               f"{', '.join(sorted(OPT_IN))} (those may be added), "
                               "without --quick")
    load_start, commit = suite.load_average(), suite.checkout_commit()
    rows = suite.run_sections(sections, quick=args.quick, log=suite.log_to_stderr)
    if args.json:
        print(json.dumps([r.to_dict() for r in rows], indent=2))
    else:
        for line in suite.table_lines(rows):
            print(line)
    if args.write_docs is not None:
        info = suite.run_info(sections, commit, load_start, suite.load_average())
        path = suite.write_docs(args.write_docs, rows, info)
        suite.log_to_stderr(f"wrote {path}")
    return 0
