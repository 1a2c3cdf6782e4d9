"""The main job's tracking metrics, pure numpy: how far a measured tip track is from a
plan in time (resampled at the waypoint times, and after the best time shift) and in
space (distance from the commanded path).  No rclpy; ``apps/demo.py`` feeds them."""

from __future__ import annotations

import numpy as np

from ..model.params import ArmParams


def resample(t: np.ndarray, positions: np.ndarray, at: np.ndarray) -> np.ndarray:
    """Positions (K, 3) sampled at times ``t`` (K,), linearly interpolated at ``at`` (N,);
    held at the ends outside ``t``."""
    positions = np.asarray(positions, dtype=float)
    return np.stack([np.interp(at, t, positions[:, k]) for k in range(positions.shape[1])],
                    axis=1)


def robust_resample(t: np.ndarray, positions: np.ndarray, at: np.ndarray,
                    jump: float = 0.02, neighbours: int = 2) -> np.ndarray:
    """:func:`resample` after dropping the samples farther than ``jump`` (m) from the
    median of themselves and their ``neighbours`` on each side.  One wild motion-capture
    sample (a 124 mm jump that is gone at the next sample has been seen on the mock)
    would otherwise be the measurement of the waypoint it falls on; the tip cannot move
    2 cm between neighbouring samples and back, and on good data nothing is dropped."""
    t = np.asarray(t, dtype=float)
    positions = np.asarray(positions, dtype=float)
    n = len(t)
    if n < 2 * neighbours + 1:
        return resample(t, positions, at)
    idx = np.clip(np.arange(n)[:, None] + np.arange(-neighbours, neighbours + 1)[None, :],
                  0, n - 1)
    local = np.median(positions[idx], axis=1)  # (n, 3) running median
    keep = np.linalg.norm(positions - local, axis=1) <= jump
    if keep.sum() < 2:
        return resample(t, positions, at)
    return resample(t[keep], positions[keep], at)


def rms(distances: np.ndarray) -> float:
    """Root mean square of distances (m)."""
    return float(np.sqrt(np.mean(np.square(distances))))


def rms_distance(a: np.ndarray, b: np.ndarray) -> float:
    """RMS of the point-to-point distances of two (N, 3) tracks."""
    return rms(np.linalg.norm(np.asarray(a) - np.asarray(b), axis=1))


def best_lag(t: np.ndarray, positions: np.ndarray, at: np.ndarray, planned: np.ndarray,
             max_lag: float = 0.5, step: float = 0.01) -> tuple[float, float]:
    """The delay (s, a multiple of ``step`` in [0, ``max_lag``]) of the measured track
    (``t``, ``positions``) behind the plan (``planned`` due at ``at``), and the RMS
    distance once it is removed.  The first of equal RMS wins (the smallest lag)."""
    best = (0.0, np.inf)
    for lag in np.arange(0.0, max_lag + 1e-9, step):
        error = rms_distance(resample(t, positions, at + lag), planned)
        if error < best[1]:
            best = (float(lag), error)
    return best


def commanded_path(tensions: np.ndarray, substeps: int = 8,
                   arm: ArmParams | None = None) -> np.ndarray:
    """The tip path the driver is asked to follow: the model's FK along the tensions
    interpolated linearly between waypoints, as the driver interpolates them in time.
    Between two waypoints where the IK changed solution branch this is not the straight
    segment between their tips, and the arm really goes the long way round."""
    from ..model import default_arm, forward_kinematics

    arm = default_arm() if arm is None else arm
    T = np.asarray(tensions, dtype=float)
    if len(T) < 2:
        return forward_kinematics(arm, T).position
    u = np.arange(substeps) / substeps
    dense = (T[:-1, None, :] + u[None, :, None] * (T[1:] - T[:-1])[:, None, :]
             ).reshape(-1, T.shape[1])
    dense = np.vstack([dense, T[-1:]])
    return forward_kinematics(arm, np.maximum(dense, 0.0)).position


def distance_to_polyline(points: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """Distance of each point (K, 3) to the polyline through ``vertices`` (N, 3)."""
    points = np.asarray(points, dtype=float).reshape(-1, 3)
    vertices = np.asarray(vertices, dtype=float).reshape(-1, 3)
    if len(points) == 0:
        return np.zeros(0)
    if len(vertices) == 1:
        return np.linalg.norm(points - vertices[0], axis=1)
    a, b = vertices[:-1], vertices[1:]
    ab = b - a
    length2 = np.maximum(np.sum(ab * ab, axis=1), 1e-18)
    u = np.clip(np.einsum("kj,sj->ks", points, ab) - np.sum(a * ab, axis=1), 0, None)
    u = np.minimum(u / length2, 1.0)
    closest = a[None] + u[..., None] * ab[None]
    return np.sqrt(np.min(np.sum((points[:, None] - closest) ** 2, axis=2), axis=1))
