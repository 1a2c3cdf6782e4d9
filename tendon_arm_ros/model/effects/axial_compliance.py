"""The axial stiffness K of a section scaled (eq. (6))."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from ..params import ArmParams
from .base import Block, Effect, Getter, Key, Parameter, Truth, per_section
from .terms import Terms


def visible_sections(arm: ArmParams) -> list[int]:
    """Sections whose axial compression at the tension cap is visible (> 2 mm)."""
    through = arm.limits.tension_max * 3 * np.arange(arm.n_sections, 0, -1)
    compression = through / (3.0 * arm.axial_stiffness)
    return [i for i in range(arm.n_sections) if compression[i] > 2e-3]


class AxialCompliance(Effect):
    name = "axial_compliance"
    short = "K scaled per section"
    keys = (Key("scale", "n", "1", "axial stiffness K of each section scaled (eq. (6))"),)
    summary = ("axial stiffness K of a section scaled (eq. (6)); sections whose compression is "
               "invisible at the tension cap are left out")
    signature = ("axial residuals (along the backbone) growing with the through-tension; "
                 "distal markers move toward the base as every tendon is pulled")
    assumption = "K from Table I"
    headline = "axial stiffness scale {scale}"
    prover_group, prover_rank = "material", 2

    def read(self, get: Getter, body: Mapping[str, Any], n: int, where: str) -> dict[str, Any]:
        return {"scale": get("scale", positive=True)}

    def contribute(self, values: Mapping[str, Any], terms: Terms) -> None:
        terms.axial_scale = values["scale"]

    def parameters(self, arm: ArmParams) -> list[Parameter]:
        return per_section(arm, "scale", "1", 1.0, (0.1, 10.0), (0.4, 2.5), 0.05,
                           sections=visible_sections(arm))

    def to_block(self, arm: ArmParams, x: np.ndarray) -> Block:
        scale = np.ones(arm.n_sections)
        scale[visible_sections(arm)] = x
        return {"scale": scale.tolist()}

    def conceal(self, arm: ArmParams, rng: np.random.Generator, truth: Truth) -> None:
        n = arm.n_sections
        secs = visible_sections(arm)
        scale = np.ones(n)
        for i in secs:
            scale[i] = float(np.exp(rng.choice([-1, 1]) * rng.uniform(0.1, 0.7)))
        truth.block["axial_compliance"] = {"scale": scale.tolist()}
        truth.recover.update({f"scale_{i + 1}": float(scale[i]) for i in secs})


EFFECT = AxialCompliance()
