"""The result of fitting a set of effects: a value that is never changed afterwards (a
refit or a calibration is a new :class:`Fit`)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ...model.params import ArmParams
from ..effects import Block


@dataclass(frozen=True, eq=False)
class Fit:
    """One set of effects fitted on the training rows, and its scores.

    ``note`` says why the fit cannot be accepted whatever the data say (implausible
    values, every scale within the arm file's tolerance, a failed fit), "" otherwise.
    ``arm`` and ``calibration`` are set when the final fit calibrated the arm file.
    """

    names: tuple[str, ...]
    parameters: dict[str, float] = field(default_factory=dict)
    intervals: dict[str, list[float]] = field(default_factory=dict)
    train_rms_m: float = math.nan
    heldout_rms_m: float = math.nan
    #: mean squared 3-D error of every held-out pose group (m^2; the significance gate)
    heldout_group_mse: np.ndarray | None = field(default=None, repr=False)
    delta_ic: float = math.nan  # information criterion against the arm file's
    plausible: bool = False
    note: str = ""
    within_tolerance: bool = False  # every scale within the arm file's tolerance
    n_scalar: int = 0  # measured coordinates fitted
    x: np.ndarray | None = field(default=None, repr=False)
    block: Block = field(default_factory=dict, repr=False)
    correlation: np.ndarray | None = field(default=None, repr=False)
    solution: Any = field(default=None, repr=False)  # scipy's result: x, fun, jac, cost
    rows: np.ndarray | None = field(default=None, repr=False)
    history: bool = False  # evaluated on the whole recording in time order
    arm: ArmParams | None = field(default=None, repr=False)  # calibrated (None: the file's)
    calibration: dict[str, list[float]] | None = None  # the nuisances' scales, if calibrated
    #: the alternative each discrete effect of ``names`` was evaluated at (a swapped pair)
    choices: dict[str, Block] = field(default_factory=dict)

    @property
    def label(self) -> str | list[str]:
        """The effect's name, or the list of names of a combination (as reported)."""
        return self.names[0] if len(self.names) == 1 else list(self.names)

    @property
    def failed(self) -> bool:
        return self.solution is None
