"""A constant offset on every load cell's reading."""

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
    per_tendon,
    random_signs,
    tendon_suffixes,
    vector,
)
from .terms import InputTerm, Terms


class Offset(InputTerm):
    """``reported = true + bias``."""

    def __init__(self, bias: np.ndarray) -> None:
        self.bias = bias

    def apply(self, x, previous=None, *, displacement=False, series_stiffness=None, time=None):
        return x - self.bias, None

    def report(self, true: np.ndarray, **_: Any) -> np.ndarray:
        return true + self.bias


class LoadCellBias(Effect):
    name = "load_cell_bias"
    short = "offset of every load cell"
    keys = (Key("bias", "nt", "N", "reported = gain * true + bias, per channel"),)
    summary = "a constant offset on each reported tension (N)"
    signature = ("a bend at nominally zero tension along the biased tendons' directions; "
                 "radial residuals largest at low tension, shrinking in relative terms as "
                 "tension grows")
    assumption = "reported tensions are the true tensions"
    separates = MappingProxyType({
        "gravity": (
            "the pretension pose with the arm hanging and tilted: a bias bends it the"
            " same way in the base frame in both"),
    })
    headline = "load-cell bias {bias} N"
    mechanical = False
    reading = True
    drives = frozenset({"tension"})
    makes_slack = True
    prover_group, prover_rank = "sensors", 0

    def contribute(self, values: Mapping[str, Any], terms: Terms) -> None:
        terms.readings.append(Offset(values["bias"]))

    def parameters(self, arm: ArmParams) -> list[Parameter]:
        # equal biases on a section's three tendons bend nothing: only the axial
        # compression sees them, which a stiff section hides; a weak prior keeps that
        # direction at zero and its interval honest (wide)
        return per_tendon(arm, "bias", "N", 0.0, (-40.0, 40.0), (-15.0, 15.0), 0.5, prior_sd=5.0)

    def to_block(self, arm: ArmParams, x: np.ndarray) -> Block:
        return {"bias": vector(x)}

    def conceal(self, arm: ArmParams, rng: np.random.Generator, truth: Truth) -> None:
        nt = arm.n_tendons
        chosen = np.zeros(nt, dtype=bool)
        chosen[rng.choice(nt, size=rng.integers(2, nt + 1), replace=False)] = True
        # a negative bias below the pretension reads below zero when the tendon is at its
        # pretension: the doctor must take such readings as data
        bias = np.where(chosen, random_signs(rng, nt) * np.array(
            [loguniform(rng, 0.3, 6.0) for _ in range(nt)]), 0.0)
        truth.block["load_cell_bias"] = {"bias": bias.tolist()}
        truth.recover.update({f"bias_{k}": float(b)
                              for k, b in zip(tendon_suffixes(arm), bias, strict=True)})


EFFECT = LoadCellBias()
