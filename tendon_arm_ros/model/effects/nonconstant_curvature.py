"""Bending stiffness varying linearly along a section: shapes that are not circular arcs."""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType
from typing import Any

import numpy as np

from ..params import ArmParams, ArmParamsError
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


class NonconstantCurvature(Effect):
    name = "nonconstant_curvature"
    short = "EI tapering linearly along each section"
    keys = (Key("ei_gradient", "n", "1", "EI(u) = B (1 + g (1/2 - u)) along the section"),)
    summary = "bending stiffness varying linearly along a section: EI(u) = B (1 + g (1/2 - u))"
    signature = ("shapes that are not circular arcs: mid-section markers off the arc through "
                 "the section ends, radial residuals that change sign along the section")
    assumption = "assumption 1: backbones follow circular arcs"
    separates = MappingProxyType({
        "stiffness": (
            "a marker in the middle of each section: a uniform stiffness error keeps "
            "the arc circular"),
    })
    headline = "EI gradient {ei_gradient} (start/end multipliers 1 +- g/2)"
    prover_group, prover_rank = "material", 1

    def read(self, get: Getter, body: Mapping[str, Any], n: int, where: str) -> dict[str, Any]:
        g = get("ei_gradient")
        if np.any(np.abs(g) >= 2.0):
            raise ArmParamsError(f"{where}.ei_gradient: |g| must be < 2 (EI stays > 0), "
                                 f"got {g.tolist()}")
        return {"ei_gradient": g}

    def contribute(self, values: Mapping[str, Any], terms: Terms) -> None:
        terms.ei_gradient = values["ei_gradient"]

    def parameters(self, arm: ArmParams) -> list[Parameter]:
        return per_section(arm, "ei_gradient", "1", 0.0, (-1.9, 1.9), (-1.6, 1.6), 0.1)

    def to_block(self, arm: ArmParams, x: np.ndarray) -> Block:
        return {"ei_gradient": vector(x)}

    def conceal(self, arm: ArmParams, rng: np.random.Generator, truth: Truth) -> None:
        n = arm.n_sections
        g = np.where(some_sections(rng, n), random_signs(rng, n) * np.array(
            [loguniform(rng, 0.1, 1.2) for _ in range(n)]), 0.0)
        truth.block["nonconstant_curvature"] = {"ei_gradient": g.tolist()}
        truth.recover.update({f"ei_gradient_{i + 1}": float(g[i]) for i in range(n)})


EFFECT = NonconstantCurvature()
