"""A servo's drum radius error: each displacement-driven tendon moves by ``gain`` times
what the servo reports."""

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
    per_tendon,
    random_signs,
    tendon_suffixes,
    vector,
)
from .terms import InputTerm, Terms


class ServoGain(InputTerm):
    """``q_arm = gain * q`` on a displacement-driven arm's inputs (tensions pass)."""

    def __init__(self, gain: np.ndarray) -> None:
        self.gain = gain

    def apply(self, x, previous=None, *, displacement=False, series_stiffness=None, time=None):
        return (x * self.gain if displacement else x), None

    def report(self, true, *, displacement=False, time=None):
        return true / self.gain if displacement else true


class SpoolGain(Effect):
    name = "spool_gain"
    short = "a servo's drum radius error, per tendon"
    keys = (Key("gain", "nt", "1", "q_arm = gain * q: the tendon moves gain times what the "
                                   "servo reports (before the zero offset)"),)
    summary = ("each servo's displacement scaled by a gain (its drum or horn radius is not "
               "the one the servo's units assume)")
    signature = ("radial residuals that grow in proportion to one tendon's displacement, zero "
                 "where it is at its zero; the same relative error at every bend it makes")
    assumption = "the servo's reported displacement is the tendon's"
    separates = MappingProxyType({
        "zero_offset": (
            "each tendon pulled in small and large steps from slack: a gain error grows "
            "with the displacement, a zero offset is the same length at every step"),
        "routing_radius": (
            "tendons of one section pulled one at a time: a drum error belongs to one "
            "tendon, a routing radius to all three of a section (and to the moment, not the "
            "path)"),
    })
    headline = "spool gain {gain}"
    mechanical = False
    drives = frozenset({"displacement"})
    simulated = False
    not_simulated = ("the Cosserat rod is driven by tensions; a spool gain acts on a servo's "
                     "displacement")
    planned = False
    prover_group, prover_rank = "actuation", 1

    def read(self, get: Getter, body: Mapping[str, Any], n: int, where: str) -> dict[str, Any]:
        return {"gain": get("gain", positive=True)}

    def contribute(self, values: Mapping[str, Any], terms: Terms) -> None:
        if np.any(values["gain"] != 1.0):
            terms.transmissions.append(ServoGain(values["gain"]))

    def parameters(self, arm: ArmParams) -> list[Parameter]:
        return per_tendon(arm, "spool", "1", 1.0, (0.5, 2.0), (0.8, 1.25), 0.01)

    def to_block(self, arm: ArmParams, x: np.ndarray) -> Block:
        return {"gain": vector(x)}

    def conceal(self, arm: ArmParams, rng: np.random.Generator, truth: Truth) -> None:
        """One to three servos off by 1-15 % (a drum or horn radius error)."""
        nt = arm.n_tendons
        gain = np.ones(nt)
        chosen = rng.choice(nt, size=rng.integers(1, 4), replace=False)
        gain[chosen] = 1.0 + random_signs(rng, chosen.size) * np.array(
            [loguniform(rng, 0.01, 0.15) for _ in chosen])
        truth.block[self.name] = {"gain": gain.tolist()}
        truth.recover.update({f"spool_{k}": float(g)
                              for k, g in zip(tendon_suffixes(arm), gain, strict=True)})


EFFECT = SpoolGain()
