"""Figures of the simulator: a shape plot (top and side views beside the
constant-curvature model) and the validation figure of docs/physics.md.
matplotlib is imported inside the functions (headless Agg backend)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..model import kinematics as kin
from ..model.params import ArmParams
from .params import PhysicsParams
from .sequence import simulate_sequence
from .solver import Shape, solve


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_shape(arm: ArmParams, shape: Shape, path: str | os.PathLike[str],
               title: str = "") -> Path:
    """Top (x-y) and side (x-z, y-z) views of the rod beside the model's backbone."""
    plt = _pyplot()
    model = kin.backbone(arm, shape.tensions).position[0]
    fig, axes = plt.subplots(1, 3, figsize=(12, 4.2))
    views = (("x", "y", 0, 1), ("x", "z", 0, 2), ("y", "z", 1, 2))
    for ax, (a, b, i, j) in zip(axes, views, strict=True):
        ax.plot(shape.positions[:, i], shape.positions[:, j], "-", lw=2, label="Cosserat rod")
        ax.plot(model[:, i], model[:, j], "--", lw=1.2, label=f"model ({arm.variant})")
        ax.plot(shape.section_end_positions[:, i], shape.section_end_positions[:, j], "ko", ms=4)
        ax.set_xlabel(f"{a} [m]")
        ax.set_ylabel(f"{b} [m]")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="best", fontsize=8)
    fig.suptitle(title or f"tip {np.round(shape.tip_position, 4).tolist()} m; {shape.message}",
                 fontsize=9)
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def validation_figure(arm: ArmParams, path: str | os.PathLike[str]) -> Path:
    """Three panels: friction hysteresis loops against mu, shapes under gravity
    beside the gravity-free rod, and the discretisation error against the step
    count (fourth order)."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.4))

    up = np.linspace(0.0, 60.0, 9)
    levels = np.concatenate([up, up[-2::-1]])
    seq = np.full((levels.size, arm.n_tendons), 2.0)
    seq[:, 0] = levels
    x_free = None
    for mu in (0.0, 0.1, 0.3):
        shapes = simulate_sequence(arm, seq, PhysicsParams.from_dict(
            {"friction": {"coefficient": mu}}, n_sections=arm.n_sections))
        x = np.array([s.tip_position[0] for s in shapes])
        x_free = x if x_free is None else x_free
        axes[0].plot(levels, 1e3 * (x - x_free), "o-", ms=3, label=f"mu = {mu}")
    axes[0].set_xlabel("tension tendon_1_1 [N] (0 -> 60 -> 0)")
    axes[0].set_ylabel("tip x minus frictionless tip x [mm]")
    axes[0].set_title("capstan friction: loading / unloading", fontsize=10)
    axes[0].legend(fontsize=8)

    t = np.array([20.0, 0.0, 5.0, 0.0, 8.0, 0.0, 3.0, 0.0, 1.0])
    free = solve(arm, t, physics=PhysicsParams(n_sections=arm.n_sections))
    axes[1].plot(free.positions[:, 0], free.positions[:, 2], "k-", label="no gravity")
    for g, name in (([0.0, 0.0, -9.81], "hanging"), ([9.81, 0.0, 0.0], "horizontal +x")):
        for scale in (1.0, 10.0):
            shape = solve(arm, t, physics=PhysicsParams.from_dict(
                {"gravity": {"vector": g, "linear_density": list(
                    scale * np.array([0.06, 0.04, 0.02])[:arm.n_sections])}},
                n_sections=arm.n_sections))
            axes[1].plot(shape.positions[:, 0], shape.positions[:, 2], "-",
                         label=f"{name}, {scale:g}x density")
    axes[1].set_xlabel("x [m]")
    axes[1].set_ylabel("z [m]")
    axes[1].set_aspect("equal", adjustable="datalim")
    axes[1].set_title("self-weight (densities 0.06/0.04/0.02 kg/m)", fontsize=10)
    axes[1].legend(fontsize=7)

    steps = np.array([20, 40, 80])
    tt = np.array([30.0, 0.0, 10.0, 0.0, 12.0, 3.0, 4.0, 0.0, 2.0])
    for scale in (1.0, 10.0):
        def tip(n: int, scale: float = scale) -> np.ndarray:
            return solve(arm, tt, physics=PhysicsParams.from_dict({
                "gravity": {"vector": [9.81, 0.0, 0.0], "linear_density": list(
                    scale * np.array([0.06, 0.04, 0.02])[:arm.n_sections])},
                "solver": {"steps_per_section": int(n), "tolerance": 1e-12}},
                n_sections=arm.n_sections)).tip_position
        ref = tip(320)
        err = [float(np.abs(tip(n) - ref).max()) for n in steps]
        axes[2].loglog(steps, err, "o-", label=f"gravity +x, {scale:g}x density")
    axes[2].loglog(steps, err[0] * (steps / steps[0]) ** -4.0, "k:", label="slope -4")
    axes[2].set_xlabel("steps per section")
    axes[2].set_ylabel("tip error vs 320 steps [m]")
    axes[2].set_title("RKMK4 discretisation error", fontsize=10)
    axes[2].legend(fontsize=8)
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


if __name__ == "__main__":  # python -m tendon_arm_ros.physics.figures OUT.png [ARM.yaml]
    import sys

    from ..model.arm_file import load_arm

    if len(sys.argv) not in (2, 3):
        sys.exit("usage: python -m tendon_arm_ros.physics.figures OUT.png [ARM.yaml]")
    print(validation_figure(load_arm(sys.argv[2] if len(sys.argv) == 3 else None), sys.argv[1]))
