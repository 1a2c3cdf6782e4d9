"""A scale error on every load cell's reading."""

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


class Gain(InputTerm):
    """``reported = gain * true``."""

    def __init__(self, gain: np.ndarray) -> None:
        self.gain = gain

    def apply(self, x, previous=None, *, displacement=False, series_stiffness=None, time=None):
        return x / self.gain, None

    def report(self, true: np.ndarray, **_: Any) -> np.ndarray:
        return true * self.gain


class LoadCellGain(Effect):
    name = "load_cell_gain"
    short = "scale error of every load cell"
    keys = (Key("gain", "nt", "1", "reported = gain * true + bias, per channel"),)
    summary = "a scale error on each reported tension"
    signature = "radial residuals proportional to one tendon's tension, different per channel"
    assumption = "reported tensions are the true tensions"
    separates = MappingProxyType({
        "stiffness": (
            "tendons of one section loaded one at a time"),
    })
    headline = "load-cell gain {gain}"
    mechanical = False
    reading = True
    drives = frozenset({"tension"})
    rescales_arm_file = True  # a gain trades against its tendon's radius
    prover_group, prover_rank = "sensors", 1

    def read(self, get: Getter, body: Mapping[str, Any], n: int, where: str) -> dict[str, Any]:
        return {"gain": get("gain", positive=True)}

    def contribute(self, values: Mapping[str, Any], terms: Terms) -> None:
        terms.readings.append(Gain(values["gain"]))

    def parameters(self, arm: ArmParams) -> list[Parameter]:
        return per_tendon(arm, "gain", "1", 1.0, (0.3, 3.0), (0.7, 1.4), 0.02)

    def to_block(self, arm: ArmParams, x: np.ndarray) -> Block:
        return {"gain": vector(x)}

    def conceal(self, arm: ArmParams, rng: np.random.Generator, truth: Truth) -> None:
        nt = arm.n_tendons
        chosen = np.zeros(nt, dtype=bool)
        chosen[rng.choice(nt, size=rng.integers(2, nt + 1), replace=False)] = True
        gain = np.where(chosen, 1.0 + random_signs(rng, nt) * np.array(
            [loguniform(rng, 0.01, 0.15) for _ in range(nt)]), 1.0)
        truth.block["load_cell_gain"] = {"gain": gain.tolist()}
        truth.recover.update({f"gain_{k}": float(v)
                              for k, v in zip(tendon_suffixes(arm), gain, strict=True)})


EFFECT = LoadCellGain()
