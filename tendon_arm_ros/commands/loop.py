"""``tendon-arm loop``: diagnose the mock arm from a run, plan with the diagnosis, rerun."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..interfaces import NAMESPACE
from .view import add_view_arguments, view_for


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "loop", help="close the loop on the mock: run the line and the reachable helix with "
                     "the nominal model, diagnose the recording, run again with the doctor's "
                     "model, and compare")
    p.add_argument("--points", type=int, default=None,
                   help="waypoints per path (60; quick 20)")
    p.add_argument("--quick", action="store_true",
                   help="the suite's short run: the line alone at 20 waypoints and a short "
                        "identification schedule (too short to show friction: run it with "
                        "--friction 0; docs/closed_loop.md)")
    p.add_argument("--speed", type=float, default=0.15, help="tip speed in m/s (%(default)s)")
    p.add_argument("--no-helix", action="store_true", help="the line only")
    p.add_argument("--tilt", type=float, default=10.0,
                   help="hidden physics: the base's tilt in degrees (%(default)s)")
    p.add_argument("--friction", type=float, default=0.03,
                   help="hidden physics: the capstan friction coefficient (%(default)s)")
    p.add_argument("--hidden", type=Path, metavar="FILE",
                   help="a YAML file whose physics: block the mock runs instead")
    p.add_argument("--effects", help="the doctor's candidates, comma separated (default: all)")
    p.add_argument("--tension-max", type=float, default=250.0, help="IK cap in N (%(default)s)")
    p.add_argument("--work-dir", type=Path, default=Path("out/loop"),
                   help="arm files, the bag, the diagnosis (default %(default)s)")
    p.add_argument("--output", type=Path, default=Path("out/loop.png"),
                   help="the before/after figure (default %(default)s)")
    p.add_argument("--log-dir", type=Path, default=Path("out/loop/logs"),
                   help="each node's output goes to DIR/<node>.log (default %(default)s)")
    p.add_argument("--namespace", default=NAMESPACE, help="ROS namespace (%(default)s)")
    p.add_argument("--domain-id", type=int, help="ROS domain id (default: $ROS_DOMAIN_ID)")
    p.add_argument("--min-reduction", type=float, default=70.0,
                   help="exit 1 unless every path's error drops by this many %% "
                        "(%(default)s)")
    p.add_argument("--max-after-mm", type=float, default=3.0,
                   help="exit 1 unless every path ends at or below this RMS (%(default)s)")
    add_view_arguments(p)
    p.set_defaults(func=run_loop)


def run_loop(args: argparse.Namespace) -> int:
    import yaml

    from tendon_arm_ros.apps.closed_loop import (
        LoopOptions,
        quick_options,
        run_closed_loop,
        summary_lines,
        tilted_weight_and_friction,
    )
    from tendon_arm_ros.nodes.session import SessionError

    from . import CommandLineError as CommandError

    points = args.points if args.points is not None else (20 if args.quick else 60)
    if points < 2 or not args.speed > 0:
        raise CommandError("--points must be >= 2 and --speed > 0")
    hidden = tilted_weight_and_friction(args.tilt, args.friction)
    if args.hidden is not None:
        try:
            data = yaml.safe_load(args.hidden.read_text())
        except (OSError, yaml.YAMLError) as exc:
            raise CommandError(f"--hidden {args.hidden}: {exc}") from exc
        if not isinstance(data, dict) or not isinstance(data.get("physics"), dict):
            raise CommandError(f"--hidden {args.hidden}: needs a physics: mapping")
        hidden = data["physics"]
    effects = [e.strip() for e in args.effects.split(",")] if args.effects else None
    common = dict(namespace=args.namespace, points=points, speed=args.speed, hidden=hidden,
                  effects=effects, work_dir=args.work_dir, output=args.output,
                  tension_max=args.tension_max, domain_id=args.domain_id,
                  log_dir=args.log_dir)
    if args.quick:
        options = quick_options(**common, **({"paths": ("line",)} if args.no_helix else {}))
    else:
        options = LoopOptions(paths=("line",) if args.no_helix else ("line", "helix"),
                              **common)
    try:
        with view_for(args, lambda text: print(f"loop: {text}", flush=True)):
            result = run_closed_loop(options)
    except SessionError as exc:
        raise CommandError(str(exc)) from exc
    for line in summary_lines(result):
        print(line)
    ok = all(red >= args.min_reduction and after <= args.max_after_mm
             for _name, _before, after, red, _n, _t in result.rows())
    if not ok:
        print(f"loop: the target (>= {args.min_reduction:g} % lower and <= "
              f"{args.max_after_mm:g} mm RMS on every path) was not met")
    return 0 if ok else 1
