"""Arm parameters: loading, validation and the default (Table I) arm.

The arm file is plain YAML with an ``arm`` block (sections, base first), an
optional ``limits`` block (IK and driver bounds), an optional ``physics`` block
(effects the higher-fidelity simulator adds, parsed by ``physics/``) and an
optional ``effects`` block (an augmented model exported by the mismatch doctor,
parsed by ``model/augmented.py``), an optional ``actuation`` block (tendons driven
by displacement through a series stiffness, parsed by ``model/displacement.py``) and
an optional ``measurement`` block (where the markers sit and how the measuring
frame is registered to the base, parsed by ``model/measurement.py``).  Every error
names the file, the key and the offending value.
"""

from __future__ import annotations

import math
import os
import sys
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from ..interfaces import TENDONS_PER_SECTION, joint_name

VARIANTS = ("paper", "consistent")
PACKAGE = "tendon_arm_ros"

_TOP_KEYS = {"arm", "limits", "physics", "effects", "metadata", "actuation", "measurement"}
_ARM_KEYS = {"name", "variant", "sections"}
_SECTION_KEYS = {
    "name",
    "length",
    "tendon_radius",
    "axial_stiffness",
    "bending_stiffness",
    "joint_offset",
    "plane_offset",
    "segments",
}
_SEGMENT_KEYS = {"fraction", "bending_stiffness"}
_LIMIT_KEYS = {"tension_min", "tension_max", "arc_length_min_fraction"}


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
        _validate_arrays(new)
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


def _validate_arrays(p: ArmParams) -> None:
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


def params_from_dict(data: Any, source: str = "<dict>") -> ArmParams:
    """Build and validate :class:`ArmParams` from the YAML structure."""
    if not isinstance(data, Mapping):
        raise ArmParamsError(f"{source}: top level must be a mapping with an 'arm' key, "
                             f"got {type(data).__name__}")
    check_keys(data, _TOP_KEYS, source)
    arm = data.get("arm")
    if not isinstance(arm, Mapping):
        raise ArmParamsError(f"{source}: 'arm' must be a mapping with a 'sections' list")
    check_keys(arm, _ARM_KEYS, f"{source}: arm")
    sections = arm.get("sections")
    if not isinstance(sections, list) or not sections:
        raise ArmParamsError(f"{source}: arm.sections: must be a non-empty list, got {sections!r}")
    cols: dict[str, list[Any]] = {k: [] for k in _SECTION_KEYS}
    seg_f: list[np.ndarray] = []
    seg_b: list[np.ndarray] = []
    for i, sec in enumerate(sections):
        where = f"{source}: arm.sections[{i}]"
        if not isinstance(sec, Mapping):
            raise ArmParamsError(f"{where}: must be a mapping, got {sec!r}")
        check_keys(sec, _SECTION_KEYS, where)
        for key in ("length", "tendon_radius", "axial_stiffness", "bending_stiffness"):
            if key not in sec:
                raise ArmParamsError(f"{where}: missing key {key!r}")
        cols["name"].append(str(sec.get("name", f"section_{i + 1}")))
        cols["length"].append(checked_number(sec["length"], f"{where}.length", positive=True))
        radius = sec["tendon_radius"]
        if isinstance(radius, list):
            if len(radius) != TENDONS_PER_SECTION:
                raise ArmParamsError(f"{where}.tendon_radius: expected one radius or a list of "
                                     f"{TENDONS_PER_SECTION}, got {len(radius)} values")
            radii = [checked_number(r, f"{where}.tendon_radius[{k}]", positive=True)
                     for k, r in enumerate(radius)]
        else:
            radii = [checked_number(radius, f"{where}.tendon_radius", positive=True)] * 3
        cols["tendon_radius"].append(radii)
        cols["axial_stiffness"].append(
            checked_number(sec["axial_stiffness"], f"{where}.axial_stiffness", positive=True))
        b = checked_number(sec["bending_stiffness"], f"{where}.bending_stiffness", positive=True)
        cols["bending_stiffness"].append(b)
        cols["joint_offset"].append(checked_number(sec.get("joint_offset", 0.0),
                                            f"{where}.joint_offset"))
        cols["plane_offset"].append(checked_number(sec.get("plane_offset", 0.0),
                                            f"{where}.plane_offset"))
        segments = sec.get("segments")
        if segments is None:
            seg_f.append(np.array([1.0]))
            seg_b.append(np.array([b]))
        else:
            if not isinstance(segments, list) or not segments:
                raise ArmParamsError(f"{where}.segments: must be a non-empty list")
            fr, bs = [], []
            for k, seg in enumerate(segments):
                w = f"{where}.segments[{k}]"
                if not isinstance(seg, Mapping):
                    raise ArmParamsError(f"{w}: must be a mapping with fraction, bending_stiffness")
                check_keys(seg, _SEGMENT_KEYS, w)
                fr.append(checked_number(seg.get("fraction"), f"{w}.fraction", positive=True))
                bs.append(checked_number(seg.get("bending_stiffness"), f"{w}.bending_stiffness",
                                  positive=True))
            if abs(sum(fr) - 1.0) > 1e-9:
                raise ArmParamsError(f"{where}.segments: fractions must sum to 1, got {sum(fr)!r}")
            seg_f.append(np.array(fr))
            seg_b.append(np.array(bs))
    limits_block = data.get("limits", {}) or {}
    if not isinstance(limits_block, Mapping):
        raise ArmParamsError(f"{source}: limits: must be a mapping, got {limits_block!r}")
    check_keys(limits_block, _LIMIT_KEYS, f"{source}: limits")
    limits = Limits(**{k: checked_number(v, f"{source}: limits.{k}", nonnegative=True)
                       for k, v in limits_block.items()})
    for key in ("physics", "effects", "actuation", "measurement"):
        if data.get(key) is not None and not isinstance(data[key], Mapping):
            raise ArmParamsError(f"{source}: {key}: must be a mapping, got {data[key]!r}")
    params = ArmParams(
        lengths=np.array(cols["length"]),
        tendon_radii=np.array(cols["tendon_radius"]),
        axial_stiffness=np.array(cols["axial_stiffness"]),
        bending_stiffness=np.array(cols["bending_stiffness"]),
        joint_offsets=np.array(cols["joint_offset"]),
        plane_offsets=np.array(cols["plane_offset"]),
        segment_fractions=tuple(seg_f),
        segment_stiffness=tuple(seg_b),
        names=tuple(cols["name"]),
        variant=str(arm.get("variant", "paper")),
        name=str(arm.get("name", "arm")),
        limits=limits,
        physics=dict(data.get("physics") or {}),
        effects=dict(data.get("effects") or {}),
        source=source,
        actuation=dict(data.get("actuation") or {}),
        measurement=dict(data.get("measurement") or {}),
    )
    _validate_arrays(params)
    _validate_blocks(params)
    return params


def _validate_blocks(p: ArmParams) -> None:
    """Parse the ``actuation`` and ``measurement`` blocks once, so a broken one fails
    when the file is loaded (naming the key), not at the first evaluation."""
    from .displacement import parse_actuation
    from .measurement import parse_measurement

    parse_actuation(p.actuation, p.n_sections, p.source)
    parse_measurement(p.measurement, p.source)


def config_dir() -> Path:
    """The installed ``config/`` folder of this package.

    Looked up, in order: the ament index (colcon / ROS install), the ``share/``
    of the prefix this module is installed in (pip, ``--prefix``, colcon), the running
    Python's prefix, and the source tree (editable install).
    """
    candidates: list[Path] = []
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        if prefix:
            candidates.append(Path(prefix) / "share" / PACKAGE / "config")
    here = Path(__file__).resolve()
    # <prefix>/lib/pythonX.Y/site-packages/tendon_arm_ros/model/params.py -> <prefix>/share
    if len(here.parents) > 5:
        candidates.append(here.parents[5] / "share" / PACKAGE / "config")
    candidates.append(Path(sys.prefix) / "share" / PACKAGE / "config")
    candidates.append(here.parents[2] / "config")  # source tree / editable install
    for c in candidates:
        if (c / "arm.yaml").is_file():
            return c
    raise ArmParamsError(
        "cannot find the package's config/arm.yaml; looked in: "
        + ", ".join(str(c) for c in candidates)
    )


def default_arm_path() -> Path:
    return config_dir() / "arm.yaml"


def load_arm(path: str | os.PathLike[str] | None = None) -> ArmParams:
    """Load an arm file (default: the package's ``config/arm.yaml``, Table I)."""
    p = Path(path) if path else default_arm_path()
    try:
        text = p.read_text()
    except OSError as exc:
        raise ArmParamsError(f"{p}: cannot read arm file: {exc.strerror or exc}") from exc
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or str(exc)
        raise ArmParamsError(f"{p}: broken YAML{at}: {problem}") from exc
    return params_from_dict(data, source=str(p))


def default_arm() -> ArmParams:
    return load_arm(None)
