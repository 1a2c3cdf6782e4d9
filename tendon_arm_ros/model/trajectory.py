"""Task-space trajectories of the paper's Section IV and tracking with warm starts."""

from __future__ import annotations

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


def paper_helix(points: int = 150) -> np.ndarray:
    """Section IV helix [0.7 cos(4 pi t), 0.7 sin(4 pi t), -1.2 + 0.4 t], t in [0, 1]."""
    if points < 2:
        raise ValueError(f"a helix needs at least 2 points, got {points}")
    t = np.linspace(0.0, 1.0, points)
    return np.stack([0.7 * np.cos(4 * np.pi * t), 0.7 * np.sin(4 * np.pi * t),
                     -1.2 + 0.4 * t], axis=1)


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
