"""Checks of a plan request (tip waypoints, their orientations, a tolerance) that name
what is wrong with a status code a client can act on.

The codes are the names of the constants of ``tendon_arm_interfaces/msg/PlanStatus``
(docs/ros.md, "Plan status"); the ik node maps each name to its number.

Orientation: a plan request gives tip *positions*. The IK solves for three of the arm's
nine tension degrees of freedom and keeps the solution nearest the previous waypoint, so
the tip's orientation is whatever that solution gives (reported in the achieved path);
it is not a goal. The identity quaternion (what every ROS client sends when it leaves
the orientation unset) therefore means "unspecified"; any other valid orientation is
refused as UNSUPPORTED_ORIENTATION rather than silently ignored, and a quaternion that is
not a rotation (NaN, zero or non-unit norm) as INVALID_ORIENTATION.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

OK = "OK"
PARTIAL = "PARTIAL"
UNREACHABLE = "UNREACHABLE"
INVALID_INPUT = "INVALID_INPUT"
WRONG_FRAME = "WRONG_FRAME"
EMPTY_PATH = "EMPTY_PATH"
INVALID_TOLERANCE = "INVALID_TOLERANCE"
INVALID_ORIENTATION = "INVALID_ORIENTATION"
UNSUPPORTED_ORIENTATION = "UNSUPPORTED_ORIENTATION"
INVALID_OPTION = "INVALID_OPTION"

STATUSES = (OK, PARTIAL, UNREACHABLE, INVALID_INPUT, WRONG_FRAME, EMPTY_PATH,
            INVALID_TOLERANCE, INVALID_ORIENTATION, UNSUPPORTED_ORIENTATION, INVALID_OPTION)

#: A quaternion this far from unit norm is not a rotation (tf2 accepts about 1e-3 too).
UNIT_NORM_TOLERANCE = 1e-3
#: Rotations smaller than this angle (rad) count as the identity (float32 round-off).
IDENTITY_ANGLE = 1e-6


class PlanRequestError(ValueError):
    """A request that gives no plan: ``status`` (a PlanStatus name), the reason, and the
    waypoint it is about (-1 for none in particular)."""

    def __init__(self, status: str, reason: str, waypoint: int = -1) -> None:
        if status not in STATUSES:
            raise ValueError(f"unknown plan status {status!r}")
        super().__init__(reason)
        self.status = status
        self.reason = reason
        self.waypoint = waypoint


def check_frames(frames: Sequence[str], frame_id: str, names: Sequence[str]) -> None:
    """Every frame is ``frame_id`` or empty (read as ``frame_id``); ``names[k]`` says what
    ``frames[k]`` belongs to, with its waypoint index or -1."""
    for k, frame in enumerate(frames):
        if frame not in ("", frame_id):
            name = names[k]
            raise PlanRequestError(
                WRONG_FRAME, f"{name} is in frame {frame!r}; only {frame_id!r} is supported",
                _index(name))


def _index(name: str) -> int:
    word = name.rsplit(" ", 1)[-1]
    return int(word) if word.isdigit() else -1


def check_positions(positions: np.ndarray) -> np.ndarray:
    """(N, 3) finite tip positions (m), N >= 1."""
    positions = np.asarray(positions, dtype=float).reshape(-1, 3)
    if positions.shape[0] == 0:
        raise PlanRequestError(EMPTY_PATH, "the request has no waypoints")
    bad = ~np.isfinite(positions).all(axis=1)
    if bad.any():
        k = int(np.argmax(bad))
        raise PlanRequestError(INVALID_INPUT, f"waypoint {k} has a non-finite position "
                               f"{positions[k].tolist()} (m)", k)
    return positions


def check_orientations(quaternions_xyzw: np.ndarray, names: Sequence[str] | None = None
                       ) -> None:
    """Each quaternion (x, y, z, w) is a unit quaternion of the identity rotation;
    ``names[k]`` says what quaternion k belongs to (default: waypoint k)."""
    q = np.asarray(quaternions_xyzw, dtype=float).reshape(-1, 4)
    names = [f"waypoint {k}" for k in range(len(q))] if names is None else list(names)
    norms = np.linalg.norm(q, axis=1)
    bad = ~np.isfinite(q).all(axis=1) | (np.abs(norms - 1.0) > UNIT_NORM_TOLERANCE)
    if bad.any():
        k = int(np.argmax(bad))
        raise PlanRequestError(
            INVALID_ORIENTATION,
            f"{names[k]}: orientation {q[k].tolist()} (x, y, z, w) is not a rotation "
            f"(norm {norms[k]:.3g}, must be 1 within {UNIT_NORM_TOLERANCE:g})",
            _index(names[k]))
    # rotation angle 2 acos(|w|) of the normalised quaternion (q and -q are the same)
    angles = 2.0 * np.arccos(np.clip(np.abs(q[:, 3]) / norms, 0.0, 1.0))
    turned = angles > IDENTITY_ANGLE
    if turned.any():
        k = int(np.argmax(turned))
        raise PlanRequestError(
            UNSUPPORTED_ORIENTATION,
            f"{names[k]}: orientation {q[k].tolist()} (x, y, z, w) is a "
            f"{math.degrees(angles[k]):.3g} deg rotation; plans take tip positions only "
            "(the tip's orientation follows from the solution): send the identity "
            "(0, 0, 0, 1) for an unspecified orientation", _index(names[k]))


def check_tolerance(tolerance: float, default: float) -> float:
    """The tolerance (m) to use: ``default`` for 0, else a finite number > 0."""
    tolerance = float(tolerance)
    if not math.isfinite(tolerance) or tolerance < 0:
        raise PlanRequestError(INVALID_TOLERANCE,
                               f"tolerance {tolerance} must be a finite number >= 0 (m; "
                               "0 = the node's goal_tolerance)")
    return tolerance or default
