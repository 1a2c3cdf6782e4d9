"""Where the measured markers are: the arm file's ``measurement:`` block.

A motion-capture system sees markers, not the backbone, and in its own frame,
not in ``tendon_arm_base``.  The block says how to get from the model's backbone
to what the system reports (``docs/real_data.md``)::

    measurement:
      frame: mocap                 # the frame the markers are reported in (a name)
      tip_marker_offset: 0.008     # m: the tip marker sits this far beyond the tip,
                                   #    along the backbone tangent
      registration:                # p_measured = R p_base + translation
        translation: [0.0, 0.0, 0.0]   # m
        rotation: [3.14159, 0.0, 0.0]  # rad, rotation vector of R

Without a block the markers are the backbone points themselves in the base
frame, as before.  Calibration fits the registration and the offset
(``calibration/arm_fit.py``, kinds ``registration`` and ``marker_offset``).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .effects.terms import MarkerTerm
from .params import ArmParams, ArmParamsError, check_keys

_KEYS = {"frame", "tip_marker_offset", "registration"}
_REGISTRATION_KEYS = {"translation", "rotation"}


@dataclass(frozen=True)
class Measurement:
    """Numeric form of a ``measurement:`` block (identity and no offset by default)."""

    frame: str = "tendon_arm_base"
    tip_marker_offset: float = 0.0
    translation: np.ndarray = None  # (3,) m
    rotation_vector: np.ndarray = None  # (3,) rad

    def __post_init__(self) -> None:
        if self.translation is None:
            object.__setattr__(self, "translation", np.zeros(3))
        if self.rotation_vector is None:
            object.__setattr__(self, "rotation_vector", np.zeros(3))

    @property
    def rotation(self) -> np.ndarray:
        return rotation_matrix(self.rotation_vector)

    @property
    def identity(self) -> bool:
        return (self.tip_marker_offset == 0.0 and not np.any(self.translation)
                and not np.any(self.rotation_vector))


def rotation_matrix(rotation_vector: np.ndarray) -> np.ndarray:
    """Rodrigues' formula for a rotation vector (3,) -> (3, 3)."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(np.asarray(rotation_vector, dtype=float)).as_matrix()


def _vector3(value: Any, where: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ArmParamsError(f"{where}: expected 3 numbers, got {value!r}") from None
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ArmParamsError(f"{where}: expected 3 finite numbers, got {value!r}")
    return arr


def parse_measurement(block: Mapping[str, Any] | None, source: str = "<measurement>"
                      ) -> Measurement:
    """Validate a ``measurement:`` block; errors name the file and the key."""
    if not block:
        return Measurement()
    where = f"{source}: measurement"
    if not isinstance(block, Mapping):
        raise ArmParamsError(f"{where}: must be a mapping, got {block!r}")
    check_keys(block, _KEYS, where)
    offset = block.get("tip_marker_offset", 0.0)
    if isinstance(offset, str):  # PyYAML reads 8.0e-3 without a sign as a string
        try:
            offset = float(offset)
        except ValueError:
            raise ArmParamsError(f"{where}.tip_marker_offset: expected a number (m), "
                                 f"got {offset!r}") from None
    if isinstance(offset, bool) or not isinstance(offset, int | float) \
            or not np.isfinite(offset):
        raise ArmParamsError(f"{where}.tip_marker_offset: expected a finite number (m), "
                             f"got {offset!r}")
    reg = block.get("registration") or {}
    if not isinstance(reg, Mapping):
        raise ArmParamsError(f"{where}.registration: must be a mapping, got {reg!r}")
    unknown = sorted(set(reg) - _REGISTRATION_KEYS)
    if unknown:
        raise ArmParamsError(f"{where}.registration: unknown key {unknown[0]!r} "
                             f"(allowed: {', '.join(sorted(_REGISTRATION_KEYS))})")
    return Measurement(
        frame=str(block.get("frame", "tendon_arm_base")),
        tip_marker_offset=float(offset),
        translation=_vector3(reg.get("translation", [0.0, 0.0, 0.0]),
                             f"{where}.registration.translation"),
        rotation_vector=_vector3(reg.get("rotation", [0.0, 0.0, 0.0]),
                                 f"{where}.registration.rotation"),
    )


def measurement_block(m: Measurement) -> dict[str, Any]:
    """The YAML form of ``m`` (inverse of :func:`parse_measurement`)."""
    return {"frame": m.frame, "tip_marker_offset": float(m.tip_marker_offset),
            "registration": {"translation": [float(v) for v in m.translation],
                             "rotation": [float(v) for v in m.rotation_vector]}}


def measured_markers(m: Measurement, positions: np.ndarray, rotations: np.ndarray,
                     marker_stations: np.ndarray, n_sections: int,
                     capture: Sequence[MarkerTerm] = ()) -> np.ndarray:
    """Model backbone points (M, K, 3) with their frames (M, K, 3, 3) at
    ``marker_stations`` -> what the measuring system reports (M, K, 3): the tip
    station moved ``tip_marker_offset`` along the tangent (-z of the body frame), the
    capture system's terms applied in order (the effects' ``capture``: a marker off its
    station, the capture frame turned, a scale error; in the base frame), then every
    point mapped into the measuring frame."""
    if m.identity and not capture:
        return positions
    out = np.array(positions, dtype=float, copy=True)
    ms = np.asarray(marker_stations, dtype=float).reshape(-1, 2)
    if m.tip_marker_offset != 0.0:
        tip = (ms[:, 0] == n_sections) & (np.abs(ms[:, 1] - 1.0) < 1e-12)
        out[:, tip] -= m.tip_marker_offset * np.asarray(rotations)[:, tip][..., :, 2]
    for term in capture:
        out = term.apply(out, rotations if term.needs_frames else None, ms, n_sections)
    if np.any(m.rotation_vector) or np.any(m.translation):
        out = out @ m.rotation.T + m.translation
    return out


def marker_positions_from_backbone(bb_fn: Callable[..., Any], tensions: np.ndarray,
                                   marker_stations: np.ndarray,
                                   arm: ArmParams | None = None) -> np.ndarray:
    """Positions (M, K, 3) of markers at ``(section, fraction)`` stations (section 1-based)
    on the backbone ``bb_fn(tensions, stations=fractions)`` computes, as the arm file's
    ``measurement:`` block says they are measured."""
    ms = np.asarray(marker_stations, dtype=float).reshape(-1, 2)
    fractions = np.unique(ms[:, 1])
    bb = bb_fn(tensions, stations=fractions)
    n_frac = fractions.size
    idx = [1 + (int(sec) - 1) * n_frac + int(np.searchsorted(fractions, fr))
           for sec, fr in ms]
    if arm is None or not arm.measurement:
        return bb.position[:, idx]
    return measured_markers(parse_measurement(arm.measurement, arm.source),
                            bb.position[:, idx], bb.rotation[:, idx], ms, arm.n_sections)


def to_base_frame(m: Measurement, measured: np.ndarray) -> np.ndarray:
    """Measured points (..., 3) in the measuring frame -> ``tendon_arm_base``
    (the registration inverted; the marker offset is not undone)."""
    return (np.asarray(measured, dtype=float) - m.translation) @ m.rotation
