"""``tendon-arm demo`` (the main job) and ``tendon-arm watch`` (rclpy, imported lazily)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..interfaces import NAMESPACE
from .view import add_view_arguments, view_for


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "demo", help="run the whole stack on the mock hardware: plan, execute and measure "
                     "the paper's line and its helix scaled into the workspace (the paper's "
                     "own helix is planned and its reach reported)")
    p.add_argument("--quick", action="store_true",
                   help="a short run for tests and smoke checks: 30 waypoints at 0.25 m/s, the "
                        "first quarter of the helix")
    p.add_argument("--points", type=int, help="waypoints per path (default 150, quick 30)")
    p.add_argument("--speed", type=float, help="tip speed in m/s (default 0.15, quick 0.25)")
    p.add_argument("--no-helix", action="store_true", help="plan and execute the line only")
    p.add_argument("--tension-max", type=float, default=250.0,
                   help="the IK's tension cap in N (default %(default)s: a margin below the "
                        "driver's 300 N limit and its 330 N abort limit)")
    p.add_argument("--output", type=Path, default=Path("out/demo.png"),
                   help="PNG of planned, FK and measured tip paths (default %(default)s)")
    p.add_argument("--log-dir", type=Path, default=Path("out/demo_logs"),
                   help="each node's output goes to DIR/<node>.log (default %(default)s)")
    p.add_argument("--namespace", default=NAMESPACE, help="ROS namespace (%(default)s)")
    p.add_argument("--domain-id", type=int, help="ROS domain id (default: $ROS_DOMAIN_ID)")
    p.add_argument("--max-rms-mm", type=float, default=None,
                   help="fail (exit 1) if planned vs measured tip at the waypoint times exceeds "
                        "this RMS on a path, mm (default: the demo's criterion, "
                        "DemoOptions.max_rms_error_m)")
    p.add_argument("--max-path-rms-mm", type=float, default=None,
                   help="fail (exit 1) if the measured tip's RMS distance from the commanded "
                        "path exceeds this on a path, mm (default: the demo's criterion, "
                        "DemoOptions.max_path_rms_m)")
    p.add_argument("--link-timeout", type=float, default=None,
                   help="the driver's link timeout against the mock in s (default 0.15: "
                        "the simulated device's loop stalls up to ~75 ms on a shared host; "
                        "the driver's own default is 50 ms)")
    p.add_argument("--every", type=int, default=None,
                   help="print every k-th waypoint row (default 1, quick 5)")
    add_view_arguments(p)
    p.set_defaults(func=run_demo)

    w = sub.add_parser("watch", help="print the live tip pose and its tracking error")
    w.add_argument("--namespace", default=NAMESPACE, help="ROS namespace (%(default)s)")
    w.add_argument("--count", type=int, help="stop after N tip poses")
    w.add_argument("--duration", type=float, help="stop after S seconds")
    w.add_argument("--rate", type=float, default=10.0,
                   help="at most this many lines per second (0 = every tip pose; "
                        "default %(default)s)")
    w.add_argument("--wait", type=float, default=None,
                   help="give up with exit 1 if no tip pose arrives within S seconds")
    w.set_defaults(func=run_watch)


def run_demo(args: argparse.Namespace) -> int:
    from tendon_arm_ros.apps.demo import DemoOptions, run_demo, summary_lines
    from tendon_arm_ros.nodes.session import MockSettings, SessionError

    from . import CommandLineError

    points = args.points or (30 if args.quick else 150)
    speed = args.speed or (0.25 if args.quick else 0.15)
    if points < 2:
        raise CommandLineError(f"--points must be >= 2, got {points}")
    if not speed > 0:
        raise CommandLineError(f"--speed must be > 0 m/s, got {speed}")
    if args.tension_max is not None and not 0 < args.tension_max <= 1e4:
        raise CommandLineError(f"--tension-max must be in (0, 10000] N, got {args.tension_max}")
    for name in ("max_rms_mm", "max_path_rms_mm"):
        value = getattr(args, name)
        if value is not None and not value > 0:
            raise CommandLineError(f"--{name.replace('_', '-')} must be > 0 mm, got {value}")
    if args.link_timeout is not None and not 0 < args.link_timeout <= 10:
        raise CommandLineError(f"--link-timeout must be in (0, 10] s, got {args.link_timeout}")
    options = DemoOptions(namespace=args.namespace, points=points, speed=speed,
                          helix=not args.no_helix, helix_fraction=0.25 if args.quick else 1.0,
                          output=args.output, log_dir=args.log_dir,
                          max_rms_error_m=(DemoOptions.max_rms_error_m if args.max_rms_mm is None
                                           else args.max_rms_mm * 1e-3),
                          max_path_rms_m=(DemoOptions.max_path_rms_m
                                          if args.max_path_rms_mm is None
                                          else args.max_path_rms_mm * 1e-3),
                          domain_id=args.domain_id, tension_max=args.tension_max,
                          mock=(MockSettings() if args.link_timeout is None
                                else MockSettings(link_timeout=args.link_timeout)),
                          paper_helix=not args.no_helix)

    def log(text: str) -> None:
        print(f"demo: {text}", file=sys.stderr, flush=True)

    try:
        with view_for(args, log):
            result = run_demo(options, log=log)
    except SessionError as exc:
        raise CommandLineError(f"{exc} (node logs in {args.log_dir})") from exc
    every = args.every or (5 if args.quick else 1)
    for line in summary_lines(result, print_every=every):
        print(line)
    failures = result.failures(options)
    for reason in failures:
        print(f"demo: FAILED: {reason}", file=sys.stderr)
    return 1 if failures else 0


def run_watch(args: argparse.Namespace) -> int:
    from tendon_arm_ros.apps.watch import watch

    from . import CommandLineError

    if args.count is not None and args.count < 1:
        raise CommandLineError(f"--count must be >= 1, got {args.count}")
    if args.duration is not None and not args.duration > 0:
        raise CommandLineError(f"--duration must be > 0 s, got {args.duration}")

    def out(line: str) -> None:
        print(line, flush=True)

    if args.rate < 0:
        raise CommandLineError(f"--rate must be >= 0, got {args.rate}")
    printed = watch(args.namespace, count=args.count, duration=args.duration, out=out,
                    wait_timeout=args.wait, rate=args.rate)
    if printed == 0 and args.wait is not None:
        print(f"tendon-arm watch: no tip_pose on {args.namespace.rstrip('/')}/tip_pose "
              f"within {args.wait:g} s (is the fk node running?)", file=sys.stderr)
        return 1
    return 0
