"""``tendon-arm fk | ik | track``: the paper's model from the command line (no rclpy)."""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from pathlib import Path

from . import CommandLineError


def register(sub: argparse._SubParsersAction) -> None:
    fk = sub.add_parser("fk", help="forward kinematics: tip pose and curve parameters")
    _arm_args(fk)
    src = fk.add_mutually_exclusive_group(required=True)
    src.add_argument("--tensions", nargs=9, type=float, metavar="T",
                     help="nine tensions T11 T12 T13 T21 ... T33 in N")
    src.add_argument("--input", type=Path, metavar="FILE.csv",
                     help="CSV with 9 tension columns per row (header optional)")
    fk.add_argument("--json", action="store_true", help="one JSON object per configuration")
    fk.set_defaults(func=run_fk)

    ik = sub.add_parser("ik", help="inverse kinematics of a tip position")
    _arm_args(ik)
    ik.add_argument("--target", nargs=3, type=float, required=True, metavar=("X", "Y", "Z"))
    ik.add_argument("--t-max", type=float, help="tension cap in N (default: the arm file's)")
    ik.add_argument("--t-min", type=float, help="minimum tension in N (default: the arm file's)")
    ik.add_argument("--min-arc-fraction", type=float,
                    help="minimum arc length as a fraction of L (default: the arm file's)")
    ik.add_argument("--json", action="store_true")
    ik.set_defaults(func=run_ik)

    tr = sub.add_parser("track", help="track the paper's Section IV line or helix, or the "
                                      "reachable helix of the same shape (the main job's)")
    _arm_args(tr)
    tr.add_argument("trajectory", choices=("line", "helix", "reachable-helix"))
    tr.add_argument("--points", type=int, default=150)
    tr.add_argument("--t-max", type=float, help="tension cap in N (default: the arm file's)")
    tr.add_argument("--plot", type=Path, metavar="FILE.png", help="write a plot of the tracking")
    tr.add_argument("--json", action="store_true")
    tr.set_defaults(func=run_track)

    co = sub.add_parser("coupling", help="the paper's Fig. 5: raise tendon (3,1), watch "
                                         "every section bend")
    _arm_args(co)
    co.add_argument("--max-tension", type=float, default=40.0, help="sweep 0..N (default 40)")
    co.add_argument("--steps", type=int, default=9)
    co.add_argument("--plot", type=Path, metavar="FILE.png")
    co.add_argument("--json", action="store_true")
    co.set_defaults(func=run_coupling)


def _arm_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--arm", type=Path, help="arm YAML (default: the package's config/arm.yaml)")
    p.add_argument("--variant", choices=("paper", "consistent"),
                   help="coupling variant (default: the arm file's)")


def _load(args: argparse.Namespace):
    from ..model import load_arm

    arm = load_arm(args.arm)
    return arm.with_variant(args.variant) if args.variant else arm


def _read_tension_csv(path: Path, n: int) -> list[list[float]]:
    try:
        text = path.read_text()
    except OSError as exc:
        raise CommandLineError(f"{path}: cannot read: {exc.strerror or exc}") from exc
    rows: list[list[float]] = []
    first = True
    for lineno, row in enumerate(csv.reader(text.splitlines()), start=1):
        if not row or row[0].lstrip().startswith("#"):
            continue
        is_first, first = first, False
        try:
            values = [float(v) for v in row]
        except ValueError:
            if is_first and not any(_is_number(v) for v in row):
                continue  # the optional header row
            raise CommandLineError(f"{path}: row {lineno}: not a number in {row!r}") from None
        if len(values) != n:
            raise CommandLineError(f"{path}: row {lineno}: expected {n} tensions, got "
                                   f"{len(values)}")
        rows.append(values)
    if not rows:
        raise CommandLineError(f"{path}: no tension rows found")
    return rows


def _is_number(v: str) -> bool:
    try:
        float(v)
    except ValueError:
        return False
    return True


def fk_record(arm, tensions) -> dict:
    """The JSON object of one configuration (keys documented in the README)."""
    from ..model import curve_parameters, forward_kinematics

    pose = forward_kinematics(arm, tensions)
    cp = curve_parameters(arm, tensions)
    return {
        "tip_position": [float(v) for v in pose.position[0]],
        "tip_orientation": [float(v) for v in pose.quaternion()[0]],
        "sections": [
            {"arc_length": float(cp.arc_length[0, i]),
             "bending_angle": float(cp.bending_angle[0, i]),
             "plane_angle": float(cp.plane_angle[0, i])}
            for i in range(arm.n_sections)
        ],
    }


def run_fk(args: argparse.Namespace) -> int:
    arm = _load(args)
    rows = [args.tensions] if args.tensions is not None else _read_tension_csv(args.input,
                                                                                arm.n_tendons)
    for k, t in enumerate(rows):
        try:
            rec = fk_record(arm, t)
        except ValueError as exc:
            where = f"row {k + 1}: " if args.input else ""
            raise CommandLineError(f"{where}{exc}") from exc
        if args.json:
            print(json.dumps(rec))
        else:
            p, q = rec["tip_position"], rec["tip_orientation"]
            print(f"tip position [m]: {p[0]:+.6f} {p[1]:+.6f} {p[2]:+.6f}   "
                  f"orientation (x y z w): {q[0]:+.6f} {q[1]:+.6f} {q[2]:+.6f} {q[3]:+.6f}")
            for i, s in enumerate(rec["sections"], start=1):
                print(f"  section {i}: arc length {s['arc_length']:.6f} m, bending angle "
                      f"{s['bending_angle']:.6f} rad, plane angle {s['plane_angle']:+.6f} rad")
    return 0


def _solver(arm, args):
    from ..model.ik import IKSolver

    return IKSolver(arm, tension_max=getattr(args, "t_max", None),
                    tension_min=getattr(args, "t_min", None),
                    arc_length_min_fraction=getattr(args, "min_arc_fraction", None))


def run_ik(args: argparse.Namespace) -> int:
    arm = _load(args)
    res = _solver(arm, args).solve(args.target)
    out = {
        "status": res.status,
        "tensions": [float(v) for v in res.tensions] if res.status != "invalid_input" else None,
        "residual_m": res.residual_m if math.isfinite(res.residual_m) else None,
        "tip_position": [float(v) for v in res.tip_position]
        if res.status != "invalid_input" else None,
        "iterations": res.iterations,
        "message": res.message,
    }
    if args.json:
        print(json.dumps(out))
    else:
        print(f"status: {res.status}" + (f" ({res.message})" if res.message else ""))
        if res.status != "invalid_input":
            print("tensions [N]: " + " ".join(f"{v:.3f}" for v in res.tensions))
            print("tip position [m]: " + " ".join(f"{v:+.6f}" for v in res.tip_position))
            print(f"residual: {res.residual_m * 1000:.6f} mm")
    if res.status == "invalid_input":
        print(f"tendon-arm ik: error: {res.message}", file=sys.stderr)
        return 2
    return 0 if res.ok else 1


def run_track(args: argparse.Namespace) -> int:
    from ..model.task_paths import paper_helix, paper_line, reachable_helix, track

    arm = _load(args)
    if args.points < 2:
        raise CommandLineError(f"--points must be >= 2, got {args.points}")
    waypoints = {"line": paper_line, "helix": paper_helix,
                 "reachable-helix": reachable_helix}[args.trajectory](args.points)
    result = track(_solver(arm, args), waypoints)
    summary = result.summary()
    if args.plot:
        plot_tracking(result, args.plot, title=f"Section IV {args.trajectory}")
        summary["plot"] = str(args.plot)
    if args.json:
        summary["errors_m"] = [float(e) for e in result.errors_m]
        summary["statuses"] = result.path.statuses
        print(json.dumps(summary))
        return 0
    for k, (w, e, s) in enumerate(zip(waypoints, result.errors_m, result.path.statuses,
                                      strict=True)):
        print(f"{k:4d}  target {w[0]:+.4f} {w[1]:+.4f} {w[2]:+.4f}  error {e * 1000:8.3f} mm"
              f"  {s}")
    print(f"{args.trajectory}: {summary['converged']}/{summary['points']} points reached; "
          f"max error {summary['max_error_m'] * 1000:.2f} mm, mean "
          f"{summary['mean_error_m'] * 1000:.2f} mm")
    if summary["unreachable"]:
        print(f"unreachable under the bounds: {len(summary['unreachable'])} points "
              f"(indices {summary['unreachable'][0]}..{summary['unreachable'][-1]})")
    if args.plot:
        print(f"plot written to {args.plot}")
    return 0


def plot_tracking(result, path: Path, title: str = "") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    W, P = result.waypoints, result.path.tip_positions
    fig = plt.figure(figsize=(11, 4.2))
    ax = fig.add_subplot(1, 3, 1, projection="3d")
    ax.plot(*W.T, "k--", label="target")
    ax.plot(*P.T, "C0-", label="model tip (IK)")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.legend(loc="upper left", fontsize=8)
    ax2 = fig.add_subplot(1, 3, 2)
    ax2.plot(W[:, 0], W[:, 1], "k--")
    ax2.plot(P[:, 0], P[:, 1], "C0-")
    ax2.set_aspect("equal")
    ax2.set_title("top view (x-y)")
    ax3 = fig.add_subplot(1, 3, 3)
    ax3.plot(result.errors_m * 1000, "C3-")
    ax3.set_xlabel("waypoint")
    ax3.set_ylabel("tip error [mm]")
    ax3.set_title("tracking error")
    fig.suptitle(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run_coupling(args: argparse.Namespace) -> int:
    import numpy as np

    from ..model.task_paths import coupling_demonstration

    arm = _load(args)
    if args.steps < 2 or not (math.isfinite(args.max_tension) and args.max_tension > 0):
        raise CommandLineError("need --steps >= 2 and a finite --max-tension > 0")
    demo = coupling_demonstration(arm, np.linspace(0.0, args.max_tension, args.steps))
    if args.json:
        print(json.dumps({k: np.asarray(v).tolist() for k, v in demo.items()}))
    else:
        names = " ".join(f"phi_{i + 1} [rad]" for i in range(arm.n_sections))
        print(f"t_{arm.n_sections}_1 [N]  {names}   tip x y z [m]")
        for k, t in enumerate(demo["tension"]):
            phis = " ".join(f"{v:10.5f}" for v in demo["bending_angle"][k])
            tip = " ".join(f"{v:+.4f}" for v in demo["tip_position"][k])
            print(f"{t:9.2f}  {phis}   {tip}")
    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        from ..model import backbone

        fig, (a1, a2) = plt.subplots(1, 2, figsize=(9, 4))
        for i in range(arm.n_sections):
            a1.plot(demo["tension"], demo["bending_angle"][:, i], label=f"section {i + 1}")
        a1.set_xlabel(f"tension on tendon ({arm.n_sections},1) [N]")
        a1.set_ylabel("bending angle [rad]")
        a1.legend()
        T = np.zeros((len(demo["tension"]), arm.n_tendons))
        T[:, 3 * (arm.n_sections - 1)] = demo["tension"]
        bb = backbone(arm, T)
        tip = bb.position[-1, -1]
        psi = math.atan2(tip[1], tip[0])  # the bending azimuth: draw the arm in that plane
        for k in range(0, len(T), max(1, len(T) // 4)):
            h = bb.position[k, :, 0] * math.cos(psi) + bb.position[k, :, 1] * math.sin(psi)
            a2.plot(h * 1000, bb.position[k, :, 2], label=f"{T[k].max():.0f} N")
        a2.set_xlabel(f"horizontal along azimuth {math.degrees(psi):.0f} deg [mm]")
        a2.set_ylabel("z [m]")
        a2.legend(fontsize=8)
        fig.suptitle("coupling: a distal tendon bends the proximal sections (Fig. 5)")
        fig.tight_layout()
        args.plot.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(args.plot, dpi=110)
        plt.close(fig)
    return 0
