"""A pre-bent backbone: each section's unloaded shape is an arc, not a straight line."""

from __future__ import annotations

import math
from collections.abc import Mapping
from types import MappingProxyType
from typing import Any

import numpy as np

from ..params import ArmParams, ArmParamsError, checked_number
from .base import Block, Effect, Getter, Key, Parameter, Truth, loguniform, some_sections
from .terms import Terms

#: bending angles (rad) a section's rest bend is plausible within / bounded by
PLAUSIBLE_BEND_RAD = 0.5
BOUND_BEND_RAD = 3.0


def _pairs(value: Any, n: int, where: str) -> np.ndarray:
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if not isinstance(value, list | tuple) or len(value) != n or not all(
            isinstance(row, list | tuple) and len(row) == 2 for row in value):
        raise ArmParamsError(f"{where}: expected {n} pairs [kx, ky] (1/m), one per section, "
                             f"got {value!r}")
    return np.array([[checked_number(c, f"{where}[{i}][{k}]") for k, c in enumerate(row)]
                     for i, row in enumerate(value)])


class RestCurvature(Effect):
    name = "rest_curvature"
    short = "a pre-bent backbone, per section"
    keys = (Key("curvature", "n x 2", "1/m", "each section's bending vector at rest, per "
                                             "undeformed length, in the section's frame: "
                                             "[k, 0] bends its end toward +x"),)
    summary = ("each section's backbone bent at rest (1/m): a rod that was not straight, or "
               "set by use; added to the curvature the moments make")
    signature = ("a bend at the lowest tensions (every tendon slack or at its pretension) "
                 "that turns with the base and stays the same size when the arm is bent: "
                 "a residual fixed in the sections' frames")
    assumption = "assumption 3: the unloaded backbone is straight"
    separates = MappingProxyType({
        "gravity": (
            "the same poses with the arm turned (upright, lying): a rest bend turns with "
            "the base, a weight stays in the world"),
        "load_cell_bias": (
            "the pretension pose at two pretension levels: a bias's bend follows the "
            "tensions, a rest bend does not"),
        "zero_offset": (
            "the arm with every tendon paid out to slack: a pre-bent backbone stays bent, a "
            "zero offset bends nothing once its tendon is slack"),
        "plane_offset": (
            "the unloaded arm: a rest bend is there without tension, a plane offset only "
            "turns the bends the tendons make"),
    })
    headline = "rest curvature {curvature} 1/m ({bends})"
    planned = False
    prover_group, prover_rank = "shape", 0

    def read(self, get: Getter, body: Mapping[str, Any], n: int, where: str) -> dict[str, Any]:
        if "curvature" not in body:
            raise ArmParamsError(f"{where}: missing key 'curvature'")
        return {"curvature": _pairs(body["curvature"], n, f"{where}.curvature")}

    def contribute(self, values: Mapping[str, Any], terms: Terms) -> None:
        terms.rest_curvature = np.array(values["curvature"], dtype=float)

    def changes_mechanics(self, values: Mapping[str, Any]) -> bool:
        return bool(np.any(np.asarray(values["curvature"]) != 0.0))

    def parameters(self, arm: ArmParams) -> list[Parameter]:
        out = []
        for i in range(arm.n_sections):
            L = float(arm.lengths[i])
            for c in "xy":
                out.append(Parameter(f"curvature_{i + 1}_{c}", "1/m", 0.0,
                                     (-BOUND_BEND_RAD / L, BOUND_BEND_RAD / L),
                                     (-PLAUSIBLE_BEND_RAD / L, PLAUSIBLE_BEND_RAD / L),
                                     0.01 / L))
        return out

    def to_block(self, arm: ArmParams, x: np.ndarray) -> Block:
        k = np.asarray(x, dtype=float).reshape(arm.n_sections, 2)
        return {"curvature": k.tolist()}

    def describe_fields(self, arm: ArmParams, entry: Block) -> dict[str, str]:
        k = np.asarray(entry["curvature"], dtype=float)
        parts = []
        for i, (kx, ky) in enumerate(k):
            bend = math.degrees(math.hypot(kx, ky) * float(arm.lengths[i]))
            plane = math.degrees(math.atan2(ky, kx))
            parts.append(f"section {i + 1} bent {bend:.2g} deg toward {plane:.0f} deg")
        return {"bends": "; ".join(parts)}

    def conceal(self, arm: ArmParams, rng: np.random.Generator, truth: Truth) -> None:
        """Some sections bent at rest by 0.005-0.15 rad in random planes."""
        n = arm.n_sections
        k = np.zeros((n, 2))
        for i in np.flatnonzero(some_sections(rng, n)):
            bend = loguniform(rng, 0.005, 0.15)
            plane = rng.uniform(-np.pi, np.pi)
            k[i] = bend / float(arm.lengths[i]) * np.array([np.cos(plane), np.sin(plane)])
        truth.block[self.name] = {"curvature": k.tolist()}
        truth.recover.update({f"curvature_{i + 1}_{c}": float(k[i, j])
                              for i in range(n) for j, c in enumerate("xy")})


EFFECT = RestCurvature()
