"""A dead band (play) of fixed width on every tendon's tension."""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType
from typing import Any

import numpy as np

from ..params import ArmParams
from .base import Block, Effect, Getter, Key, Parameter, Truth, loguniform
from .terms import InputTerm, Terms


def play_operator(x: np.ndarray, width: np.ndarray) -> np.ndarray:
    """Backlash: the output follows the input only once it leaves a dead band of
    ``width`` centred on the output; it starts at the first input."""
    half = 0.5 * np.asarray(width, dtype=float)
    out = np.empty_like(x)
    y = x[0].copy()
    for k in range(x.shape[0]):
        y = np.clip(y, x[k] - half, x[k] + half)
        out[k] = y
    return out


class Play(InputTerm):
    """A play of ``width`` N on each tension; behind a series spring ``k`` (a
    displacement-driven tendon) a play of ``width / k`` on the servo's displacement: the
    arm does not follow a reversal until the servo has moved the spring through the band.
    The state is the last output (a stream continues from it)."""

    stateful = True

    def __init__(self, width: np.ndarray) -> None:
        self.width = width

    def apply(self, x, previous=None, *, displacement=False, series_stiffness=None, time=None):
        width = self.width / series_stiffness if displacement else self.width
        if previous is not None:
            out = play_operator(np.vstack([previous, x]), width)[1:]
        else:
            out = play_operator(x, width)
        return out, out[-1].copy()


class Backlash(Effect):
    name = "backlash"
    short = "a dead band on every tension"
    keys = (Key("width", "nt", "N", "dead band (play) on each tendon's tension"),)
    summary = "a dead band of fixed width on every tendon's tension (N)"
    signature = ("a hysteresis of fixed tension width: after a reversal the shape does not "
                 "follow until the tension has moved by the band; largest at small bends")
    assumption = "ideal transmission"
    separates = MappingProxyType({
        "friction": (
            "each tendon loaded and unloaded in small and large steps"),
    })
    headline = "dead band {width} N"
    history = True
    mechanical = False
    # a displacement-driven arm's play is servo_play (m); this one still acts there, as a
    # play of width / k on the servo displacement
    drives = frozenset({"tension"})
    prover_group, prover_rank = "sensors", 2

    def read(self, get: Getter, body: Mapping[str, Any], n: int, where: str) -> dict[str, Any]:
        return {"width": get("width", nonnegative=True)}

    def contribute(self, values: Mapping[str, Any], terms: Terms) -> None:
        if np.any(values["width"] > 0):
            terms.transmissions.append(Play(values["width"]))

    def parameters(self, arm: ArmParams) -> list[Parameter]:
        return [Parameter("width", "N", 0.0, (0.0, 60.0), (0.0, 25.0), 0.5)]

    def to_block(self, arm: ArmParams, x: np.ndarray) -> Block:
        return {"width": float(x[0])}

    def conceal(self, arm: ArmParams, rng: np.random.Generator, truth: Truth) -> None:
        width = loguniform(rng, 0.5, 10.0)
        truth.block["backlash"] = {"width": width}
        truth.recover["width"] = width


EFFECT = Backlash()
