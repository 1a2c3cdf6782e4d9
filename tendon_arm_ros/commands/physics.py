"""``tendon-arm simulate``: the Cosserat-rod simulator from the command line."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from . import CommandLineError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "simulate",
        help="static Cosserat-rod shape (gravity, loads, friction, torsion from the physics block)")
    p.add_argument("--arm", type=Path,
                   help="arm YAML with an optional physics: block (default: config/arm.yaml)")
    p.add_argument("--tensions", nargs=9, type=float, required=True, metavar="T",
                   help="nine tensions T11 T12 T13 T21 ... T33 in N (positive)")
    p.add_argument("--gravity", nargs=3, type=float, metavar=("GX", "GY", "GZ"),
                   help="gravity vector in m/s^2, base frame (replaces physics.gravity.vector)")
    p.add_argument("--linear-density", nargs="+", type=float, metavar="RHO",
                   help="kg/m per section (replaces physics.gravity.linear_density)")
    p.add_argument("--tip-force", nargs=3, type=float, metavar=("FX", "FY", "FZ"),
                   help="tip force in N, base frame (replaces physics.tip_load.force)")
    p.add_argument("--plot", type=Path, metavar="FILE.png",
                   help="write top and side views of the rod beside the model's backbone")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run_simulate)


def run_simulate(args: argparse.Namespace) -> int:
    import numpy as np

    from ..model import load_arm
    from ..physics import PhysicsParams, solve

    arm = load_arm(args.arm)
    block = dict(arm.physics)
    if args.gravity is not None or args.linear_density is not None:
        gravity = dict(block.get("gravity") or {})
        if args.gravity is not None:
            gravity["vector"] = list(args.gravity)
        if args.linear_density is not None:
            gravity["linear_density"] = list(args.linear_density)
        if args.gravity is not None and not gravity.get("linear_density") \
                and not gravity.get("spacer_mass"):
            raise CommandLineError(
                "--gravity needs a mass: give --linear-density RHO1 .. RHOn (kg/m) or put "
                f"physics.gravity.linear_density in {arm.source}")
        block["gravity"] = gravity
    if args.tip_force is not None:
        wrench = dict(block.pop("tip_wrench", None) or {})  # the deprecated name, if any
        wrench.update(block.get("tip_load") or {})
        wrench["force"] = list(args.tip_force)
        block["tip_load"] = wrench
    physics = PhysicsParams.from_dict(block, source=f"{arm.source}: physics",
                                      n_sections=arm.n_sections)
    shape = solve(arm, np.array(args.tensions), physics=physics)
    out = {
        "tip_position": shape.tip_position.tolist(),
        "section_end_positions": shape.section_end_positions.tolist(),
        "tendon_lengths": shape.tendon_lengths.tolist(),
        "converged": shape.converged,
        "iterations": shape.iterations,
        "position_error_m": shape.position_error,
        "message": shape.message,
        "backbone": shape.positions.tolist(),
    }
    if args.json:
        print(json.dumps(out))
    else:
        x, y, z = shape.tip_position
        print(f"tip_position: [{x:.6f}, {y:.6f}, {z:.6f}] m")
        for i, p in enumerate(shape.section_end_positions, start=1):
            print(f"section {i} end: [{p[0]:.6f}, {p[1]:.6f}, {p[2]:.6f}] m")
        print(f"solver: {shape.message} (estimated position error {shape.position_error:.1e} m)")
        print("backbone:")
        for p in shape.positions:
            print(f"  [{p[0]:.6f}, {p[1]:.6f}, {p[2]:.6f}]")
    if args.plot is not None:
        from ..physics.figures import plot_shape

        written = plot_shape(arm, shape, args.plot)
        if not args.json:
            print(f"plot: {written}")
    if not shape.converged:
        print(f"tendon-arm simulate: warning: {shape.message}", file=sys.stderr)
        return 1
    return 0
