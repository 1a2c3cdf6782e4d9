"""Task-space trajectories of the paper's Section IV and tracking with warm starts."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .ik import IKSolver, PathResult
from .kinematics import curve_parameters, forward_kinematics
from .params import ArmParams

PAPER_LINE_START = (-0.05, 0.4, -1.0)
PAPER_LINE_END = (0.5, -0.4, -1.2)


def straight_line(start, goal, points: int = 150) -> np.ndarray:
    """``points`` evenly spaced positions from ``start`` to ``goal`` inclusive, (N, 3)."""
    if points < 2:
        raise ValueError(f"a line needs at least 2 points, got {points}")
    a = np.asarray(start, dtype=float).reshape(3)
    b = np.asarray(goal, dtype=float).reshape(3)
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise ValueError("line end points must be finite")
    s = np.linspace(0.0, 1.0, points)[:, None]
    return a + s * (b - a)


def paper_line(points: int = 150) -> np.ndarray:
    """Section IV line from (-0.05, 0.4, -1.0) to (0.5, -0.4, -1.2)."""
    return straight_line(PAPER_LINE_START, PAPER_LINE_END, points)


PAPER_HELIX_RADIUS = 0.7     # m
PAPER_HELIX_TURNS = 2.0      # 4 pi t for t in [0, 1]
PAPER_HELIX_RISE = 0.4       # m over the whole helix (0.2 m per turn)
PAPER_HELIX_START_Z = -1.2   # m
# The paper's helix scaled by this and started this low lies inside the bounded
# workspace of Table I (arcs >= 50 % of L) at the demo's 250 N cap: every one of its
# waypoints is reached, with at most ~225 N on any tendon (test_trajectory.py).
REACHABLE_HELIX_SCALE = 0.5
REACHABLE_HELIX_START_Z = -1.3


def helix(points: int = 150, *, radius: float = PAPER_HELIX_RADIUS,
          turns: float = PAPER_HELIX_TURNS, rise: float = PAPER_HELIX_RISE,
          start_z: float = PAPER_HELIX_START_Z) -> np.ndarray:
    """``points`` positions (N, 3) of a helix about the z axis, starting at (radius, 0,
    start_z) and rising by ``rise`` over ``turns`` turns (the paper's Section IV form)."""
    if points < 2:
        raise ValueError(f"a helix needs at least 2 points, got {points}")
    values = np.array([radius, turns, rise, start_z], dtype=float)
    if not np.all(np.isfinite(values)) or radius <= 0 or turns <= 0:
        raise ValueError(f"a helix needs a finite radius > 0 and turns > 0, got radius "
                         f"{radius}, turns {turns}, rise {rise}, start_z {start_z}")
    t = np.linspace(0.0, 1.0, points)
    angle = 2 * np.pi * turns * t
    return np.stack([radius * np.cos(angle), radius * np.sin(angle), start_z + rise * t],
                    axis=1)


def paper_helix(points: int = 150) -> np.ndarray:
    """Section IV helix [0.7 cos(4 pi t), 0.7 sin(4 pi t), -1.2 + 0.4 t], t in [0, 1].

    Most of it lies outside the bounded workspace (it needs unbounded tensions and
    negative arc lengths): plan it to see how much, follow :func:`reachable_helix`."""
    return helix(points)


def reachable_helix(points: int = 150, scale: float = REACHABLE_HELIX_SCALE,
                    start_z: float = REACHABLE_HELIX_START_Z) -> np.ndarray:
    """The paper's helix shape (two turns, its pitch relative to its radius, starting on
    the +x side) scaled by ``scale`` and started at ``start_z``: by default a 0.35 m
    radius, 0.2 m tall helix from z = -1.3 m that the arm reaches everywhere at 250 N."""
    if not (math.isfinite(scale) and scale > 0):
        raise ValueError(f"scale must be a finite number > 0, got {scale}")
    return helix(points, radius=scale * PAPER_HELIX_RADIUS, turns=PAPER_HELIX_TURNS,
                 rise=scale * PAPER_HELIX_RISE, start_z=start_z)


@dataclass(frozen=True)
class TrackingResult:
    waypoints: np.ndarray
    path: PathResult
    errors_m: np.ndarray  # |FK(solved tensions) - waypoint| per point

    @property
    def max_error_m(self) -> float:
        return float(self.errors_m.max())

    @property
    def mean_error_m(self) -> float:
        return float(self.errors_m.mean())

    def reachable_fraction(self, tolerance: float = 1e-3) -> float:
        """Share of the waypoints the bounded IK reaches within ``tolerance`` (m)."""
        return float(np.mean(self.errors_m <= tolerance))

    @property
    def worst_index(self) -> int:
        return int(np.argmax(self.errors_m))

    def summary(self) -> dict:
        p = self.path
        return {
            "points": len(self.waypoints),
            "converged": int(sum(s == "converged" for s in p.statuses)),
            "unreachable": p.unreachable_indices,
            "max_error_m": self.max_error_m,
            "mean_error_m": self.mean_error_m,
            "max_tension_step_n": float(p.max_tension_step.max()) if len(p.max_tension_step)
            else 0.0,
            "discontinuities": p.discontinuities,
        }


def track(solver: IKSolver, waypoints, warm_start=None) -> TrackingResult:
    W = np.asarray(waypoints, dtype=float)
    path = solver.solve_path(W, warm_start=warm_start)
    errors = np.linalg.norm(path.tip_positions - W, axis=1)
    return TrackingResult(waypoints=W, path=path, errors_m=errors)


def coupling_demonstration(arm: ArmParams, tensions=None,
                           variant: str | None = None) -> dict[str, np.ndarray]:
    """The paper's Fig. 5: raise tendon (3, 1) alone and watch every section bend.

    Returns the tension sweep and, per section, the bending angle, plane angle and
    arc length; plus the tip positions.  The distal moment couples into the
    proximal sections (eqs. (12)-(15)), so the mid and base sections bend too.
    """
    sweep = np.linspace(0.0, 40.0, 9) if tensions is None else np.asarray(tensions, dtype=float)
    T = np.zeros((sweep.size, arm.n_tendons))
    T[:, 3 * (arm.n_sections - 1)] = sweep
    cp = curve_parameters(arm, T, variant)
    return {
        "tension": sweep,
        "bending_angle": cp.bending_angle,
        "plane_angle": cp.plane_angle,
        "arc_length": cp.arc_length,
        "tip_position": forward_kinematics(arm, T, variant).position,
    }
