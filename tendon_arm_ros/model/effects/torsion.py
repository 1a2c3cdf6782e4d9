"""Helically wound tendons with a backbone of finite torsional stiffness."""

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


class Torsion(Effect):
    name = "torsion"
    short = "helical routing with finite torsional stiffness"
    keys = (Key("helix_rate", "n", "rad/m", "tendon pattern wound as a helix, right-handed"),
            Key("torsional_stiffness", "n", "N m^2", "GJ per section (default EI / 1.3)"))
    summary = "helically wound tendon routing (rad/m per section) with finite torsional stiffness"
    signature = ("the bending plane turns along the arc: residuals tangential to the bending "
                 "plane that grow along the section and with the bend, absent for the straight "
                 "arm")
    assumption = "tendons are assumed straight and the backbone torsionally rigid"
    separates = MappingProxyType({
        "plane_offset": (
            "markers in the middle of each section (fraction 0.5) and bends of every "
            "section in several planes: a helix turns the bending plane along the "
            "arc, an offset is constant"),
    })
    headline = "helix rate {helix_rate} rad/m"
    prover_group, prover_rank = "routing", 1

    def read(self, get: Getter, body: Mapping[str, Any], n: int, where: str) -> dict[str, Any]:
        return {"helix_rate": get("helix_rate", np.zeros(n)),
                "torsional_stiffness": get("torsional_stiffness", positive=True)
                if "torsional_stiffness" in body else None}

    def contribute(self, values: Mapping[str, Any], terms: Terms) -> None:
        terms.helix_rate = values["helix_rate"]
        terms.torsional_stiffness = values["torsional_stiffness"]
        terms.torsion = True

    def body(self, values: Mapping[str, Any]) -> Block:
        out = {"helix_rate": [float(v) for v in values["helix_rate"]]}
        if values["torsional_stiffness"] is not None:
            out["torsional_stiffness"] = [float(v) for v in values["torsional_stiffness"]]
        return out

    def parameters(self, arm: ArmParams) -> list[Parameter]:
        return per_section(arm, "helix_rate", "rad/m", 0.0, (-6.0, 6.0), (-4.0, 4.0), 0.2)

    def to_block(self, arm: ArmParams, x: np.ndarray) -> Block:
        return {"helix_rate": vector(x)}

    def conceal(self, arm: ArmParams, rng: np.random.Generator, truth: Truth) -> None:
        n = arm.n_sections
        rate = np.where(some_sections(rng, n), random_signs(rng, n) * np.array(
            [loguniform(rng, 0.1, 1.5) for _ in range(n)]), 0.0)
        truth.block["torsion"] = {"helix_rate": rate.tolist()}
        truth.recover.update({f"helix_rate_{i + 1}": float(rate[i]) for i in range(n)})


EFFECT = Torsion()
