"""One vocabulary for the physics an arm file can add: each effect is one specification.

The same effect names, keys and parameter meanings are used by

* the arm file's ``effects:`` block, evaluated by the doctor's augmented model
  (:class:`tendon_arm_ros.model.augmented.AugmentedModel`), and
* the arm file's ``physics:`` block, evaluated by the Cosserat-rod simulator
  (:mod:`tendon_arm_ros.physics`), for every effect the rod implements
  (``simulated``).

Each :class:`EffectSpec` names its keys (with unit and meaning) and parses a block
entry into plain numbers (:meth:`EffectSpec.parse`); both evaluators call the same
parser, so a block means the same physics in both (docs/doctor.md, docs/physics.md).
The fit metadata of each effect (parameters, bounds, plausible ranges, signature)
lives next to the doctor, in ``diagnosis/effects.py``, keyed by the same names.

Shared conventions: gravity defaults to ``(0, 0, -STANDARD_GRAVITY)``; torsional
stiffness ``GJ = EI / TORSION_RATIO`` when not given; the EI taper of
``nonconstant_curvature`` is ``EI(u) = B (1 + g (1/2 - u))`` along the section
(multipliers ``1 + g/2`` at its start and ``1 - g/2`` at its end); routing and
stiffness errors are scale factors per section; load cells report
``gain * true + bias``.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from .params import TENDONS_PER_SECTION, ArmParamsError, checked_number

STANDARD_GRAVITY = 9.80665  # m/s^2
TORSION_RATIO = 1.3  # GJ = EI / (1 + Poisson 0.3) when no torsional stiffness is given
FRICTION_DIRECTIONS = ("tension", "length")


@dataclass(frozen=True)
class Key:
    """One key of an effect's block: its length ('n' per section, 'nt' per tendon, or a
    number), unit and meaning (docs and error messages)."""

    name: str
    length: str | int
    unit: str
    meaning: str


@dataclass(frozen=True)
class EffectSpec:
    """An effect: its name, keys, parser and whether the Cosserat simulator has it."""

    name: str
    keys: tuple[Key, ...]
    parser: Callable[[Callable[..., np.ndarray], Mapping[str, Any], int, str], dict[str, Any]]
    simulated: bool = True
    summary: str = ""

    @property
    def key_names(self) -> set[str]:
        return {k.name for k in self.keys}

    def parse(self, body: Mapping[str, Any] | None, n_sections: int,
              where: str) -> dict[str, Any]:
        """Validate one block entry (``where`` names it in errors) and return its numbers
        under the key names (defaults filled in)."""
        if body is None:
            body = {}
        if not isinstance(body, Mapping):
            raise ArmParamsError(f"{where}: must be a mapping, got {body!r}")
        unknown = sorted(str(k) for k in set(body) - self.key_names)
        if unknown:
            raise ArmParamsError(f"{where}: unknown key {unknown[0]!r} "
                                 f"(allowed: {', '.join(sorted(self.key_names))})")
        n = int(n_sections)
        sizes = {"n": n, "nt": TENDONS_PER_SECTION * n}

        def get(key: str, default: Any = None, **checks: Any) -> np.ndarray:
            spec = next(k for k in self.keys if k.name == key)
            length = sizes.get(spec.length, spec.length)
            if key not in body:
                if default is None:
                    raise ArmParamsError(f"{where}: missing key {key!r}")
                return np.asarray(default, dtype=float)
            return as_vector(body[key], int(length), f"{where}.{key}", **checks)

        return self.parser(get, body, n, where)


def as_vector(value: Any, length: int, where: str, *, positive: bool = False,
              nonnegative: bool = False, scalar_ok: bool = True) -> np.ndarray:
    """``length`` finite numbers (a scalar is repeated when ``scalar_ok``); errors name
    ``where``, the index and the value."""
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if isinstance(value, int | float | np.number | str) and not isinstance(value, bool) \
            and (scalar_ok or length == 1):
        value = [value] * length
    if not isinstance(value, list | tuple):
        raise ArmParamsError(f"{where}: expected a list of {length} numbers, got {value!r}")
    if len(value) != length:
        raise ArmParamsError(f"{where}: expected {length} values, got {len(value)}: "
                             f"{list(value)!r}")
    out = np.empty(length)
    for k, v in enumerate(value):
        at = where if length == 1 else f"{where}[{k}]"
        out[k] = checked_number(v, at, positive=positive, nonnegative=nonnegative)
    return out


# ---------------------------------------------------------------------- parsers
def _gravity(get, body, n, where):
    out = {"vector": get("vector", [0.0, 0.0, -STANDARD_GRAVITY], scalar_ok=False),
           "linear_density": get("linear_density", np.zeros(n), nonnegative=True),
           "spacer_mass": get("spacer_mass", np.zeros(n), nonnegative=True)}
    sp = get("spacers_per_section", np.zeros(n), nonnegative=True)
    for i, c in enumerate(sp):
        if c != round(c):
            raise ArmParamsError(f"{where}.spacers_per_section[{i}]: must be a whole number, "
                                 f"got {float(c)!r}")
    if np.any((out["spacer_mass"] > 0) & (sp == 0)):
        raise ArmParamsError(f"{where}.spacers_per_section: required (> 0) where spacer_mass "
                             "is given")
    out["spacers_per_section"] = sp.astype(int)
    return out


def _tip_load(get, body, n, where):
    return {"force": get("force", np.zeros(3), scalar_ok=False),
            "moment": get("moment", np.zeros(3), scalar_ok=False)}


def _friction(get, body, n, where):
    direction = body.get("direction", "tension")
    if direction not in FRICTION_DIRECTIONS:
        raise ArmParamsError(f"{where}.direction: must be 'tension' or 'length', "
                             f"got {direction!r}")
    dead_band = float(get("dead_band", np.zeros(1), nonnegative=True)[0])
    return {"coefficient": float(get("coefficient", None, nonnegative=True)[0]),
            "direction": direction, "dead_band": dead_band}


def _torsion(get, body, n, where):
    return {"helix_rate": get("helix_rate", np.zeros(n)),
            "torsional_stiffness": get("torsional_stiffness", positive=True)
            if "torsional_stiffness" in body else None}


def _ei_gradient(get, body, n, where):
    g = get("ei_gradient")
    if np.any(np.abs(g) >= 2.0):
        raise ArmParamsError(f"{where}.ei_gradient: |g| must be < 2 (EI stays > 0), "
                             f"got {g.tolist()}")
    return {"ei_gradient": g}


def _one(key: str, **checks: Any) -> Callable[..., dict[str, Any]]:
    def parse(get, body, n, where):
        return {key: get(key, **checks)}
    return parse


def _scalar(key: str) -> Callable[..., dict[str, Any]]:
    def parse(get, body, n, where):
        return {key: float(get(key)[0])}
    return parse


SPECS: dict[str, EffectSpec] = {s.name: s for s in (
    EffectSpec("gravity", (
        Key("vector", 3, "m/s^2", "gravity in tendon_arm_base (default: hanging, -z)"),
        Key("linear_density", "n", "kg/m", "mass per metre of undeformed backbone"),
        Key("spacer_mass", "n", "kg", "mass of each spacer disc"),
        Key("spacers_per_section", "n", "1", "spacers at fractions k/n, k = 1..n")),
        _gravity, summary="self-weight of backbone and spacers"),
    EffectSpec("tip_load", (
        Key("force", 3, "N", "constant force at the tip, base frame"),
        Key("moment", 3, "N m", "constant moment at the tip, base frame")),
        _tip_load, summary="a constant wrench at the tip"),
    EffectSpec("friction", (
        Key("coefficient", 1, "1", "capstan coefficient mu between tendons and spacers"),
        Key("direction", 1, "-", "'tension': a tendon whose tension rises is pulled in; "
                                 "'length': whose path shortens"),
        Key("dead_band", 1, "N or m", "a change of the direction signal up to this keeps "
                                      "the direction (the tendon sticks; above the load "
                                      "cells' noise); default 0")),
        _friction, summary="capstan friction, direction from the history"),
    EffectSpec("torsion", (
        Key("helix_rate", "n", "rad/m", "tendon pattern wound as a helix, right-handed"),
        Key("torsional_stiffness", "n", "N m^2", "GJ per section (default EI / 1.3)")),
        _torsion, summary="helical routing with finite torsional stiffness"),
    EffectSpec("plane_offset", (
        Key("offset", "n", "rad", "rotation of each section's tendon pattern (like beta)"),),
        _one("offset"), summary="tendon pattern rotated per section"),
    EffectSpec("nonconstant_curvature", (
        Key("ei_gradient", "n", "1", "EI(u) = B (1 + g (1/2 - u)) along the section"),),
        _ei_gradient, summary="EI tapering linearly along each section"),
    EffectSpec("stiffness", (
        Key("scale", "n", "1", "bending stiffness B of each section scaled"),),
        _one("scale", positive=True), summary="B scaled per section"),
    EffectSpec("load_cell_bias", (
        Key("bias", "nt", "N", "reported = gain * true + bias, per channel"),),
        _one("bias"), summary="offset of every load cell"),
    EffectSpec("load_cell_gain", (
        Key("gain", "nt", "1", "reported = gain * true + bias, per channel"),),
        _one("gain", positive=True), summary="scale error of every load cell"),
    EffectSpec("routing_radius", (
        Key("scale", "n", "1", "radius of a section's tendons scaled"),),
        _one("scale", positive=True), summary="tendon radius scaled per section"),
    EffectSpec("coupling", (
        Key("exponent", 1, "1", "0 the paper's eq. (12), 1 the consistent (rod) rule"),),
        _scalar("exponent"), simulated=False,
        summary="the constant-curvature model's coupling rule (the rod has none to change)"),
    EffectSpec("axial_compliance", (
        Key("scale", "n", "1", "axial stiffness K of each section scaled (eq. (6))"),),
        _one("scale", positive=True), summary="K scaled per section"),
    EffectSpec("backlash", (
        Key("width", "nt", "N", "dead band (play) on each tendon's tension"),),
        _one("width", nonnegative=True), summary="a dead band on every tension"),
)}

EFFECT_NAMES = tuple(SPECS)


def spec(name: str, where: str = "effects") -> EffectSpec:
    try:
        return SPECS[name]
    except KeyError:
        raise ArmParamsError(f"{where}.{name}: unknown effect "
                             f"(known: {', '.join(EFFECT_NAMES)})") from None
