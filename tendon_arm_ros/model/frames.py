"""Rigid transforms of the arm's frames, as TF publishes them (docs/ros.md, "TF"): the
chain of section-end frames relative to each other, the mount's validated pose, and the
quaternion conversions (x, y, z, w, as ROS orders them).  Pure numpy, no ROS."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from . import kinematics as kin
from .kinematics import rotation_to_quaternion
from .protocol import ArmModel

#: A mount quaternion farther than this from unit norm is normalised, and the node says so.
UNIT_TOLERANCE = 1e-6


class FrameError(ValueError):
    """A frame name or a mount pose that cannot be published; the text says why."""


def check_frame_id(name: object, what: str) -> str:
    """``name`` if it is a usable TF frame id, else FrameError: a non-empty string
    without whitespace, not starting with '/' (tf2 rejects such ids)."""
    if not isinstance(name, str) or not name:
        raise FrameError(f"{what} must be a non-empty frame name, got {name!r}")
    if name.startswith("/"):
        raise FrameError(f"{what} {name!r} starts with '/': tf2 frame ids have no leading "
                         f"slash (use {name.lstrip('/')!r})")
    if any(c.isspace() for c in name):
        raise FrameError(f"{what} {name!r} contains whitespace")
    return name


@dataclass(frozen=True)
class Mount:
    """Where the arm's base sits in its parent frame: a translation (m) and a unit
    quaternion (x, y, z, w)."""

    translation: np.ndarray
    quaternion: np.ndarray
    normalised_from: float = 1.0  # the norm of the quaternion as given

    @property
    def rotation(self) -> np.ndarray:
        return quaternion_to_rotation(self.quaternion)

    def apply(self, points: np.ndarray) -> np.ndarray:
        """(..., 3) points in the base frame, in the parent frame."""
        return np.asarray(points, dtype=float) @ self.rotation.T + self.translation


def mount(translation: Sequence[float], quaternion: Sequence[float]) -> Mount:
    """A validated mount: three finite metres and four finite quaternion components
    (x, y, z, w) of non-zero norm, normalised to unit length; FrameError otherwise."""
    t = np.asarray(list(translation), dtype=float)
    q = np.asarray(list(quaternion), dtype=float)
    if t.shape != (3,):
        raise FrameError(f"the mount translation needs 3 values (x, y, z in m), got {t.size}")
    if not np.all(np.isfinite(t)):
        raise FrameError(f"the mount translation {t.tolist()} is not finite")
    if q.shape != (4,):
        raise FrameError(f"the mount rotation needs 4 values (quaternion x, y, z, w), "
                         f"got {q.size}")
    if not np.all(np.isfinite(q)):
        raise FrameError(f"the mount rotation {q.tolist()} is not finite")
    norm = float(np.linalg.norm(q))
    if norm < 1e-9:
        raise FrameError(f"the mount rotation {q.tolist()} has zero norm: no rotation "
                         "(the identity is [0, 0, 0, 1])")
    return Mount(translation=t, quaternion=q / norm, normalised_from=norm)


def quaternion_to_rotation(q: Sequence[float]) -> np.ndarray:
    """The rotation matrix of a unit quaternion (x, y, z, w)."""
    x, y, z, w = (float(v) for v in q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def chain(positions: np.ndarray, rotations: np.ndarray
          ) -> list[tuple[np.ndarray, np.ndarray]]:
    """The frames ``(n, 3)`` / ``(n, 3, 3)`` of one configuration in the base frame as a
    chain: each one's translation and quaternion (x, y, z, w) in the frame before it (the
    first in the base frame), as TF publishes a serial chain."""
    out = []
    p_prev, R_prev = np.zeros(3), np.eye(3)
    for p, R in zip(np.asarray(positions, dtype=float), np.asarray(rotations, dtype=float),
                    strict=True):
        out.append((R_prev.T @ (p - p_prev), rotation_to_quaternion(R_prev.T @ R)))
        p_prev, R_prev = p, R
    return out


def compose(parent: tuple[np.ndarray, np.ndarray], child: tuple[np.ndarray, np.ndarray]
            ) -> tuple[np.ndarray, np.ndarray]:
    """``parent`` ∘ ``child``: (translation, quaternion x y z w) pairs, as tf2 composes
    a lookup through a chain."""
    (tp, qp), (tc, qc) = parent, child
    Rp = quaternion_to_rotation(qp)
    R = Rp @ quaternion_to_rotation(qc)
    return Rp @ np.asarray(tc, dtype=float) + np.asarray(tp, dtype=float), \
        rotation_to_quaternion(R)


def angle_between(qa: Sequence[float], qb: Sequence[float]) -> float:
    """The rotation angle (rad) between two unit quaternions (x, y, z, w)."""
    d = abs(float(np.dot(np.asarray(qa, dtype=float), np.asarray(qb, dtype=float))))
    return 2.0 * math.acos(min(1.0, d))


_SECTION_ENDS = np.array([1.0])


def section_frames(model: ArmModel, tensions: np.ndarray) -> kin.Pose:
    """The frames at the end of every section, position (M, n, 3) and rotation
    (M, n, 3, 3); the last is the tip pose.  The model's own ``section_frames`` where it
    has one (the constant-curvature kernel's plain-float path), else its backbone at the
    section ends (what an augmented model's ``tip_pose`` computes anyway)."""
    own = getattr(model, "section_frames", None)
    if own is not None:
        return own(tensions)
    bb = model.backbone(tensions, stations=_SECTION_ENDS)
    return kin.Pose(position=bb.position[:, 1:], rotation=bb.rotation[:, 1:])
