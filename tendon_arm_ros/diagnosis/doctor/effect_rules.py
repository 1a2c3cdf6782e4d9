"""The doctor's questions to the effect library, one small function each.

No module of the doctor names an effect: where a step treats some effects apart (a
start value, a dead band, a kink at a slack tendon, a rescaling of the arm file, a
readable form of the fitted numbers), it asks the effect's definition
(``model/effects/``) through one of these functions, so that a new effect changes the
doctor by its attributes alone.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ...calibration.uncertainty import Z95
from ...model.effects import terms_of
from ...model.params import ArmParams
from ..effects import EFFECTS, Block

#: the arm file's quantities the final fit calibrates within their tolerance: B of every
#: section and the radius of every tendon
NUISANCE_KINDS = ("B", "r")


def is_load(name: str) -> bool:
    """A load whose shape the model iterates to a fixed point (``Effect.load``): the
    slowest to evaluate, so the shortlist search fits these on a lighter row subset."""
    return bool(EFFECTS[name].load)


def kinks_at_slack(names: Sequence[str]) -> bool:
    """True when ``names`` holds an effect whose correction can make a reading a tension
    below zero (``Effect.makes_slack``): the clipped model then has kinks (local minima;
    a one-sided slope that pins a direction the bending cannot see), and the doctor also
    fits and takes the intervals on the smooth model."""
    return any(EFFECTS[n].makes_slack for n in names)


def corrected_readings(block: Block, tensions: np.ndarray, n_sections: int,
                       time: np.ndarray | None = None) -> np.ndarray:
    """The tensions the sensors' and the recording's effects of ``block`` read from the
    recorded ones (the model's own reading, ``Terms.read``)."""
    return terms_of(block, n_sections).read(tensions, time)


def with_reversal_dead_band(block: Block, dead_band: float) -> Block:
    """``block`` as fitted to a recording whose tension readings carry noise: each effect
    adapts its entry (``Effect.adapt_block``; friction takes ``dead_band`` N as the
    change below which a tension has not reversed)."""
    return {name: EFFECTS[name].adapt_block(entry, tension_noise_dead_band=dead_band)
            if name in EFFECTS else entry for name, entry in block.items()}


def rescales_the_arm_file(name: str) -> bool:
    """An effect that rescales what the arm file states within its tolerance
    (``Effect.rescales_arm_file``): a fit whose every scale is within that tolerance of
    1 is the file's own uncertainty, not missing physics."""
    return bool(EFFECTS[name].rescales_arm_file)


def nuisances_beside(names: Sequence[str]) -> list[str]:
    """The nuisance kinds (``NUISANCE_KINDS``) to calibrate beside a model of ``names``:
    those one of its effects fits already (``Effect.replaces_nuisance``) are left out."""
    taken = {EFFECTS[n].replaces_nuisance for n in names}
    return [kind for kind in NUISANCE_KINDS if kind not in taken]


def start_values(name: str, arm: ArmParams, null_values: np.ndarray,
                 world_offset: np.ndarray | None) -> list[np.ndarray] | None:
    """Starting values of a fit of ``name`` given the unit world offset of the residual
    (``world_offset``; None when the residual shows none): ``Effect.starts``.  None:
    start from ``null_values``."""
    return EFFECTS[name].starts(arm, null_values, world_offset)


def readable_parameters(names: Sequence[str], parameters: dict[str, float],
                        intervals: dict[str, list[float]], correlation: np.ndarray | None
                        ) -> tuple[dict[str, float], dict[str, list[float]]]:
    """The fitted parameters and their 95 % intervals as the report gives them: each
    effect's own reading (``Effect.readable``, e.g. a gravity direction as a tilt and an
    azimuth in degrees), in turn."""
    for name in names:
        before = list(parameters)
        parameters, intervals = EFFECTS[name].readable(parameters, intervals, correlation,
                                                       Z95)
        if list(parameters) != before:
            correlation = None  # the names moved: the correlation's order no longer holds
    return parameters, intervals
