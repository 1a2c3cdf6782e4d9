"""Two tendons' columns swapped in the recording: a discrete effect (which pair)."""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from types import MappingProxyType
from typing import Any

import numpy as np

from ..params import ArmParams, ArmParamsError, joint_names
from .base import Block, Effect, Getter, Key, Parameter, Truth
from .terms import InputTerm, Terms


class Swap(InputTerm):
    """Columns ``i`` and ``j`` exchanged (its own inverse), in either domain."""

    def __init__(self, i: int, j: int) -> None:
        self.i, self.j = int(i), int(j)

    def _swapped(self, x: np.ndarray) -> np.ndarray:
        out = np.array(x, dtype=float, copy=True)
        out[..., [self.i, self.j]] = out[..., [self.j, self.i]]
        return out

    def apply(self, x, previous=None, *, displacement=False, series_stiffness=None, time=None):
        return self._swapped(x), None

    def report(self, true, *, displacement=False, time=None):
        return self._swapped(true)


def _tendon_index(value: Any, names: list[str], where: str) -> int:
    if isinstance(value, str):
        name = value if value.startswith("tendon_") else f"tendon_{value}"
        if name in names:
            return names.index(name)
    raise ArmParamsError(f"{where}: expected a tendon name ({names[0]} ... {names[-1]}), "
                         f"got {value!r}")


class TendonSwap(Effect):
    name = "tendon_swap"
    short = "two tendons' columns swapped in the recording"
    keys = (Key("pair", 2, "-", "the two tendons whose columns are exchanged, e.g. "
                                "[tendon_1_2, tendon_2_3]"),)
    summary = ("two tendons' columns exchanged in the recording (a cable, a channel or a "
               "mapping mixed up): each tendon's recorded input drives the other")
    signature = ("whenever one of the two tendons is pulled alone the arm bends toward the "
                 "other's direction (and section): residuals as large as the bend, in the "
                 "poses that use them, nothing elsewhere")
    assumption = "the recording's columns are the tendons they name"
    separates = MappingProxyType({
        "plane_offset": (
            "each tendon pulled alone: a swap bends toward the other tendon's angle (120 deg "
            "or another section away), a plane offset turns every bend of a section by the "
            "same small angle"),
        "load_cell_gain": (
            "each tendon pulled alone: a swap moves the bend to another tendon, a gain error "
            "scales it"),
    })
    headline = "tendons {pair} swapped"
    mechanical = False
    reading = True
    planned = False
    prover_group, prover_rank = "actuation", 4

    def read(self, get: Getter, body: Mapping[str, Any], n: int, where: str) -> dict[str, Any]:
        names = joint_names(n)
        pair = body.get("pair")
        if pair is None:
            raise ArmParamsError(f"{where}: missing key 'pair'")
        if not isinstance(pair, list | tuple) or len(pair) != 2:
            raise ArmParamsError(f"{where}.pair: expected two tendon names, got {pair!r}")
        i, j = (_tendon_index(v, names, f"{where}.pair[{k}]") for k, v in enumerate(pair))
        if i == j:
            raise ArmParamsError(f"{where}.pair: two different tendons, got {pair!r}")
        return {"pair": (min(i, j), max(i, j)), "names": (names[min(i, j)], names[max(i, j)])}

    def body(self, values: Mapping[str, Any]) -> Block:
        return {"pair": list(values["names"])}

    def contribute(self, values: Mapping[str, Any], terms: Terms) -> None:
        terms.recording.append(Swap(*values["pair"]))

    def parameters(self, arm: ArmParams) -> list[Parameter]:
        return []

    def alternatives(self, arm: ArmParams) -> list[Block]:
        """Every pair of tendons (36 for nine), in tendon order."""
        return [{"pair": [a, b]} for a, b in itertools.combinations(arm.joint_names, 2)]

    def to_block(self, arm: ArmParams, x: np.ndarray) -> Block:
        raise ValueError("tendon_swap is discrete: it has no parameters to fit; take one of "
                         "its alternatives(arm)")

    def conceal(self, arm: ArmParams, rng: np.random.Generator, truth: Truth) -> None:
        """A random pair (no number to recover: the verdict names it)."""
        i, j = sorted(int(k) for k in rng.choice(arm.n_tendons, size=2, replace=False))
        truth.block[self.name] = {"pair": [arm.joint_names[i], arm.joint_names[j]]}


EFFECT = TendonSwap()
