"""The tendons of a section routed at a scaled radius."""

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


class RoutingRadius(Effect):
    name = "routing_radius"
    short = "tendon radius scaled per section"
    keys = (Key("scale", "n", "1", "radius of a section's tendons scaled"),)
    summary = "the tendons of a section routed at a scaled radius (per section)"
    signature = ("radial residuals proportional to the moment of that section's tendons, in "
                 "that section and every proximal one")
    assumption = "radii from Table I"
    separates = MappingProxyType({
        "stiffness": (
            "distal tendons loaded alone, watching the proximal markers"),
    })
    headline = "routing-radius scale {scale}"
    rescales_arm_file = True
    replaces_nuisance = "r"
    prover_group, prover_rank = "routing", 2

    def read(self, get: Getter, body: Mapping[str, Any], n: int, where: str) -> dict[str, Any]:
        return {"scale": get("scale", positive=True)}

    def contribute(self, values: Mapping[str, Any], terms: Terms) -> None:
        terms.radius_scale = values["scale"]

    def parameters(self, arm: ArmParams) -> list[Parameter]:
        return per_section(arm, "scale", "1", 1.0, (0.3, 3.0), (0.6, 1.6), 0.05)

    def to_block(self, arm: ArmParams, x: np.ndarray) -> Block:
        return {"scale": vector(x)}

    def conceal(self, arm: ArmParams, rng: np.random.Generator, truth: Truth) -> None:
        n = arm.n_sections
        scale = np.where(some_sections(rng, n), 1.0 + random_signs(rng, n) * np.array(
            [loguniform(rng, 0.02, 0.3) for _ in range(n)]), 1.0)
        truth.block["routing_radius"] = {"scale": scale.tolist()}
        truth.recover.update({f"scale_{i + 1}": float(scale[i]) for i in range(n)})


EFFECT = RoutingRadius()
