"""The doctor's options, checked once: one frozen value that every step reads."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

from ...model.augmented import EFFECT_NAMES
from ..effects import effect
from .rules import Rules

#: the default relative uncertainty of the arm file's B and tendon radii
ARM_TOLERANCE = 0.005
LOSSES = ("linear", "soft_l1", "huber", "cauchy", "arctan")


class SearchStrategy(Protocol):
    """How a diagnosis goes from the candidates to the chosen model (the conditional
    search, ``search.ConditionalSearch``, by default; the benchmarks keep the older
    shortlist).  A strategy holds no state of a diagnosis: ``select`` gets it all in
    ``context`` (a ``search.SearchContext``), records every fit and decision in its
    registry and returns a ``search.SearchOutcome``."""

    #: training rows every candidate is fitted on, unless ``max_fit_samples`` says
    fit_samples: int

    def select(self, context: Any) -> Any:
        """Fit the candidates alone, then search; the single candidates' records and
        the chosen model's (None: no model clears the tests)."""


@dataclass(frozen=True)
class DoctorSettings:
    """Every option of a diagnosis; the defaults are what ``tendon-arm diagnose`` uses."""

    candidates: tuple[str, ...] = EFFECT_NAMES  # the effects to try
    holdout_fraction: float = 0.3  # share of the pose groups held out
    seed: int = 0  # of the held-out split and the training rows
    max_effects: int = 2  # largest combination the search builds
    min_gain: float = 0.1  # the gates (rules.Rules)
    min_explained: float = 0.3
    ic_threshold: float = 10.0
    noise_factor: float = 1.25
    # None: the relative gates; a level: the paired test over held-out groups instead
    significance: float | None = None
    noise_floor_m: float | None = None  # None: measured from the recording
    max_fit_samples: int | None = None  # training rows (None: the search's own number)
    arm_tolerance: float = ARM_TOLERANCE  # relative uncertainty of B and the tendon radii
    extra_noise_factor: float = 1.5  # an addition is looked for above this x the floor
    settle: bool = True  # use the settled second half of every hold
    loss: str = "linear"  # 'soft_l1' etc. for sessions with transients (scale: 3 sigma)
    second_candidates: int = 3  # joint refits per step of the search
    progress: Callable[[str], None] | None = None  # receives a line per step
    search: SearchStrategy | None = None  # None: the conditional search
    beam_width: int = 3  # first picks the conditional search follows
    explain_factor: float = 1.5  # final held-out above this x the floor: not all explained
    concentrated_factor: float = 2.0  # the same for the worst held-out groups
    # at most this many of an effect's starting points (Effect.starts, in its order: a
    # gravity fit starts along the residual's direction, then hanging, upright, lying);
    # None: all.  Each start of a load is a whole fit: a budget for slow recordings
    max_starts: int | None = None

    def __post_init__(self) -> None:
        names = tuple(self.candidates if self.candidates is not None else EFFECT_NAMES)
        for name in names:
            effect(name)  # a clear error for an unknown name
        if len(set(names)) != len(names):
            raise ValueError(f"candidates name an effect twice: {', '.join(names)}")
        object.__setattr__(self, "candidates", names)
        if not (math.isfinite(self.arm_tolerance) and 0.0 <= self.arm_tolerance < 1.0):
            raise ValueError("arm_tolerance must be a relative uncertainty in [0, 1) "
                             f"(0.005: B and the tendon radii known to 0.5 %), got "
                             f"{self.arm_tolerance!r}")
        if not 0.0 < self.holdout_fraction < 1.0:
            raise ValueError(f"holdout_fraction must be in (0, 1), got {self.holdout_fraction!r}")
        if self.max_starts is not None and self.max_starts < 1:
            raise ValueError(f"max_starts must be at least 1, got {self.max_starts!r}")
        for name in ("max_effects", "second_candidates", "beam_width"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be at least 1, got {getattr(self, name)!r}")
        if self.max_fit_samples is not None and self.max_fit_samples < 1:
            raise ValueError(f"max_fit_samples must be at least 1, got {self.max_fit_samples!r}")
        if self.loss not in LOSSES:
            raise ValueError(f"loss must be one of {', '.join(LOSSES)}, got {self.loss!r}")
        if self.significance is not None and not 0.0 < self.significance < 0.5:
            raise ValueError("significance must be a one-sided test level in (0, 0.5) "
                             f"(0.01), or None for the relative gates; got "
                             f"{self.significance!r}")
        if self.noise_floor_m is not None and not self.noise_floor_m > 0:
            raise ValueError(f"noise_floor_m must be positive, got {self.noise_floor_m!r}")

    @property
    def rules(self) -> Rules:
        """The gates against the arm file's model."""
        return Rules(self.min_gain, self.min_explained, self.ic_threshold, self.noise_factor,
                     self.significance)

    def say(self, msg: str) -> None:
        if self.progress:
            self.progress(msg)

