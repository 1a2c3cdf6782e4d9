"""The ``tendon-arm`` command.

Each area of the package registers its own subcommands from a module in
``tendon_arm_ros/commands/`` (``register(subparsers)``); those modules import
their heavy dependencies (scipy, matplotlib, rclpy) inside the command
functions, so ``tendon-arm fk`` stays quick and never loads rclpy.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from .commands import CommandLineError

COMMAND_MODULES = (
    "tendon_arm_ros.commands.model",      # fk, ik, track
    "tendon_arm_ros.commands.physics",    # simulate
    "tendon_arm_ros.commands.recordings",  # convert, record, calibrate
    "tendon_arm_ros.commands.doctor",     # diagnose, prove
    "tendon_arm_ros.commands.real",       # real-chain
    "tendon_arm_ros.commands.stack",      # demo, watch (rclpy, imported lazily)
    "tendon_arm_ros.commands.loop",       # loop: diagnose, re-plan, rerun (rclpy, lazily)
    "tendon_arm_ros.commands.view",       # view: the live 3D view (rclpy, viser, lazily)
    "tendon_arm_ros.commands.bench",      # bench
    "tendon_arm_ros.commands.soak",       # soak (rclpy, imported lazily)
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="tendon-arm",
        description="Mechanics, simulation, diagnosis and tools for the tendon-driven arm.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name == name:
                continue  # an area that is not installed in this build
            raise
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("tendon-arm: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0
    except (CommandLineError, ValueError, OSError) as exc:
        # ValueError covers ArmParamsError, TensionError and bad input files.
        print(f"tendon-arm {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
