"""``tendon-arm view`` (the live 3D view in a browser), and the ``--view`` option of the
jobs that start the stack (``demo``, ``loop``); rclpy and viser are imported lazily."""

from __future__ import annotations

import argparse
import contextlib
import os
from collections.abc import Iterator

from ..interfaces import NAMESPACE

DEFAULT_PORT = 8080  # viser's; a busy port is passed over for the next free one


def _port(text: str) -> int:
    value = int(text)
    if not 0 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"a TCP port is 0..65535 (0 = any free), got {value}")
    return value


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "view", help="serve a live 3D view of the running arm on localhost (viser): "
                     "backbone, TF frames, tip trail, paths, markers, tensions, status")
    p.add_argument("--namespace", default=NAMESPACE, help="ROS namespace (%(default)s)")
    p.add_argument("--host", default="127.0.0.1",
                   help="address to serve on (default %(default)s: this machine only)")
    p.add_argument("--port", type=_port, default=DEFAULT_PORT,
                   help="TCP port (default %(default)s; taken: the next free one; 0: any)")
    p.add_argument("--arm-file", default="",
                   help="arm YAML whose tension limit the bars show (default Table I)")
    p.add_argument("--tension-limit", type=float, default=None,
                   help="the bars' full scale in N (default: the arm file's tension_max)")
    p.add_argument("--rate", type=float, default=15.0,
                   help="drawings per second sent to the browser (default %(default)s)")
    p.add_argument("--duration", type=float, default=None,
                   help="stop after S seconds (default: at Ctrl-C)")
    p.set_defaults(func=run_view)


def add_view_arguments(p: argparse.ArgumentParser) -> None:
    """``--view`` / ``--view-port`` for a job that starts the stack."""
    p.add_argument("--view", action="store_true",
                   help="start the live 3D view (tendon-arm view) beside the job and print "
                        "its address")
    p.add_argument("--view-port", type=_port, default=DEFAULT_PORT,
                   help="the view's TCP port (default %(default)s; taken: the next free one)")


@contextlib.contextmanager
def view_for(args: argparse.Namespace, log) -> Iterator[str | None]:
    """The live view beside a job while the block runs when ``--view`` is given."""
    if not getattr(args, "view", False):
        yield None
        return
    from tendon_arm_ros.apps.view import view_beside

    from . import CommandLineError

    env = dict(os.environ)
    if getattr(args, "domain_id", None) is not None:
        env["ROS_DOMAIN_ID"] = str(args.domain_id)
    with contextlib.ExitStack() as stack:
        try:
            url = stack.enter_context(view_beside(args.namespace, port=args.view_port,
                                                  env=env, log=log))
        except RuntimeError as exc:
            raise CommandLineError(str(exc)) from exc
        yield url


def run_view(args: argparse.Namespace) -> int:
    from tendon_arm_ros.apps.view import serve

    from . import CommandLineError

    limit = args.tension_limit
    if limit is None:
        from tendon_arm_ros.model.arm_file import load_arm

        try:
            limit = float(load_arm(args.arm_file or None).limits.tension_max)
        except (OSError, ValueError) as exc:
            raise CommandLineError(f"--arm-file {args.arm_file}: {exc}") from exc
    if not 0 < limit <= 1e4:
        raise CommandLineError(f"--tension-limit must be in (0, 10000] N, got {limit}")
    if not 0 < args.rate <= 60:
        raise CommandLineError(f"--rate must be in (0, 60] per second, got {args.rate}")
    if args.duration is not None and not args.duration > 0:
        raise CommandLineError(f"--duration must be > 0 s, got {args.duration}")
    return serve(args.namespace, host=args.host, port=args.port, tension_limit=limit,
                 rate=args.rate, duration=args.duration,
                 out=lambda line: print(line, flush=True))


__all__ = ["add_view_arguments", "register", "view_for"]
