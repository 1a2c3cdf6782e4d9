"""The mismatch doctor's library of candidate effects, as data.

Every :class:`Effect` is a physical augmentation of the paper's model with a
few parameters: their names, units, starting values, hard bounds for the fit
and the range a real arm plausibly has; the residual signature it leaves when
the model omits it, in words; which of the paper's assumptions it breaks; how
its fitted parameters become an ``effects:`` block entry (which
:class:`tendon_arm_ros.model.augmented.AugmentedModel` evaluates); and, for
effects it can be confused with, the experiment that tells them apart.

The list is deliberately plain: adding an effect is adding an entry (and its
evaluation in ``model/augmented.py``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..model.augmented import EFFECT_NAMES, STANDARD_GRAVITY
from ..model.params import ArmParams, joint_names

Block = dict[str, Any]


@dataclass(frozen=True)
class Parameter:
    """One fitted number: hard ``bounds`` for the optimiser, ``plausible`` range
    for a real arm (a fit outside it is rejected), ``scale`` its typical size."""

    name: str
    unit: str
    initial: float
    bounds: tuple[float, float]
    plausible: tuple[float, float]
    scale: float
    prior_sd: float | None = None  # weak Gaussian prior around ``initial`` (unseen directions)


@dataclass(frozen=True)
class Effect:
    name: str
    summary: str
    signature: str
    assumption: str
    parameters: Callable[[ArmParams], list[Parameter]]
    to_block: Callable[[ArmParams, np.ndarray], Block]
    separates: dict[str, str] = field(default_factory=dict)
    history: bool = False  # needs the samples in time order (friction, backlash)
    headline: str = ""  # how a finding names its fitted size, e.g. "{linear_density_1:.3g} kg/m"

    def parameter_names(self, arm: ArmParams) -> list[str]:
        return [p.name for p in self.parameters(arm)]


def _per_section(arm: ArmParams, stem: str, unit: str, initial: float,
                 bounds: tuple[float, float], plausible: tuple[float, float],
                 scale: float, sections: Sequence[int] | None = None) -> list[Parameter]:
    secs = range(arm.n_sections) if sections is None else sections
    return [Parameter(f"{stem}_{i + 1}", unit, initial, bounds, plausible, scale) for i in secs]


def _per_tendon(arm: ArmParams, stem: str, unit: str, initial: float,
                bounds: tuple[float, float], plausible: tuple[float, float],
                scale: float, prior_sd: float | None = None) -> list[Parameter]:
    return [Parameter(f"{stem}_{name[len('tendon_'):]}", unit, initial, bounds, plausible, scale,
                      prior_sd) for name in joint_names(arm.n_sections)]


def gravity_vector(tilt_x: float, tilt_y: float) -> np.ndarray:
    """Gravity in the base frame from the tilt of the base: the direction
    ``(tilt_x, tilt_y, -1)`` normalised, times g (hanging arm: 0, 0)."""
    d = np.array([tilt_x, tilt_y, -1.0])
    return STANDARD_GRAVITY * d / np.linalg.norm(d)


def _gravity_params(arm: ArmParams) -> list[Parameter]:
    return [*_per_section(arm, "linear_density", "kg/m", 0.0, (0.0, 2.0), (0.0, 1.0), 0.05),
            Parameter("tilt_x", "1", 0.0, (-30.0, 30.0), (-30.0, 30.0), 0.3),
            Parameter("tilt_y", "1", 0.0, (-30.0, 30.0), (-30.0, 30.0), 0.3)]


def _gravity_block(arm: ArmParams, x: np.ndarray) -> Block:
    n = arm.n_sections
    return {"vector": gravity_vector(x[n], x[n + 1]).tolist(),
            "linear_density": [float(v) for v in x[:n]]}


def _axial_sections(arm: ArmParams) -> list[int]:
    """Sections whose axial compression at the tension cap is visible (> 2 mm)."""
    through = arm.limits.tension_max * 3 * np.arange(arm.n_sections, 0, -1)
    compression = through / (3.0 * arm.axial_stiffness)
    return [i for i in range(arm.n_sections) if compression[i] > 2e-3]


def _axial_block(arm: ArmParams, x: np.ndarray) -> Block:
    scale = np.ones(arm.n_sections)
    scale[_axial_sections(arm)] = x
    return {"scale": scale.tolist()}


def _vec(x: np.ndarray) -> list[float]:
    return [float(v) for v in x]


SEPARATE_GRAVITY_TIP = ("a marker in the middle of the tip section (3_50) and poses that bend "
                        "the tip section both ways: a distributed weight curves the tip section "
                        "quadratically along its arc, a point load linearly")

LIBRARY: tuple[Effect, ...] = (
    Effect(
        "gravity",
        "self-weight of the sections (kg/m) in an unknown direction (tilt of the base)",
        "the residual points along one world direction, is present at zero tension when the "
        "arm is not hanging plumb, and grows with the horizontal reach of the distal mass",
        "assumption 5: no gravity",
        _gravity_params, _gravity_block,
        separates={"tip_load": SEPARATE_GRAVITY_TIP,
                   "stiffness": "poses with the arm bent sideways and back (plane sweeps): a "
                                "hanging arm's weight acts like extra stiffness but depends on "
                                "where the mass is in the world, not on the curvature alone"},
        headline="linear density {linear_density} kg/m, gravity direction {direction}",
    ),
    Effect(
        "tip_load",
        "a constant force at the tip (payload, cable drag), base frame",
        "a world-fixed residual concentrated at the distal markers, growing linearly with the "
        "lever arm to the tip; present at zero tension",
        "the model has no external loads",
        lambda arm: [Parameter(f"force_{a}", "N", 0.0, (-20.0, 20.0), (-5.0, 5.0), 0.05)
                     for a in "xyz"],
        lambda arm, x: {"force": _vec(x)},
        separates={"gravity": SEPARATE_GRAVITY_TIP},
        headline="tip force {force} N",
    ),
    Effect(
        "friction",
        "capstan friction between tendons and spacers: tension loss exp(-mu * wrap angle), "
        "reversing with the direction the tendon moves",
        "a hysteresis: the same tensions give a smaller bend while loading than while "
        "unloading; the loop grows with the bending angle (wrap) and vanishes when straight",
        "assumption 4: negligible friction between spacers and tendons",
        lambda arm: [Parameter("coefficient", "1", 0.0, (0.0, 2.0), (0.0, 0.6), 0.05)],
        lambda arm, x: {"coefficient": float(x[0])},
        separates={"backlash": "each tendon loaded and unloaded in small and large steps: "
                               "friction's loop scales with tension and wrap angle, a dead "
                               "band is a fixed tension width"},
        history=True,
        headline="friction coefficient {coefficient}",
    ),
    Effect(
        "torsion",
        "helically wound tendon routing (rad/m per section) with finite torsional stiffness",
        "the bending plane turns along the arc: residuals tangential to the bending plane that "
        "grow along the section and with the bend, absent for the straight arm",
        "tendons are assumed straight and the backbone torsionally rigid",
        lambda arm: _per_section(arm, "helix_rate", "rad/m", 0.0, (-6.0, 6.0), (-4.0, 4.0), 0.2),
        lambda arm, x: {"helix_rate": _vec(x)},
        separates={"plane_offset": "markers in the middle of each section (fraction 0.5) and "
                                   "bends of every section in several planes: a helix turns "
                                   "the bending plane along the arc, an offset is constant"},
        headline="helix rate {helix_rate} rad/m",
    ),
    Effect(
        "plane_offset",
        "the tendon pattern of a section rotated by a fixed angle (routing error, eq. (18))",
        "residuals tangential to the bending plane, proportional to the bend of the section, "
        "the same sign in every bending plane; absent when straight",
        "tendons exactly at (j-1) 2 pi / 3",
        lambda arm: _per_section(arm, "offset", "rad", 0.0, (-1.5, 1.5), (-0.8, 0.8), 0.05),
        lambda arm, x: {"offset": _vec(x)},
        separates={"torsion": "markers in the middle of each section (fraction 0.5)"},
        headline="plane offsets {offset} rad",
    ),
    Effect(
        "nonconstant_curvature",
        "bending stiffness varying linearly along a section: EI(u) = B (1 + g (1/2 - u))",
        "shapes that are not circular arcs: mid-section markers off the arc through the "
        "section ends, radial residuals that change sign along the section",
        "assumption 1: backbones follow circular arcs",
        lambda arm: _per_section(arm, "ei_gradient", "1", 0.0, (-1.9, 1.9), (-1.6, 1.6), 0.1),
        lambda arm, x: {"ei_gradient": _vec(x)},
        separates={"stiffness": "a marker in the middle of each section: a uniform stiffness "
                                "error keeps the arc circular"},
        headline="EI gradient {ei_gradient} (start/end multipliers 1 +- g/2)",
    ),
    Effect(
        "stiffness",
        "bending stiffness B of each section scaled",
        "radial residuals in the bending plane proportional to the section's bend, same sign "
        "for every tendon of the section and every bending plane",
        "B from Table I (calibration error)",
        lambda arm: _per_section(arm, "scale", "1", 1.0, (0.2, 5.0), (0.5, 2.0), 0.05),
        lambda arm, x: {"scale": _vec(x)},
        separates={"load_cell_gain": "tendons of one section loaded one at a time: a gain error "
                                     "is per channel, a stiffness error per section",
                   "routing_radius": "distal tendons loaded alone: a routing-radius error of a "
                                     "section's tendons also changes the proximal sections' "
                                     "bend, a stiffness error does not"},
        headline="stiffness scale {scale}",
    ),
    Effect(
        "load_cell_bias",
        "a constant offset on each reported tension (N)",
        "a bend at nominally zero tension along the biased tendons' directions; radial "
        "residuals largest at low tension, shrinking in relative terms as tension grows",
        "reported tensions are the true tensions",
        # equal biases on a section's three tendons bend nothing: only the axial
        # compression sees them, which a stiff section hides; a weak prior keeps that
        # direction at zero and its interval honest (wide)
        lambda arm: _per_tendon(arm, "bias", "N", 0.0, (-40.0, 40.0), (-15.0, 15.0), 0.5,
                                prior_sd=5.0),
        lambda arm, x: {"bias": _vec(x)},
        separates={"gravity": "the pretension pose with the arm hanging and tilted: a "
                              "bias bends it the same way in the base frame in both"},
        headline="load-cell bias {bias} N",
    ),
    Effect(
        "load_cell_gain",
        "a scale error on each reported tension",
        "radial residuals proportional to one tendon's tension, different per channel",
        "reported tensions are the true tensions",
        lambda arm: _per_tendon(arm, "gain", "1", 1.0, (0.3, 3.0), (0.7, 1.4), 0.02),
        lambda arm, x: {"gain": _vec(x)},
        separates={"stiffness": "tendons of one section loaded one at a time"},
        headline="load-cell gain {gain}",
    ),
    Effect(
        "routing_radius",
        "the tendons of a section routed at a scaled radius (per section)",
        "radial residuals proportional to the moment of that section's tendons, in that "
        "section and every proximal one",
        "radii from Table I",
        lambda arm: _per_section(arm, "scale", "1", 1.0, (0.3, 3.0), (0.6, 1.6), 0.05),
        lambda arm, x: {"scale": _vec(x)},
        separates={"stiffness": "distal tendons loaded alone, watching the proximal markers"},
        headline="routing-radius scale {scale}",
    ),
    Effect(
        "coupling",
        "the distal-to-proximal coupling rule: exponent 0 is the paper's eqs. (12)-(15) "
        "(distal term B_N phi_N), 1 the consistent rule (scaled by s_(N-1)/s_N, a rod's)",
        "proximal sections bend too much or too little when distal tendons are pulled, in "
        "proportion to the ratio of the section arc lengths; no residual when only base "
        "tendons act",
        "the paper's coupling rule (eq. (12))",
        lambda arm: [Parameter("exponent", "1", 1.0 if arm.variant == "consistent" else 0.0,
                               (-1.0, 2.0), (-0.25, 1.25), 0.05)],
        lambda arm, x: {"exponent": float(x[0])},
        separates={"routing_radius": "distal tendons loaded alone: the coupling rule scales their "
                                     "proximal effect by arc-length ratios, a radius error by "
                                     "a constant"},
        headline="coupling exponent {exponent} (0 paper, 1 consistent)",
    ),
    Effect(
        "axial_compliance",
        "axial stiffness K of a section scaled (eq. (6)); sections whose compression is "
        "invisible at the tension cap are left out",
        "axial residuals (along the backbone) growing with the through-tension; distal markers "
        "move toward the base as every tendon is pulled",
        "K from Table I",
        lambda arm: _per_section(arm, "scale", "1", 1.0, (0.1, 10.0), (0.4, 2.5), 0.05,
                                 sections=_axial_sections(arm)),
        _axial_block,
        headline="axial stiffness scale {scale}",
    ),
    Effect(
        "backlash",
        "a dead band of fixed width on every tendon's tension (N)",
        "a hysteresis of fixed tension width: after a reversal the shape does not follow until "
        "the tension has moved by the band; largest at small bends",
        "ideal transmission",
        lambda arm: [Parameter("width", "N", 0.0, (0.0, 60.0), (0.0, 25.0), 0.5)],
        lambda arm, x: {"width": float(x[0])},
        separates={"friction": "each tendon loaded and unloaded in small and large steps"},
        history=True,
        headline="dead band {width} N",
    ),
)

EFFECTS: dict[str, Effect] = {e.name: e for e in LIBRARY}
assert tuple(EFFECTS) == EFFECT_NAMES, "library and model must list the same effects"


def effect(name: str) -> Effect:
    try:
        return EFFECTS[name]
    except KeyError:
        raise ValueError(f"unknown effect {name!r}; known: {', '.join(EFFECTS)}") from None


def effects_block(arm: ArmParams, fitted: dict[str, np.ndarray]) -> Block:
    """The ``effects:`` block for fitted parameter vectors by effect name."""
    return {name: effect(name).to_block(arm, np.asarray(x, dtype=float))
            for name, x in fitted.items()}


def describe_parameters(arm: ArmParams, name: str, x: np.ndarray) -> str:
    """A short human summary of fitted parameters, e.g. 'linear density [0.05, ...] kg/m'."""
    e = effect(name)
    block = e.to_block(arm, np.asarray(x, dtype=float))

    def fmt(v: Any) -> str:
        if isinstance(v, list):
            return "[" + ", ".join(f"{float(u):.3g}" for u in v) + "]"
        return f"{float(v):.3g}"

    fields = {k: fmt(v) for k, v in block.items()}
    if name == "gravity":
        g = np.asarray(block["vector"])
        tilt = np.degrees(np.arccos(np.clip(-g[2] / np.linalg.norm(g), -1, 1)))
        fields["direction"] = f"{fmt(list(g / np.linalg.norm(g)))} ({tilt:.1f} deg from -z)"
    try:
        return e.headline.format(**fields)
    except (KeyError, IndexError):
        return ", ".join(f"{k} {v}" for k, v in fields.items())
