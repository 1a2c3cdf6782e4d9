"""The optional ``physics:`` block of an arm file: every effect the Cosserat
simulator can add to the arm, each off by default.

The block speaks the one effect vocabulary of :mod:`tendon_arm_ros.model.effect_specs`
(the same names, keys, meanings and parser as the doctor's ``effects:`` block):
``gravity``, ``tip_load``, ``friction``, ``torsion``, ``plane_offset``,
``nonconstant_curvature``, ``stiffness``, ``load_cell_bias``, ``load_cell_gain``,
``routing_radius``, ``axial_compliance``, ``backlash``; plus ``constitutive`` and
``solver`` for the rod itself.  The older keys (``tip_wrench``, ``load_cell``,
``ei_profile``, ``tendon_radius_error``, top-level ``helix_rate``, a list for
``plane_offset``, ``torsion.enabled``) still load, with a DeprecationWarning.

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

from ..model.effect_specs import SPECS, TORSION_RATIO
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

SIMULATED_EFFECTS = tuple(name for name, sp in SPECS.items() if sp.simulated)
# old key -> what to write instead (they still load, with a DeprecationWarning)
LEGACY_KEYS = {
    "tip_wrench": "tip_load: {force, moment}",
    "load_cell": "load_cell_bias: {bias} and load_cell_gain: {gain}",
    "ei_profile": "nonconstant_curvature: {ei_gradient} (and stiffness: {scale})",
    "tendon_radius_error": "routing_radius: {scale}",
    "helix_rate": "torsion: {helix_rate}",
}
_TOP_KEYS = set(SIMULATED_EFFECTS) | set(LEGACY_KEYS) | {"constitutive", "solver"}
_WRENCH_KEYS = {"force", "moment"}
_TORSION_KEYS = {"enabled", "helix_rate", "torsional_stiffness"}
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
    """Effects of the higher-fidelity simulator.  Arrays are per section (base
    first) or per tendon (``tendon_1_1 … tendon_n_3`` order).  See docs/physics.md.
    Compared by identity (it holds arrays); compare ``to_dict()`` for content."""

    n_sections: int = 3
    gravity: np.ndarray = field(default_factory=lambda: np.zeros(3))  # m/s^2, base frame
    linear_density: np.ndarray | None = None  # (n,) kg/m of undeformed length
    spacer_mass: np.ndarray | None = None  # (n,) kg per spacer
    spacers_per_section: np.ndarray | None = None  # (n,) spacers at fractions k/n, k = 1..n
    tip_force: np.ndarray = field(default_factory=lambda: np.zeros(3))  # N, base frame
    tip_moment: np.ndarray = field(default_factory=lambda: np.zeros(3))  # N m, base frame
    plane_offset: np.ndarray | None = None  # (n,) rad, rotation of each section's tendons
    tendon_radius_error: np.ndarray | None = None  # (n, 3) m, added to tendon_radii
    helix_rate: np.ndarray | None = None  # (n,) rad/m of undeformed length
    torsion: bool = False  # finite GJ (else torsion is rigid)
    torsional_stiffness: np.ndarray | None = None  # (n,) N m^2; None -> EI / 1.3
    ei_profile: np.ndarray | None = None  # (n, 2) EI multiplier at start / end (deprecated)
    ei_gradient: np.ndarray | None = None  # (n,): EI(u) = B (1 + g (1/2 - u))
    stiffness_scale: np.ndarray | None = None  # (n,) multiplies B
    radius_scale: np.ndarray | None = None  # (n,) multiplies each section's tendon radius
    axial_scale: np.ndarray | None = None  # (n,) multiplies K
    backlash: np.ndarray | None = None  # (3n,) N, dead band on the felt tensions (sequences)
    friction: float = 0.0  # capstan coefficient mu
    friction_dead_band: float = 0.0  # N: a smaller tension change keeps the direction
    load_cell_bias: np.ndarray | None = None  # (3n,) N
    load_cell_gain: np.ndarray | None = None  # (3n,)
    moment_law: str = "compressed"
    axial_reading: str = "3K"
    shear_stiffness: float = DEFAULT_SHEAR_STIFFNESS
    solver: SolverOptions = field(default_factory=SolverOptions)

    # -- derived switches -------------------------------------------------------------
    @property
    def has_gravity(self) -> bool:
        if not np.any(self.gravity):
            return False
        rho = self.linear_density
        sm = self.spacer_mass
        return bool((rho is not None and np.any(rho)) or (sm is not None and np.any(sm)))

    @property
    def has_external_force(self) -> bool:
        """Distributed or point forces: the internal moment then depends on the shape."""
        return self.has_gravity or bool(np.any(self.tip_force))

    @property
    def has_helix(self) -> bool:
        return self.helix_rate is not None and bool(np.any(self.helix_rate))

    def ei_multipliers(self) -> np.ndarray:
        """(n, 2) EI multiplier at the start and the end of every section: the taper
        ``1 +- g/2`` times the stiffness scale (or the deprecated ``ei_profile``)."""
        if self.ei_profile is not None:
            return self.ei_profile
        n = self.n_sections
        if self.ei_gradient is None and self.stiffness_scale is None:
            return np.ones((n, 2))
        g = self.ei_gradient if self.ei_gradient is not None else np.zeros(n)
        prof = np.stack([1.0 + g / 2, 1.0 - g / 2], axis=1)
        return prof if self.stiffness_scale is None else prof * self.stiffness_scale[:, None]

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
        if "coupling" in block:
            raise PhysicsParamsError(
                f"{source}.coupling: the rod has no coupling rule to change (it is the "
                "consistent rule); coupling is an effect of the constant-curvature model only")
        _check_keys(block, _TOP_KEYS, source)
        kw: dict[str, Any] = {"n_sections": n}

        for key, instead in LEGACY_KEYS.items():
            if key in block:
                _deprecated(f"{source}.{key}", instead)

        def canonical(name: str) -> dict[str, Any] | None:
            if block.get(name) is None:
                return None
            try:
                return SPECS[name].parse(block[name], n, f"{source}.{name}")
            except PhysicsParamsError:
                raise
            except ArmParamsError as exc:
                raise PhysicsParamsError(str(exc)) from None

        g = canonical("gravity")
        if g is not None:
            kw["gravity"] = g["vector"]
            if "linear_density" in block["gravity"]:
                kw["linear_density"] = g["linear_density"]
            if "spacer_mass" in block["gravity"]:
                kw["spacer_mass"] = g["spacer_mass"]
            if "spacers_per_section" in block["gravity"]:
                kw["spacers_per_section"] = g["spacers_per_section"]

        tl = canonical("tip_load")
        if tl is not None:
            kw["tip_force"], kw["tip_moment"] = tl["force"], tl["moment"]
        tw = _sub(block, "tip_wrench", _WRENCH_KEYS, source)
        if tw is not None:
            if "force" in tw:
                kw["tip_force"] = _vector(tw["force"], 3, f"{source}.tip_wrench.force")
            if "moment" in tw:
                kw["tip_moment"] = _vector(tw["moment"], 3, f"{source}.tip_wrench.moment")

        po = block.get("plane_offset")
        if isinstance(po, Mapping):
            kw["plane_offset"] = canonical("plane_offset")["offset"]
        elif po is not None:
            _deprecated(f"{source}.plane_offset (a list)", "plane_offset: {offset: [...]}")
            kw["plane_offset"] = _vector(po, n, f"{source}.plane_offset")
        if block.get("tendon_radius_error") is not None:
            kw["tendon_radius_error"] = _matrix(block["tendon_radius_error"], n,
                                                TENDONS_PER_SECTION,
                                                f"{source}.tendon_radius_error")
        rr = canonical("routing_radius")
        if rr is not None:
            kw["radius_scale"] = rr["scale"]
        if block.get("helix_rate") is not None:
            kw["helix_rate"] = _vector(block["helix_rate"], n, f"{source}.helix_rate")

        tor = _sub(block, "torsion", _TORSION_KEYS, source)
        if tor is not None:
            enabled = tor.get("enabled", True)
            if "enabled" in tor:
                _deprecated(f"{source}.torsion.enabled", "a torsion: block (present = on)")
            if not isinstance(enabled, bool):
                raise PhysicsParamsError(
                    f"{source}.torsion.enabled: expected true or false, got {enabled!r}")
            kw["torsion"] = enabled
            if tor.get("torsional_stiffness") is not None:
                kw["torsional_stiffness"] = _vector(tor["torsional_stiffness"], n,
                                                    f"{source}.torsion.torsional_stiffness",
                                                    positive=True)
            if tor.get("helix_rate") is not None:
                kw["helix_rate"] = _vector(tor["helix_rate"], n, f"{source}.torsion.helix_rate")

        if block.get("ei_profile") is not None:
            kw["ei_profile"] = _matrix(block["ei_profile"], n, 2, f"{source}.ei_profile",
                                       positive=True)
        nc = canonical("nonconstant_curvature")
        if nc is not None:
            kw["ei_gradient"] = nc["ei_gradient"]
        st = canonical("stiffness")
        if st is not None:
            kw["stiffness_scale"] = st["scale"]
        if kw.get("ei_profile") is not None and (nc is not None or st is not None):
            raise PhysicsParamsError(f"{source}.ei_profile: give either ei_profile (deprecated) "
                                     "or nonconstant_curvature/stiffness, not both")
        ax = canonical("axial_compliance")
        if ax is not None:
            kw["axial_scale"] = ax["scale"]
        bl = canonical("backlash")
        if bl is not None:
            kw["backlash"] = bl["width"]

        fr = canonical("friction")
        if fr is not None:
            if fr["direction"] != "tension":
                raise PhysicsParamsError(
                    f"{source}.friction.direction: the simulator reads each tendon's direction "
                    f"from its tension history ('tension'), got {fr['direction']!r}")
            kw["friction"] = fr["coefficient"]
            kw["friction_dead_band"] = fr["dead_band"]

        for name, attr in (("load_cell_bias", "bias"), ("load_cell_gain", "gain")):
            lc_new = canonical(name)
            if lc_new is not None:
                kw[name] = lc_new[attr]
        lc = _sub(block, "load_cell", _LOAD_CELL_KEYS, source)
        if lc is not None:
            if lc.get("bias") is not None:
                kw["load_cell_bias"] = _vector(lc["bias"], TENDONS_PER_SECTION * n,
                                               f"{source}.load_cell.bias")
            if lc.get("gain") is not None:
                kw["load_cell_gain"] = _vector(lc["gain"], TENDONS_PER_SECTION * n,
                                               f"{source}.load_cell.gain", positive=True)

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
        return cls(**kw)

    def replace(self, **changes: Any) -> PhysicsParams:
        return replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """The ``physics:`` block that parses back to this object (only what is set)."""
        out: dict[str, Any] = {}
        g: dict[str, Any] = {}
        if np.any(self.gravity):
            g["vector"] = _list(self.gravity)
        for key in ("linear_density", "spacer_mass", "spacers_per_section"):
            val = getattr(self, key)
            if val is not None:
                g[key] = _list(val)
        if g:
            out["gravity"] = g
        if np.any(self.tip_force) or np.any(self.tip_moment):
            out["tip_load"] = {"force": _list(self.tip_force), "moment": _list(self.tip_moment)}
        if self.friction:
            out["friction"] = {"coefficient": float(self.friction)}
            if self.friction_dead_band:
                out["friction"]["dead_band"] = float(self.friction_dead_band)
        if self.torsion or self.torsional_stiffness is not None or self.helix_rate is not None:
            tor: dict[str, Any] = {}
            if self.helix_rate is not None:
                tor["helix_rate"] = _list(self.helix_rate)
            if self.torsional_stiffness is not None:
                tor["torsional_stiffness"] = _list(self.torsional_stiffness)
            if not self.torsion:  # helical routing with rigid torsion: the old switch
                tor["enabled"] = False
            out["torsion"] = tor
        for key, name, attr in (("plane_offset", "plane_offset", "offset"),
                                ("ei_gradient", "nonconstant_curvature", "ei_gradient"),
                                ("stiffness_scale", "stiffness", "scale"),
                                ("load_cell_bias", "load_cell_bias", "bias"),
                                ("load_cell_gain", "load_cell_gain", "gain"),
                                ("radius_scale", "routing_radius", "scale"),
                                ("axial_scale", "axial_compliance", "scale"),
                                ("backlash", "backlash", "width")):
            val = getattr(self, key)
            if val is not None:
                out[name] = {attr: _list(val)}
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
