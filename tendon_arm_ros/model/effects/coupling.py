"""The constant-curvature model's distal-to-proximal coupling rule, as a continuous blend."""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType
from typing import Any

import numpy as np

from ..params import ArmParams
from .base import Block, Effect, Getter, Key, Parameter, Truth
from .terms import Terms


class Coupling(Effect):
    name = "coupling"
    short = "the constant-curvature model's coupling rule (the rod has none to change)"
    keys = (Key("exponent", 1, "1", "0 the paper's eq. (12), 1 the consistent (rod) rule"),)
    summary = ("the distal-to-proximal coupling rule: exponent 0 is the paper's eqs. (12)-(15) "
               "(distal term B_N phi_N), 1 the consistent rule (scaled by s_(N-1)/s_N, a rod's)")
    signature = ("proximal sections bend too much or too little when distal tendons are "
                 "pulled, in proportion to the ratio of the section arc lengths; no residual "
                 "when only base tendons act")
    assumption = "the paper's coupling rule (eq. (12))"
    separates = MappingProxyType({
        "routing_radius": (
            "distal tendons loaded alone: the coupling rule scales their proximal "
            "effect by arc-length ratios, a radius error by a constant"),
    })
    headline = "coupling exponent {exponent} (0 paper, 1 consistent)"
    simulated = False
    not_simulated = "the rod has no coupling rule to change (it is the consistent rule)"

    def read(self, get: Getter, body: Mapping[str, Any], n: int, where: str) -> dict[str, Any]:
        return {"exponent": float(get("exponent")[0])}

    def contribute(self, values: Mapping[str, Any], terms: Terms) -> None:
        terms.coupling = values["exponent"]

    def parameters(self, arm: ArmParams) -> list[Parameter]:
        return [Parameter("exponent", "1", 1.0 if arm.variant == "consistent" else 0.0,
                          (-1.0, 2.0), (-0.25, 1.25), 0.05)]

    def to_block(self, arm: ArmParams, x: np.ndarray) -> Block:
        return {"exponent": float(x[0])}

    def conceal(self, arm: ArmParams, rng: np.random.Generator, truth: Truth) -> None:
        # the rod is the consistent rule; the nominal file the doctor gets says paper
        truth.arm_changes["nominal_variant"] = "paper"
        truth.block["coupling"] = {"exponent": 1.0}
        truth.recover["exponent"] = 1.0


EFFECT = Coupling()
