"""A servo's zero that is not where its tendon becomes taut: each displacement-driven
tendon sits ``offset`` further in than the servo reports."""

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


class ServoOffset(InputTerm):
    """``q_arm = q + offset`` on a displacement-driven arm's inputs (tensions pass)."""

    def __init__(self, offset: np.ndarray) -> None:
        self.offset = offset

    def apply(self, x, previous=None, *, displacement=False, series_stiffness=None, time=None):
        return (x + self.offset if displacement else x), None

    def report(self, true, *, displacement=False, time=None):
        return true - self.offset if displacement else true


def millimetres(values: Any) -> str:
    """Metres as millimetres for a headline: one number, or a list of them."""
    if np.ndim(values) == 0:
        return f"{1e3 * float(values):.3g}"
    return "[" + ", ".join(f"{1e3 * float(v):.3g}" for v in np.ravel(values)) + "]"


class ZeroOffset(Effect):
    name = "zero_offset"
    short = "a servo's zero offset, per tendon"
    keys = (Key("offset", "nt", "m", "q_arm = q + offset: the tendon is pulled in this much "
                                     "more than the servo reports (after the spool gain)"),)
    summary = ("each servo's zero shifted (m): slack taken up or a horn re-seated, so a "
               "tendon becomes taut at another displacement than its pretension says")
    signature = ("a bend at the servos' zero along the offset tendons' directions, and a "
                 "residual of fixed size at every displacement (largest where the tendon "
                 "turns slack or taut)")
    assumption = "the servo's zero is where the tendon carries its pretension"
    separates = MappingProxyType({
        "spool_gain": (
            "each tendon pulled in small and large steps from slack: a zero offset is the "
            "same length at every step, a gain error grows with the displacement"),
        "rest_curvature": (
            "the arm with every tendon paid out to slack: a pre-bent backbone stays bent, a "
            "zero offset bends nothing once its tendon is slack"),
        "servo_play": (
            "each tendon pulled and released in steps: a play lags the reversals by its "
            "width, a zero offset is there in both directions"),
    })
    headline = "zero offsets {offset_mm} mm"
    mechanical = False
    drives = frozenset({"displacement"})
    simulated = False
    not_simulated = ("the Cosserat rod is driven by tensions; a zero offset acts on a servo's "
                     "displacement")
    planned = False
    prover_group, prover_rank = "actuation", 0

    def read(self, get: Getter, body: Mapping[str, Any], n: int, where: str) -> dict[str, Any]:
        return {"offset": get("offset")}

    def contribute(self, values: Mapping[str, Any], terms: Terms) -> None:
        if np.any(values["offset"] != 0.0):
            terms.transmissions.append(ServoOffset(values["offset"]))

    def parameters(self, arm: ArmParams) -> list[Parameter]:
        # equal offsets on a section's three tendons bend nothing (they change the
        # pretension, which the stiff section hides): a weak prior keeps that direction
        # at zero and its interval honest
        return per_tendon(arm, "offset", "m", 0.0, (-0.02, 0.02), (-0.01, 0.01), 1e-4,
                          prior_sd=0.002)

    def to_block(self, arm: ArmParams, x: np.ndarray) -> Block:
        return {"offset": vector(x)}

    def describe_fields(self, arm: ArmParams, entry: Block) -> dict[str, str]:
        return {"offset_mm": millimetres(entry["offset"])}

    def conceal(self, arm: ArmParams, rng: np.random.Generator, truth: Truth) -> None:
        """One to three tendons off by the path change of a bend of 0.005-0.2 rad at
        their radius (for 4.5 mm: 0.02-0.9 mm), either way."""
        nt = arm.n_tendons
        offset = np.zeros(nt)
        radius = arm.tendon_radii.reshape(-1)
        chosen = rng.choice(nt, size=rng.integers(1, 4), replace=False)
        offset[chosen] = random_signs(rng, chosen.size) * radius[chosen] * np.array(
            [loguniform(rng, 0.005, 0.2) for _ in chosen])
        truth.block[self.name] = {"offset": offset.tolist()}
        truth.recover.update({f"offset_{k}": float(o)
                              for k, o in zip(tendon_suffixes(arm), offset, strict=True)})


EFFECT = ZeroOffset()
