"""Capstan friction between the tendons and the spacers, which sticks before it slides."""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType
from typing import Any

import numpy as np

from ..params import ArmParams, ArmParamsError
from .base import Block, Effect, Getter, Key, Parameter, Truth, loguniform
from .terms import FRICTION_DIRECTIONS, Terms


class Friction(Effect):
    name = "friction"
    short = "capstan friction, direction from the history"
    keys = (Key("coefficient", 1, "1", "capstan coefficient mu between tendons and spacers"),
            Key("direction", 1, "-", "'tension': a tendon whose tension rises is pulled in; "
                                     "'length': whose path shortens"),
            Key("dead_band", 1, "N or m", "a change of the direction signal up to this keeps "
                                          "the direction (the tendon sticks; above the load "
                                          "cells' noise); default 0"))
    summary = ("capstan friction between tendons and spacers: tension loss exp(-mu * wrap "
               "angle), reversing with the direction the tendon moves")
    signature = ("a hysteresis: the same tensions give a smaller bend while loading than while "
                 "unloading; the loop grows with the bending angle (wrap) and vanishes when "
                 "straight")
    assumption = "assumption 4: negligible friction between spacers and tendons"
    separates = MappingProxyType({
        "backlash": (
            "each tendon loaded and unloaded in small and large steps: friction's "
            "loop scales with tension and wrap angle, a dead band is a fixed tension "
            "width"),
    })
    headline = "friction coefficient {coefficient}"
    history = True
    prover_group, prover_rank = "transmission", 0

    def read(self, get: Getter, body: Mapping[str, Any], n: int, where: str) -> dict[str, Any]:
        direction = body.get("direction", "tension")
        if direction not in FRICTION_DIRECTIONS:
            raise ArmParamsError(f"{where}.direction: must be 'tension' or 'length', "
                                 f"got {direction!r}")
        dead_band = float(get("dead_band", np.zeros(1), nonnegative=True)[0])
        return {"coefficient": float(get("coefficient", None, nonnegative=True)[0]),
                "direction": direction, "dead_band": dead_band}

    def contribute(self, values: Mapping[str, Any], terms: Terms) -> None:
        terms.friction = values["coefficient"]
        terms.friction_direction = values["direction"]
        terms.friction_dead_band = values["dead_band"]

    def parameters(self, arm: ArmParams) -> list[Parameter]:
        return [Parameter("coefficient", "1", 0.0, (0.0, 2.0), (0.0, 0.6), 0.05)]

    def to_block(self, arm: ArmParams, x: np.ndarray) -> Block:
        return {"coefficient": float(x[0])}

    def adapt_block(self, entry: Block, *, tension_noise_dead_band: float) -> Block:
        # the direction is read from the recorded (noisy) tensions: noise is no reversal
        if tension_noise_dead_band > 0:
            entry["dead_band"] = tension_noise_dead_band
        return entry

    def conceal(self, arm: ArmParams, rng: np.random.Generator, truth: Truth) -> None:
        mu = loguniform(rng, 0.02, 0.3)
        truth.block["friction"] = {"coefficient": mu}
        truth.recover["coefficient"] = mu


EFFECT = Friction()
