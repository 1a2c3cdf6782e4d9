"""A constant wrench at the tip: a payload, the drag of a cable."""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType
from typing import Any

import numpy as np

from ..params import ArmParams
from .base import Block, Effect, Getter, Key, Parameter, Truth, loguniform, vector
from .gravity import SEPARATE_FROM_TIP_LOAD
from .terms import Terms


class TipLoad(Effect):
    load = True
    name = "tip_load"
    short = "a constant wrench at the tip"
    keys = (Key("force", 3, "N", "constant force at the tip, base frame"),
            Key("moment", 3, "N m", "constant moment at the tip, base frame"))
    summary = "a constant force at the tip (payload, cable drag), base frame"
    signature = ("a world-fixed residual concentrated at the distal markers, growing linearly "
                 "with the lever arm to the tip; present at zero tension")
    assumption = "the model has no external loads"
    separates = MappingProxyType({
        "gravity": SEPARATE_FROM_TIP_LOAD,
    })
    headline = "tip force {force} N"
    prover_group, prover_rank = "loads", 1

    def read(self, get: Getter, body: Mapping[str, Any], n: int, where: str) -> dict[str, Any]:
        return {"force": get("force", np.zeros(3), scalar_ok=False),
                "moment": get("moment", np.zeros(3), scalar_ok=False)}

    def contribute(self, values: Mapping[str, Any], terms: Terms) -> None:
        terms.tip_force = values["force"]
        terms.tip_moment = values["moment"]

    def parameters(self, arm: ArmParams) -> list[Parameter]:
        return [Parameter(f"force_{a}", "N", 0.0, (-20.0, 20.0), (-5.0, 5.0), 0.05)
                for a in "xyz"]

    def to_block(self, arm: ArmParams, x: np.ndarray) -> Block:
        return {"force": vector(x)}

    def starts(self, arm: ArmParams, x0: np.ndarray,
               direction: np.ndarray | None) -> list[np.ndarray] | None:
        if direction is None:
            return None
        z = x0.copy()
        z[:3] = 0.02 * direction
        return [z]

    def conceal(self, arm: ArmParams, rng: np.random.Generator, truth: Truth) -> None:
        d = rng.normal(size=3)
        f = loguniform(rng, 0.004, 0.1) * d / np.linalg.norm(d)
        truth.block["tip_load"] = {"force": f.tolist()}
        truth.recover.update({f"force_{a}": float(v) for a, v in zip("xyz", f, strict=True)})


EFFECT = TipLoad()
