"""The optional ``physics:`` block of an arm file: every effect the Cosserat
simulator can add to the arm, each off by default.

The block speaks the one effect vocabulary of :mod:`tendon_arm_ros.model.effects`
(the same names, keys, meanings and parser as the doctor's ``effects:`` block): every
effect whose definition says ``simulated``; plus ``constitutive`` and ``solver`` for
the rod itself.  Each effect writes its numbers into the arm's physical quantities
(:class:`~tendon_arm_ros.model.effects.Terms`), which the rod (:mod:`.rod`) reads.  The
older keys (``tip_wrench``, ``load_cell``, ``ei_profile``, ``tendon_radius_error``,
top-level ``helix_rate``, a list for ``plane_offset``, ``torsion.enabled``) still load,
with a DeprecationWarning.

Every error names the key and the offending value (and the file, when the block
came from one).  ``PhysicsParams()`` is the plain rod: no gravity, no loads, no
routing errors, rigid torsion, uniform stiffness, no friction, ideal load cells.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from functools import partial
from typing import Any

import numpy as np

from ..model.effects import TORSION_RATIO, Terms, effect, effect_names, terms_of
from ..model.effects.load_cell_bias import Offset
from ..model.effects.load_cell_gain import Gain
from ..model.params import (
    TENDONS_PER_SECTION,
    ArmParams,
    ArmParamsError,
    check_keys,
    checked_number,
)

MOMENT_LAWS = ("compressed", "textbook")
AXIAL_READINGS = ("3K", "K")
DEFAULT_SHEAR_STIFFNESS = 1.0e6  # N, GA (cosserat_golden.json conventions)
DEFAULT_TORSION_RATIO = TORSION_RATIO  # GJ = EI / 1.3 when torsion is on


def simulated_effects() -> tuple[str, ...]:
    """The registered effects the rod simulates."""
    return tuple(n for n in effect_names() if effect(n).simulated)


SIMULATED_EFFECTS = simulated_effects()  # the built-in ones
# old key -> what to write instead (they still load, with a DeprecationWarning)
LEGACY_KEYS = {
    "tip_wrench": "tip_load: {force, moment}",
    "load_cell": "load_cell_bias: {bias} and load_cell_gain: {gain}",
    "ei_profile": "nonconstant_curvature: {ei_gradient} (and stiffness: {scale})",
    "tendon_radius_error": "routing_radius: {scale}",
    "helix_rate": "torsion: {helix_rate}",
}
_ROD_KEYS = {"constitutive", "solver"}
_WRENCH_KEYS = {"force", "moment"}
_LOAD_CELL_KEYS = {"bias", "gain"}
_CONSTITUTIVE_KEYS = {"moment_law", "axial_reading", "shear_stiffness"}
_SOLVER_KEYS = {"steps_per_section", "tolerance", "max_iterations"}


class PhysicsParamsError(ArmParamsError):
    """A ``physics:`` block is invalid; the message names the key and the value."""


_number = partial(checked_number, error=PhysicsParamsError)
_check_keys = partial(check_keys, error=PhysicsParamsError)


@dataclass(frozen=True)
class SolverOptions:
    """Discretisation and stopping rule of the shooting solver."""

    steps_per_section: int = 20  # integration steps (= output stations) per section, >= 20
    tolerance: float = 1e-6  # m: estimated position error of the returned shape
    max_iterations: int = 25  # Newton iterations per (continuation) solve


@dataclass(frozen=True, eq=False)
class PhysicsParams:
    """Effects of the higher-fidelity simulator and the rod's own options.  ``terms``
    holds the arm's physical quantities the effects set (docs/physics.md); the
    attributes below read them.  Compared by identity (it holds arrays); compare
    ``to_dict()`` for content."""

    n_sections: int = 3
    terms: Terms | None = None  # None: the plain rod
    #: the block entries the terms came from (canonical keys), for ``to_dict``
    entries: Mapping[str, Any] = field(default_factory=dict)
    tendon_radius_error: np.ndarray | None = None  # (n, 3) m, added to tendon_radii (old key)
    ei_profile: np.ndarray | None = None  # (n, 2) EI multiplier at start / end (old key)
    moment_law: str = "compressed"
    axial_reading: str = "3K"
    shear_stiffness: float = DEFAULT_SHEAR_STIFFNESS
    solver: SolverOptions = field(default_factory=SolverOptions)

    def __post_init__(self) -> None:
        if self.terms is None:
            object.__setattr__(self, "terms", Terms(n=self.n_sections))

    # -- the quantities ---------------------------------------------------------------
    def __getattr__(self, name: str) -> Any:
        # gravity, linear_density, tip_force, friction, helix_rate, torsion, ...: the terms'
        if name != "terms" and "terms" in self.__dict__ and hasattr(self.__dict__["terms"], name):
            return getattr(self.__dict__["terms"], name)
        raise AttributeError(name)

    @property
    def has_gravity(self) -> bool:
        return self.terms.weight

    @property
    def has_external_force(self) -> bool:
        """Distributed or point forces: the internal moment then depends on the shape."""
        return self.has_gravity or bool(np.any(self.terms.tip_force))

    @property
    def has_helix(self) -> bool:
        return bool(np.any(self.terms.helix_rate))

    def ei_multipliers(self) -> np.ndarray:
        """(n, 2) EI multiplier at the start and the end of every section: the taper
        ``1 +- g/2`` times the stiffness scale (or the deprecated ``ei_profile``)."""
        if self.ei_profile is not None:
            return self.ei_profile
        g = self.terms.ei_gradient
        prof = np.stack([1.0 + g / 2, 1.0 - g / 2], axis=1)
        return prof * self.terms.stiffness_scale[:, None]

    # -- construction -----------------------------------------------------------------
    @classmethod
    def from_arm(cls, arm: ArmParams) -> PhysicsParams:
        return cls.from_dict(arm.physics, source=f"{arm.source}: physics",
                             n_sections=arm.n_sections)

    @classmethod
    def from_dict(cls, block: Mapping[str, Any] | None, source: str = "physics",
                  n_sections: int = 3) -> PhysicsParams:
        """Parse and validate a ``physics:`` block (``None`` or ``{}`` is the plain rod)."""
        n = int(n_sections)
        if block is None:
            return cls(n_sections=n)
        if not isinstance(block, Mapping):
            raise PhysicsParamsError(f"{source}: must be a mapping, got {block!r}")
        known = set(effect_names())
        for name in block:
            if name in known and not effect(name).simulated:
                e = effect(name)
                raise PhysicsParamsError(f"{source}.{name}: {e.not_simulated}; {name} is an "
                                         "effect of the constant-curvature model only")
        _check_keys(block, set(simulated_effects()) | set(LEGACY_KEYS) | _ROD_KEYS, source)
        for key, instead in LEGACY_KEYS.items():
            if key in block:
                _deprecated(f"{source}.{key}", instead)

        canonical: dict[str, Any] = {}
        legacy_torsion: bool | None = None
        for name in simulated_effects():
            body = block.get(name)
            if body is None:
                continue
            if name == "plane_offset" and not isinstance(body, Mapping):
                _deprecated(f"{source}.plane_offset (a list)", "plane_offset: {offset: [...]}")
                body = {"offset": _vector(body, n, f"{source}.plane_offset").tolist()}
            if name == "torsion" and isinstance(body, Mapping) and "enabled" in body:
                _deprecated(f"{source}.torsion.enabled", "a torsion: block (present = on)")
                legacy_torsion = body["enabled"]
                if not isinstance(legacy_torsion, bool):
                    raise PhysicsParamsError(f"{source}.torsion.enabled: expected true or "
                                             f"false, got {legacy_torsion!r}")
                body = {k: v for k, v in body.items() if k != "enabled"}
            canonical[name] = body
        try:
            terms = terms_of(canonical, n, source)
        except PhysicsParamsError:
            raise
        except ArmParamsError as exc:
            raise PhysicsParamsError(str(exc)) from None
        if terms.friction_direction != "tension":
            raise PhysicsParamsError(
                f"{source}.friction.direction: the simulator reads each tendon's direction "
                f"from its tension history ('tension'), got {terms.friction_direction!r}")
        kw: dict[str, Any] = {"n_sections": n}
        entries = {name: _given(effect(name).body(effect(name).parse(body, n, f"{source}.{name}")),
                                body) for name, body in canonical.items()}

        tw = _sub(block, "tip_wrench", _WRENCH_KEYS, source)
        if tw is not None:
            if "force" in tw:
                terms.tip_force = _vector(tw["force"], 3, f"{source}.tip_wrench.force")
            if "moment" in tw:
                terms.tip_moment = _vector(tw["moment"], 3, f"{source}.tip_wrench.moment")
            entries["tip_load"] = {"force": _list(terms.tip_force),
                                   "moment": _list(terms.tip_moment)}
        if block.get("tendon_radius_error") is not None:
            kw["tendon_radius_error"] = _matrix(block["tendon_radius_error"], n,
                                                TENDONS_PER_SECTION,
                                                f"{source}.tendon_radius_error")
        if block.get("helix_rate") is not None:
            top = _vector(block["helix_rate"], n, f"{source}.helix_rate")
            if "helix_rate" not in (canonical.get("torsion") or {}):
                terms.helix_rate = top
            entries["torsion"] = {**entries.get("torsion", {}),
                                  "helix_rate": _list(terms.helix_rate)}
        if legacy_torsion is not None:
            terms.torsion = legacy_torsion
        if "torsion" in entries and not terms.torsion:  # helical routing, rigid torsion
            entries["torsion"] = {**entries["torsion"], "enabled": False}
        if block.get("ei_profile") is not None:
            if "nonconstant_curvature" in canonical or "stiffness" in canonical:
                raise PhysicsParamsError(
                    f"{source}.ei_profile: give either ei_profile (deprecated) or "
                    "nonconstant_curvature/stiffness, not both")
            kw["ei_profile"] = _matrix(block["ei_profile"], n, 2, f"{source}.ei_profile",
                                       positive=True)
        lc = _sub(block, "load_cell", _LOAD_CELL_KEYS, source)
        if lc is not None:
            readings = list(terms.readings)
            if lc.get("bias") is not None:
                bias = _vector(lc["bias"], TENDONS_PER_SECTION * n, f"{source}.load_cell.bias")
                readings = [Offset(bias)] + [r for r in readings if not isinstance(r, Offset)]
                entries["load_cell_bias"] = {"bias": _list(bias)}
            if lc.get("gain") is not None:
                gain = _vector(lc["gain"], TENDONS_PER_SECTION * n, f"{source}.load_cell.gain",
                               positive=True)
                readings = [r for r in readings if not isinstance(r, Gain)] + [Gain(gain)]
                entries["load_cell_gain"] = {"gain": _list(gain)}
            terms.readings = readings

        con = _sub(block, "constitutive", _CONSTITUTIVE_KEYS, source)
        if con is not None:
            law = con.get("moment_law", "compressed")
            if law not in MOMENT_LAWS:
                raise PhysicsParamsError(f"{source}.constitutive.moment_law: must be one of "
                                         f"{', '.join(MOMENT_LAWS)}, got {law!r}")
            axial = str(con.get("axial_reading", "3K"))
            if axial not in AXIAL_READINGS:
                raise PhysicsParamsError(f"{source}.constitutive.axial_reading: must be one of "
                                         f"{', '.join(AXIAL_READINGS)}, got {axial!r}")
            kw["moment_law"], kw["axial_reading"] = law, axial
            if con.get("shear_stiffness") is not None:
                kw["shear_stiffness"] = _number(con["shear_stiffness"],
                                                f"{source}.constitutive.shear_stiffness",
                                                positive=True)

        so = _sub(block, "solver", _SOLVER_KEYS, source)
        if so is not None:
            opts: dict[str, Any] = {}
            if "steps_per_section" in so:
                steps = _number(so["steps_per_section"], f"{source}.solver.steps_per_section")
                if steps != int(steps) or steps < 20:
                    raise PhysicsParamsError(f"{source}.solver.steps_per_section: must be a "
                                             f"whole number >= 20, got {so['steps_per_section']!r}")
                opts["steps_per_section"] = int(steps)
            if "tolerance" in so:
                opts["tolerance"] = _number(so["tolerance"], f"{source}.solver.tolerance",
                                            positive=True)
            if "max_iterations" in so:
                it = _number(so["max_iterations"], f"{source}.solver.max_iterations",
                             positive=True)
                if it != int(it):
                    raise PhysicsParamsError(f"{source}.solver.max_iterations: must be a whole "
                                             f"number, got {so['max_iterations']!r}")
                opts["max_iterations"] = int(it)
            kw["solver"] = SolverOptions(**opts)
        return cls(terms=terms, entries=entries, **kw)

    def replace(self, **changes: Any) -> PhysicsParams:
        return replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """The ``physics:`` block that parses back to this object (only what is set)."""
        out: dict[str, Any] = {k: dict(v) for k, v in self.entries.items()}
        for key in ("tendon_radius_error", "ei_profile"):  # deprecated forms, kept exact
            val = getattr(self, key)
            if val is not None:
                out[key] = _list(val)
        if (self.moment_law, self.axial_reading, self.shear_stiffness) != (
                "compressed", "3K", DEFAULT_SHEAR_STIFFNESS):
            out["constitutive"] = {"moment_law": self.moment_law,
                                   "axial_reading": self.axial_reading,
                                   "shear_stiffness": float(self.shear_stiffness)}
        if self.solver != SolverOptions():
            out["solver"] = {"steps_per_section": self.solver.steps_per_section,
                             "tolerance": self.solver.tolerance,
                             "max_iterations": self.solver.max_iterations}
        return out


def _given(entry: dict[str, Any], body: Mapping[str, Any] | None) -> dict[str, Any]:
    """The canonical entry with only the keys the block gave (defaults stay implicit)."""
    return {k: v for k, v in entry.items() if k in (body or {})}


def _deprecated(where: str, instead: str) -> None:
    warnings.warn(f"{where} is deprecated; write {instead} (docs/physics.md)",
                  DeprecationWarning, stacklevel=4)


def _list(a: Any) -> Any:
    arr = np.asarray(a)
    return arr.tolist()


def _sub(block: Mapping[str, Any], key: str, allowed: set[str],
         source: str) -> Mapping[str, Any] | None:
    val = block.get(key)
    if val is None:
        return None
    if not isinstance(val, Mapping):
        raise PhysicsParamsError(f"{source}.{key}: must be a mapping, got {val!r}")
    _check_keys(val, allowed, f"{source}.{key}")
    return val


def _vector(value: Any, size: int, where: str, **checks: bool) -> np.ndarray:
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if not isinstance(value, list | tuple):
        raise PhysicsParamsError(f"{where}: expected a list of {size} numbers, got {value!r}")
    if len(value) != size:
        raise PhysicsParamsError(
            f"{where}: expected {size} values, got {len(value)}: {list(value)!r}")
    return np.array([_number(v, f"{where}[{k}]", **checks) for k, v in enumerate(value)])


def _matrix(value: Any, rows: int, cols: int, where: str, **checks: bool) -> np.ndarray:
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if not isinstance(value, list | tuple) or len(value) != rows:
        raise PhysicsParamsError(
            f"{where}: expected {rows} rows (one per section) of {cols} numbers, got {value!r}")
    return np.array([_vector(row, cols, f"{where}[{i}]", **checks)
                     for i, row in enumerate(value)])
