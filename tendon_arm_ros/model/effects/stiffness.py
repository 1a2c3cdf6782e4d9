"""The bending stiffness B of each section scaled (a calibration error)."""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType
from typing import Any

import numpy as np

from ..params import ArmParams
from .base import (
    Block,
    Effect,
    Getter,
    Key,
    Parameter,
    Truth,
    loguniform,
    per_section,
    random_signs,
    some_sections,
    vector,
)
from .terms import Terms


class Stiffness(Effect):
    name = "stiffness"
    short = "B scaled per section"
    keys = (Key("scale", "n", "1", "bending stiffness B of each section scaled"),)
    summary = "bending stiffness B of each section scaled"
    signature = ("radial residuals in the bending plane proportional to the section's bend, "
                 "same sign for every tendon of the section and every bending plane")
    assumption = "B from Table I (calibration error)"
    separates = MappingProxyType({
        "load_cell_gain": (
            "tendons of one section loaded one at a time: a gain error is per "
            "channel, a stiffness error per section"),
        "routing_radius": (
            "distal tendons loaded alone: a routing-radius error of a section's "
            "tendons also changes the proximal sections' bend, a stiffness error does"
            " not"),
    })
    headline = "stiffness scale {scale}"
    rescales_arm_file = True
    replaces_nuisance = "B"
    prover_group, prover_rank = "material", 0

    def read(self, get: Getter, body: Mapping[str, Any], n: int, where: str) -> dict[str, Any]:
        return {"scale": get("scale", positive=True)}

    def contribute(self, values: Mapping[str, Any], terms: Terms) -> None:
        terms.stiffness_scale = values["scale"]

    def parameters(self, arm: ArmParams) -> list[Parameter]:
        return per_section(arm, "scale", "1", 1.0, (0.2, 5.0), (0.5, 2.0), 0.05)

    def to_block(self, arm: ArmParams, x: np.ndarray) -> Block:
        return {"scale": vector(x)}

    def conceal(self, arm: ArmParams, rng: np.random.Generator, truth: Truth) -> None:
        n = arm.n_sections
        scale = np.where(some_sections(rng, n), np.exp(random_signs(rng, n) * np.array(
            [loguniform(rng, 0.02, 0.3) for _ in range(n)])), 1.0)
        truth.block["stiffness"] = {"scale": scale.tolist()}
        truth.recover.update({f"scale_{i + 1}": float(scale[i]) for i in range(n)})


EFFECT = Stiffness()
