"""Reading an arm file: YAML -> validated :class:`~tendon_arm_ros.model.params.ArmParams`.

The file is plain YAML with an ``arm`` block (sections, base first), an optional
``limits`` block and the optional ``physics``, ``effects``, ``actuation`` and
``measurement`` blocks (docs/design.md section 3; each block's schema is documented with
its parser).  The ``actuation`` and ``measurement`` blocks are parsed here, when the file
is read, so a broken one fails at load time naming its key.  Without a path the
package's own ``config/arm.yaml`` (Table I) is read.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from .displacement import parse_actuation
from .measurement import parse_measurement
from .params import (
    TENDONS_PER_SECTION,
    ArmParams,
    ArmParamsError,
    Limits,
    check_keys,
    checked_number,
    validate_arrays,
)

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
    validate_arrays(params)
    _validate_blocks(params)
    return params


def _validate_blocks(p: ArmParams) -> None:
    """Parse the ``actuation`` and ``measurement`` blocks once, so a broken one fails
    when the file is loaded (naming the key), not at the first evaluation."""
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
    # <prefix>/lib/pythonX.Y/site-packages/tendon_arm_ros/model/arm_file.py -> <prefix>/share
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
