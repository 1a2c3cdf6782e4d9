"""The tendon pattern of a section rotated by a fixed angle (a routing error)."""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType
from typing import Any

import numpy as np

from ..params import ArmParams
from .base import (
    Block,
    Effect,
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


class PlaneOffset(Effect):
    name = "plane_offset"
    short = "tendon pattern rotated per section"
    keys = (Key("offset", "n", "rad", "rotation of each section's tendon pattern (like beta)"),)
    summary = "the tendon pattern of a section rotated by a fixed angle (routing error, eq. (18))"
    signature = ("residuals tangential to the bending plane, proportional to the bend of the "
                 "section, the same sign in every bending plane; absent when straight")
    assumption = "tendons exactly at (j-1) 2 pi / 3"
    separates = MappingProxyType({
        "torsion": (
            "markers in the middle of each section (fraction 0.5)"),
    })
    headline = "plane offsets {offset} rad"
    prover_group, prover_rank = "routing", 0

    def contribute(self, values: Mapping[str, Any], terms: Terms) -> None:
        terms.plane_offset = values["offset"]

    def parameters(self, arm: ArmParams) -> list[Parameter]:
        return per_section(arm, "offset", "rad", 0.0, (-1.5, 1.5), (-0.8, 0.8), 0.05)

    def to_block(self, arm: ArmParams, x: np.ndarray) -> Block:
        return {"offset": vector(x)}

    def conceal(self, arm: ArmParams, rng: np.random.Generator, truth: Truth) -> None:
        n = arm.n_sections
        off = np.where(some_sections(rng, n), random_signs(rng, n) * np.array(
            [loguniform(rng, 0.01, 0.25) for _ in range(n)]), 0.0)
        truth.block["plane_offset"] = {"offset": off.tolist()}
        truth.recover.update({f"offset_{i + 1}": float(off[i]) for i in range(n)})


EFFECT = PlaneOffset()
