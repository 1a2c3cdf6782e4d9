"""Time parameterisation of a planned path: when the arm reaches each waypoint."""

from __future__ import annotations

import numpy as np


def time_parameterise(tip_positions: np.ndarray, speed: float, lead_time: float,
                      min_step: float = 1e-3, tensions: np.ndarray | None = None,
                      tension_rate: float = 0.0) -> np.ndarray:
    """Times from start (s) for a tip path followed at ``speed`` (m/s).

    The first point is reached after ``lead_time``; every step lasts at least
    ``min_step`` so that times strictly increase even where the tip stands still.
    With ``tensions`` (N, 9) and ``tension_rate`` > 0 (N/s), no tendon's tension
    changes faster than that rate either: where the IK jumps to another solution
    branch the tip barely moves but tensions change a lot, and a fast jump makes the
    tension loop overshoot into the driver's abort limit.
    """
    steps = np.linalg.norm(np.diff(np.asarray(tip_positions, dtype=float), axis=0), axis=1)
    durations = np.maximum(steps / speed, min_step)
    if tensions is not None and tension_rate > 0 and len(tensions) > 1:
        jumps = np.max(np.abs(np.diff(np.asarray(tensions, dtype=float), axis=0)), axis=1)
        durations = np.maximum(durations, jumps / tension_rate)
    return lead_time + np.concatenate([[0.0], np.cumsum(durations)])
