"""``tendon-arm soak``: the stack on the mock under random user actions and faults, with
its invariants checked from outside (rclpy, imported lazily)."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from ..interfaces import NAMESPACE


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "soak", help="run the whole stack on the mock for a while under random user actions "
                     "and injected faults, check its invariants from outside and report")
    p.add_argument("--duration", type=float, default=60.0,
                   help="seconds of events (default %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="of the event schedule (%(default)s)")
    p.add_argument("--gap", type=float, default=2.0,
                   help="mean pause between events, s (default %(default)s)")
    p.add_argument("--no-cover", action="store_true",
                   help="draw every event at random (default: the first are one of each kind)")
    p.add_argument("--replay", type=Path, metavar="EVENTS.json",
                   help="run these events (events.json or failing_events.json of a run)")
    p.add_argument("--out", type=Path, default=Path("out/soak"),
                   help="report, events, logs and the bag go here (default %(default)s)")
    p.add_argument("--namespace", default=NAMESPACE, help="ROS namespace (%(default)s)")
    p.add_argument("--domain-id", type=int,
                   help="ROS domain id (default: $ROS_DOMAIN_ID, else one of this process's)")
    p.add_argument("--stop-at-violation", action="store_true",
                   help="end the run at the first invariant violation")
    p.add_argument("--no-realtime", action="store_true",
                   help="run the stack on the normal scheduler (no SCHED_FIFO threads)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..apps.soak import SoakOptions, run_soak
    from . import CommandLineError

    if not args.duration > 0 or not args.gap > 0:
        raise CommandLineError("--duration and --gap must be > 0 s")
    if args.replay is not None and not args.replay.is_file():
        raise CommandLineError(f"--replay {args.replay}: no such file")
    domain = args.domain_id
    if domain is None:
        env = os.environ.get("ROS_DOMAIN_ID")
        domain = int(env) if env else 120 + os.getpid() % 90
    report = run_soak(SoakOptions(
        duration=args.duration, seed=args.seed, gap=args.gap, cover=not args.no_cover,
        replay=args.replay, out=args.out, namespace=args.namespace, domain_id=domain,
        stop_at_violation=args.stop_at_violation, realtime=not args.no_realtime))
    print((args.out / "report.md").read_text())
    bad = report["violations"]
    if bad:
        print(f"tendon-arm soak: {len(bad)} invariant violations; the events up to the first "
              f"are in {args.out / 'failing_events.json'}", file=sys.stderr)
    return 1 if bad else 0
