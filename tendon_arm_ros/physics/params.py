"""The optional ``physics:`` block of an arm file: every effect the Cosserat
simulator can add to the arm, each off by default.

Every error names the key and the offending value (and the file, when the block
came from one).  ``PhysicsParams()`` is the plain rod: no gravity, no loads, no
routing errors, rigid torsion, uniform stiffness, no friction, ideal load cells.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from ..model.params import TENDONS_PER_SECTION, ArmParams, ArmParamsError

MOMENT_LAWS = ("compressed", "textbook")
AXIAL_READINGS = ("3K", "K")
DEFAULT_SHEAR_STIFFNESS = 1.0e6  # N, GA (cosserat_golden.json conventions)
DEFAULT_TORSION_RATIO = 1.3  # GJ = EI / (1 + Poisson 0.3) when torsion is on

_TOP_KEYS = {"gravity", "tip_wrench", "plane_offset", "tendon_radius_error", "helix_rate",
             "torsion", "ei_profile", "friction", "load_cell", "constitutive", "solver"}
_GRAVITY_KEYS = {"vector", "linear_density", "spacer_mass", "spacers_per_section"}
_WRENCH_KEYS = {"force", "moment"}
_TORSION_KEYS = {"enabled", "torsional_stiffness"}
_FRICTION_KEYS = {"coefficient"}
_LOAD_CELL_KEYS = {"bias", "gain"}
_CONSTITUTIVE_KEYS = {"moment_law", "axial_reading", "shear_stiffness"}
_SOLVER_KEYS = {"steps_per_section", "tolerance", "max_iterations"}


class PhysicsParamsError(ArmParamsError):
    """A ``physics:`` block is invalid; the message names the key and the value."""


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
    ei_profile: np.ndarray | None = None  # (n, 2) EI multiplier at start / end of section
    friction: float = 0.0  # capstan coefficient mu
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
        _check_keys(block, _TOP_KEYS, source)
        kw: dict[str, Any] = {"n_sections": n}

        g = _sub(block, "gravity", _GRAVITY_KEYS, source)
        if g is not None:
            w = f"{source}.gravity"
            kw["gravity"] = _vector(g.get("vector", [0.0, 0.0, -9.81]), 3, f"{w}.vector")
            if "linear_density" in g:
                kw["linear_density"] = _vector(g["linear_density"], n, f"{w}.linear_density",
                                               nonnegative=True)
            if "spacer_mass" in g:
                kw["spacer_mass"] = _vector(g["spacer_mass"], n, f"{w}.spacer_mass",
                                            nonnegative=True)
            if "spacers_per_section" in g:
                counts = _vector(g["spacers_per_section"], n, f"{w}.spacers_per_section",
                                 nonnegative=True)
                for i, c in enumerate(counts):
                    if c != int(c):
                        raise PhysicsParamsError(f"{w}.spacers_per_section[{i}]: must be a "
                                                 f"whole number, got {float(c)!r}")
                kw["spacers_per_section"] = counts.astype(int)
            if kw.get("spacer_mass") is not None and np.any(kw["spacer_mass"]) and \
                    kw.get("spacers_per_section") is None:
                raise PhysicsParamsError(
                    f"{w}.spacers_per_section: required when spacer_mass is given")

        tw = _sub(block, "tip_wrench", _WRENCH_KEYS, source)
        if tw is not None:
            if "force" in tw:
                kw["tip_force"] = _vector(tw["force"], 3, f"{source}.tip_wrench.force")
            if "moment" in tw:
                kw["tip_moment"] = _vector(tw["moment"], 3, f"{source}.tip_wrench.moment")

        if block.get("plane_offset") is not None:
            kw["plane_offset"] = _vector(block["plane_offset"], n, f"{source}.plane_offset")
        if block.get("tendon_radius_error") is not None:
            kw["tendon_radius_error"] = _matrix(block["tendon_radius_error"], n,
                                                TENDONS_PER_SECTION,
                                                f"{source}.tendon_radius_error")
        if block.get("helix_rate") is not None:
            kw["helix_rate"] = _vector(block["helix_rate"], n, f"{source}.helix_rate")

        tor = _sub(block, "torsion", _TORSION_KEYS, source)
        if tor is not None:
            enabled = tor.get("enabled", True)
            if not isinstance(enabled, bool):
                raise PhysicsParamsError(
                    f"{source}.torsion.enabled: expected true or false, got {enabled!r}")
            kw["torsion"] = enabled
            if tor.get("torsional_stiffness") is not None:
                kw["torsional_stiffness"] = _vector(tor["torsional_stiffness"], n,
                                                    f"{source}.torsion.torsional_stiffness",
                                                    positive=True)

        if block.get("ei_profile") is not None:
            kw["ei_profile"] = _matrix(block["ei_profile"], n, 2, f"{source}.ei_profile",
                                       positive=True)

        fr = _sub(block, "friction", _FRICTION_KEYS, source)
        if fr is not None and fr.get("coefficient") is not None:
            kw["friction"] = _number(fr["coefficient"], f"{source}.friction.coefficient",
                                     nonnegative=True)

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
            out["tip_wrench"] = {"force": _list(self.tip_force),
                                 "moment": _list(self.tip_moment)}
        for key in ("plane_offset", "tendon_radius_error", "helix_rate", "ei_profile"):
            val = getattr(self, key)
            if val is not None:
                out[key] = _list(val)
        if self.torsion or self.torsional_stiffness is not None:
            out["torsion"] = {"enabled": self.torsion,
                              "torsional_stiffness": None if self.torsional_stiffness is None
                              else _list(self.torsional_stiffness)}
        if self.friction:
            out["friction"] = {"coefficient": float(self.friction)}
        lc = {}
        if self.load_cell_bias is not None:
            lc["bias"] = _list(self.load_cell_bias)
        if self.load_cell_gain is not None:
            lc["gain"] = _list(self.load_cell_gain)
        if lc:
            out["load_cell"] = lc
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


def _list(a: Any) -> Any:
    arr = np.asarray(a)
    return arr.tolist()


def _check_keys(block: Mapping[str, Any], allowed: set[str], where: str) -> None:
    unknown = sorted(str(k) for k in set(block) - allowed)
    if unknown:
        raise PhysicsParamsError(
            f"{where}: unknown key {unknown[0]!r} (allowed: {', '.join(sorted(allowed))})")


def _sub(block: Mapping[str, Any], key: str, allowed: set[str],
         source: str) -> Mapping[str, Any] | None:
    val = block.get(key)
    if val is None:
        return None
    if not isinstance(val, Mapping):
        raise PhysicsParamsError(f"{source}.{key}: must be a mapping, got {val!r}")
    _check_keys(val, allowed, f"{source}.{key}")
    return val


def _number(value: Any, where: str, *, positive: bool = False,
            nonnegative: bool = False) -> float:
    if isinstance(value, str):
        try:
            value = float(value)  # YAML 1.1 reads 1.0e6 as a string
        except ValueError:
            raise PhysicsParamsError(f"{where}: expected a number, got {value!r}") from None
    if isinstance(value, bool) or not isinstance(value, int | float | np.number):
        raise PhysicsParamsError(f"{where}: expected a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise PhysicsParamsError(f"{where}: must be finite, got {value!r}")
    if positive and v <= 0.0:
        raise PhysicsParamsError(f"{where}: must be > 0, got {value!r}")
    if nonnegative and v < 0.0:
        raise PhysicsParamsError(f"{where}: must be >= 0, got {value!r}")
    return v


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
