"""A play (backlash) of fixed width in metres on each servo's displacement."""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType
from typing import Any

import numpy as np

from ..params import ArmParams
from .backlash import play_operator
from .base import Block, Effect, Getter, Key, Parameter, Truth, loguniform
from .terms import InputTerm, Terms
from .zero_offset import millimetres


class ServoPlay(InputTerm):
    """A play of ``width`` m on each displacement: the tendon does not follow a reversal
    of its servo until the servo has moved through the band (tensions pass).  The state
    is the last output (a stream continues from it)."""

    stateful = True

    def __init__(self, width: np.ndarray) -> None:
        self.width = width

    def apply(self, x, previous=None, *, displacement=False, series_stiffness=None, time=None):
        if not displacement:
            return x, previous
        if previous is not None:
            out = play_operator(np.vstack([previous, x]), self.width)[1:]
        else:
            out = play_operator(x, self.width)
        return out, out[-1].copy()


class ServoPlayEffect(Effect):
    name = "servo_play"
    short = "a play on every servo's displacement"
    keys = (Key("width", "nt", "m", "play (dead band) on each servo's displacement"),)
    summary = "a play of fixed width on every servo's displacement (m): gears, horn, slack"
    signature = ("a hysteresis of fixed displacement width: after a reversal the shape does "
                 "not follow until the servo has moved through the band; the same at every "
                 "bend and tension")
    assumption = "ideal transmission"
    separates = MappingProxyType({
        "friction": (
            "each tendon pulled and released in small and large steps at several bends: a "
            "play is a fixed servo travel, friction's loop grows with the tension and the "
            "wrap angle"),
        "zero_offset": (
            "each tendon pulled and released in steps: a play lags the reversals by its "
            "width, a zero offset is there in both directions"),
    })
    headline = "servo play {width_mm} mm"
    history = True
    mechanical = False
    drives = frozenset({"displacement"})
    simulated = False
    not_simulated = ("the Cosserat rod is driven by tensions; a servo play acts on a servo's "
                     "displacement (backlash is the play on tensions)")
    planned = False
    prover_group, prover_rank = "actuation", 2

    def read(self, get: Getter, body: Mapping[str, Any], n: int, where: str) -> dict[str, Any]:
        return {"width": get("width", nonnegative=True)}

    def contribute(self, values: Mapping[str, Any], terms: Terms) -> None:
        if np.any(values["width"] > 0):
            terms.transmissions.append(ServoPlay(values["width"]))

    def parameters(self, arm: ArmParams) -> list[Parameter]:
        return [Parameter("play_width", "m", 0.0, (0.0, 0.005), (0.0, 0.002), 2e-5)]

    def to_block(self, arm: ArmParams, x: np.ndarray) -> Block:
        return {"width": float(x[0])}

    def describe_fields(self, arm: ArmParams, entry: Block) -> dict[str, str]:
        return {"width_mm": millimetres(entry["width"])}

    def conceal(self, arm: ArmParams, rng: np.random.Generator, truth: Truth) -> None:
        width = loguniform(rng, 2e-5, 5e-4)
        truth.block[self.name] = {"width": width}
        truth.recover["play_width"] = width


EFFECT = ServoPlayEffect()
