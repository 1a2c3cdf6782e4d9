"""The mismatch doctor's library of candidate effects: the registered effects.

Every effect is one definition in :mod:`tendon_arm_ros.model.effects` (its parameters
with units, bounds and plausible ranges, its residual signature, the assumption of the
paper it breaks, how its fit becomes an ``effects:`` entry, the experiments that tell it
from its rivals).  This module is the doctor's view of that registry: a live mapping,
so an effect registered later is a candidate too.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping

import numpy as np

from ..model.effects import Block, Effect, Parameter, effect_names
from ..model.effects import effect as registered
from ..model.params import ArmParams, ArmParamsError

__all__ = ["EFFECTS", "Block", "Effect", "Parameter", "describe_parameters", "effect",
           "effects_block", "library"]


class _Library(Mapping[str, Effect]):
    """Name -> effect, in the registry's order, as it is now."""

    def __getitem__(self, name: str) -> Effect:
        try:
            return registered(name)
        except ArmParamsError:
            raise KeyError(name) from None

    def __iter__(self) -> Iterator[str]:
        return iter(effect_names())

    def __len__(self) -> int:
        return len(effect_names())


EFFECTS: Mapping[str, Effect] = _Library()


def library() -> tuple[Effect, ...]:
    """Every candidate, in the registry's order."""
    return tuple(EFFECTS.values())


def effect(name: str) -> Effect:
    try:
        return EFFECTS[name]
    except KeyError:
        raise ValueError(f"unknown effect {name!r}; known: {', '.join(EFFECTS)}") from None


def effects_block(arm: ArmParams, fitted: dict[str, np.ndarray]) -> Block:
    """The ``effects:`` block for fitted parameter vectors by effect name."""
    return {name: effect(name).to_block(arm, np.asarray(x, dtype=float))
            for name, x in fitted.items()}


def describe_parameters(arm: ArmParams, name: str, x: np.ndarray) -> str:
    """A short human summary of fitted parameters, e.g. 'linear density [0.05, ...] kg/m'."""
    return effect(name).describe(arm, x)
