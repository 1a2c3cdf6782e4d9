"""Arm parameters: the validated value every model and tool takes, and its YAML form.

:class:`ArmParams` holds the geometry and stiffness of the sections (base first), the
``limits`` (IK and driver bounds) and the arm file's optional blocks as plain mappings:
``physics`` (parsed by ``physics/``), ``effects`` (``model/augmented.py``),
``actuation`` (``model/displacement.py``) and ``measurement``
(``model/measurement.py``).  Reading an arm file, and parsing those blocks when it is
read, is ``model/arm_file.py``.  Every error names the file, the key and the offending
value.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from ..interfaces import TENDONS_PER_SECTION, joint_name

VARIANTS = ("paper", "consistent")


class ArmParamsError(ValueError):
    """An arm file or parameter set is invalid; the message says where and why."""


@dataclass(frozen=True)
class Limits:
    """Bounds the IK planner and the driver respect (tensions in N)."""

    tension_min: float = 0.0
    tension_max: float = 300.0
    arc_length_min_fraction: float = 0.5


@dataclass(frozen=True, eq=False)
class ArmParams:
    """Geometry and stiffness of an n-section, three-tendon-per-section arm.

    Arrays are indexed by section, base first.  ``tendon_radii`` is (n, 3): the
    radius of each tendon in its own section (they pass through proximal
    sections at the same radius and angle).  ``plane_offsets`` (the paper's
    bending-plane offset, eq. (18)) turn a section's tendon pattern in the same
    sense as the joint offsets beta: tendon j sits at ``(j - 1) 2 pi / 3 - offset``,
    the convention of the ``physics:`` and ``effects:`` blocks too.  ``segment_fractions`` and
    ``segment_stiffness`` are per-section tuples describing the paper's
    multi-segment option (Section V): a section of k constant-curvature segments
    that share the section's moment but have their own B.
    """

    lengths: np.ndarray
    tendon_radii: np.ndarray
    axial_stiffness: np.ndarray
    bending_stiffness: np.ndarray
    joint_offsets: np.ndarray
    plane_offsets: np.ndarray
    segment_fractions: tuple[np.ndarray, ...]
    segment_stiffness: tuple[np.ndarray, ...]
    names: tuple[str, ...]
    variant: str = "paper"
    name: str = "arm"
    limits: Limits = field(default_factory=Limits)
    physics: Mapping[str, Any] = field(default_factory=dict)
    effects: Mapping[str, Any] = field(default_factory=dict)
    source: str = "<memory>"
    actuation: Mapping[str, Any] = field(default_factory=dict)
    measurement: Mapping[str, Any] = field(default_factory=dict)

    @property
    def displacement_driven(self) -> bool:
        """True when the arm file's ``actuation`` block says ``mode: displacement``:
        the model's input is then the nine tendon displacements (m, positive = pulled
        in), not tensions."""
        return str(self.actuation.get("mode", "tension")) == "displacement"

    @property
    def n_sections(self) -> int:
        return int(self.lengths.shape[0])

    @property
    def n_tendons(self) -> int:
        return TENDONS_PER_SECTION * self.n_sections

    @property
    def total_length(self) -> float:
        return float(self.lengths.sum())

    @property
    def joint_names(self) -> list[str]:
        return joint_names(self.n_sections)

    @property
    def effective_bending_stiffness(self) -> np.ndarray:
        """Series stiffness of each section's segments: s/B_eff = sum(s_k/B_k)."""
        return np.array(
            [1.0 / float(np.sum(f / b)) for f, b in zip(self.segment_fractions,
                                                        self.segment_stiffness, strict=True)]
        )

    def max_through_tension(self) -> np.ndarray:
        """Largest total tension through each section that keeps its arc length
        at or above ``arc_length_min_fraction`` of its length (eq. (6), 3K)."""
        frac = self.limits.arc_length_min_fraction
        return 3.0 * self.axial_stiffness * self.lengths * (1.0 - frac)

    def with_variant(self, variant: str) -> ArmParams:
        if variant not in VARIANTS:
            raise ArmParamsError(f"variant must be one of {VARIANTS}, got {variant!r}")
        return replace(self, variant=variant)

    def replace(self, **changes: Any) -> ArmParams:
        """A copy with some fields changed, re-validated."""
        new = replace(self, **changes)
        validate_arrays(new)
        return new

    def to_dict(self) -> dict[str, Any]:
        """The YAML structure this object was (or could have been) loaded from."""
        sections = []
        for i in range(self.n_sections):
            radii = self.tendon_radii[i]
            sec: dict[str, Any] = {
                "name": self.names[i],
                "length": float(self.lengths[i]),
                "tendon_radius": float(radii[0]) if np.all(radii == radii[0])
                else [float(r) for r in radii],
                "axial_stiffness": float(self.axial_stiffness[i]),
                "bending_stiffness": float(self.bending_stiffness[i]),
                "joint_offset": float(self.joint_offsets[i]),
            }
            if self.plane_offsets[i] != 0.0:
                sec["plane_offset"] = float(self.plane_offsets[i])
            if len(self.segment_fractions[i]) > 1:
                sec["segments"] = [
                    {"fraction": float(f), "bending_stiffness": float(b)}
                    for f, b in zip(self.segment_fractions[i], self.segment_stiffness[i],
                                    strict=True)
                ]
            sections.append(sec)
        out: dict[str, Any] = {
            "arm": {"name": self.name, "variant": self.variant, "sections": sections},
            "limits": {
                "tension_min": self.limits.tension_min,
                "tension_max": self.limits.tension_max,
                "arc_length_min_fraction": self.limits.arc_length_min_fraction,
            },
        }
        if self.physics:
            out["physics"] = _plain(self.physics)
        if self.effects:
            out["effects"] = _plain(self.effects)
        if self.actuation:
            out["actuation"] = _plain(self.actuation)
        if self.measurement:
            out["measurement"] = _plain(self.measurement)
        return out

    def save(self, path: str | os.PathLike[str]) -> None:
        Path(path).write_text(yaml.safe_dump(self.to_dict(), sort_keys=False))


def joint_names(n_sections: int = 3) -> list[str]:
    """``tendon_<section>_<tendon>``, section first, base = 1."""
    return [joint_name(i, j) for i in range(1, n_sections + 1)
            for j in range(1, TENDONS_PER_SECTION + 1)]


def _plain(obj: Any) -> Any:
    if isinstance(obj, Mapping):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _plain(obj.tolist())
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def checked_number(value: Any, where: str, *, positive: bool = False,
                   nonnegative: bool = False,
                   error: type[ArmParamsError] = ArmParamsError) -> float:
    """A finite number read from an arm file, else ``error`` naming ``where`` and the value
    (shared by the arm, ``effects:`` and ``physics:`` blocks)."""
    if isinstance(value, str):
        # PyYAML (YAML 1.1) reads ``1.0e6`` (no sign in the exponent) as a string.
        try:
            value = float(value)
        except ValueError:
            raise error(f"{where}: expected a number, got {value!r}") from None
    if isinstance(value, bool) or not isinstance(value, int | float | np.number):
        raise error(f"{where}: expected a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise error(f"{where}: must be finite, got {value!r}")
    if positive and v <= 0.0:
        raise error(f"{where}: must be > 0, got {value!r}")
    if nonnegative and v < 0.0:
        raise error(f"{where}: must be >= 0, got {value!r}")
    return v


def check_keys(block: Mapping[str, Any], allowed: set[str], where: str,
               error: type[ArmParamsError] = ArmParamsError) -> None:
    """``error`` naming the first key of ``block`` that is not ``allowed``."""
    unknown = sorted(str(k) for k in set(block) - allowed)
    if unknown:
        raise error(f"{where}: unknown key {unknown[0]!r} (allowed: {', '.join(sorted(allowed))})")


def validate_arrays(p: ArmParams) -> None:
    """``ArmParamsError`` naming the first array, variant or limit of ``p`` that is out of
    shape or range."""
    n = p.lengths.shape[0]
    if n < 1:
        raise ArmParamsError(f"{p.source}: arm.sections: at least one section is required")
    checks = {
        "length": (p.lengths, (n,), True),
        "axial_stiffness": (p.axial_stiffness, (n,), True),
        "bending_stiffness": (p.bending_stiffness, (n,), True),
        "tendon_radius": (p.tendon_radii, (n, TENDONS_PER_SECTION), True),
        "joint_offset": (p.joint_offsets, (n,), False),
        "plane_offset": (p.plane_offsets, (n,), False),
    }
    for key, (arr, shape, positive) in checks.items():
        if arr.shape != shape:
            raise ArmParamsError(f"{p.source}: {key}: expected shape {shape}, got {arr.shape}")
        bad = ~np.isfinite(arr) | ((arr <= 0) if positive else False)
        if np.any(bad):
            idx = np.argwhere(bad)[0]
            raise ArmParamsError(
                f"{p.source}: arm.sections[{idx[0]}].{key}: must be "
                f"{'finite and > 0' if positive else 'finite'}, got {arr[tuple(idx)]!r}"
            )
    if p.variant not in VARIANTS:
        raise ArmParamsError(f"{p.source}: arm.variant: must be one of {VARIANTS}, "
                             f"got {p.variant!r}")
    lim = p.limits
    if not (0.0 <= lim.tension_min < lim.tension_max and math.isfinite(lim.tension_max)):
        raise ArmParamsError(
            f"{p.source}: limits: need 0 <= tension_min < tension_max, got "
            f"{lim.tension_min!r}, {lim.tension_max!r}"
        )
    if not 0.0 < lim.arc_length_min_fraction < 1.0:
        raise ArmParamsError(f"{p.source}: limits.arc_length_min_fraction: must be in (0, 1), "
                             f"got {lim.arc_length_min_fraction!r}")
