"""What a diagnosis knows about the models it tried.

:class:`FitRegistry` keeps, for every set of effects tried, its latest fit and the latest
decision about it, in the order the sets were first tried (the report's order).  A set
fitted again from a better start replaces its fit (and its decision is made again), so
every step that reads a set afterwards sees the better fit.  :class:`WorstGroups` keeps
the worst held-out groups' RMS of every fit it was asked for.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np

from .fit_result import Fit
from .problem import FittingProblem
from .rules import Decision

#: a record of the registry: an index, in the order the sets of effects were first tried
RecordId = int


class FitRegistry:
    def __init__(self) -> None:
        self._fits: list[Fit] = []
        self._decisions: list[Decision | None] = []
        self._by_effects: dict[frozenset[str], RecordId] = {}

    def add(self, fit: Fit, findable: bool = True) -> RecordId:
        """Record a newly tried set of effects.  ``findable``: :meth:`find` returns it
        (a search that reuses its fits); a search that does not keeps its own."""
        key = frozenset(fit.names)
        if findable and key in self._by_effects:
            raise ValueError(f"{'+'.join(fit.names)} is recorded already: replace() it")
        self._fits.append(fit)
        self._decisions.append(None)
        rid = len(self._fits) - 1
        if findable:
            self._by_effects[key] = rid
        return rid

    def find(self, names: Iterable[str]) -> RecordId | None:
        """The record of the set of effects ``names`` (any order), if tried."""
        return self._by_effects.get(frozenset(names))

    def fit(self, rid: RecordId) -> Fit:
        return self._fits[rid]

    def decision(self, rid: RecordId) -> Decision | None:
        """The latest decision about the record's fit (None: never judged)."""
        return self._decisions[rid]

    def accepted(self, rid: RecordId) -> bool:
        decision = self._decisions[rid]
        return decision is not None and decision.accepted

    def reason(self, rid: RecordId) -> str:
        """The latest decision's reason, or the fit's own note when never judged."""
        decision = self._decisions[rid]
        return self._fits[rid].note if decision is None else decision.reason

    def decide(self, rid: RecordId, decision: Decision) -> None:
        self._decisions[rid] = decision

    def replace(self, rid: RecordId, fit: Fit) -> None:
        """A better fit of the record's set of effects; its decision is to be made again
        (until then the reason is the new fit's note)."""
        self._fits[rid] = fit
        self._decisions[rid] = None

    def records(self) -> list[RecordId]:
        """Every record, in the order first tried."""
        return list(range(len(self._fits)))


class WorstGroups:
    """The pooled held-out RMS of the worst share of the held-out pose groups under a
    fit's model, computed once per model (its block, arm and history: a fit whose
    intervals alone changed keeps the value; a refit or a calibrated arm is computed
    anew).  The arm file's model (``None``), and a model without a finite value, are
    computed every time they are asked for."""

    def __init__(self, problem: FittingProblem, test_rows: np.ndarray,
                 groups: np.ndarray) -> None:
        self.problem = problem
        self.test_rows = test_rows
        self.groups = groups
        self._known: dict[tuple[int, int, bool], tuple[Fit, float]] = {}

    @staticmethod
    def _model(fit: Fit) -> tuple[int, int, bool]:
        return id(fit.block), id(fit.arm), fit.history

    def __call__(self, fit: Fit | None) -> float:
        if fit is not None and self._model(fit) in self._known:
            return self._known[self._model(fit)][1]
        block, history, arm = ({}, False, None) if fit is None else \
            (fit.block, fit.history, fit.arm)
        worst = self.problem.worst_groups_rms(block, history, arm, self.test_rows, self.groups)
        if fit is not None and math.isfinite(worst):
            self._known[self._model(fit)] = (fit, worst)  # the fit keeps the ids taken
        return worst

    def carry(self, old: Fit, new: Fit) -> None:
        """``new`` keeps ``old``'s value, when one was computed: the chosen model refitted
        past the slack clip, whose values moved to a nearby, lower minimum."""
        if self._model(old) in self._known:
            self._known[self._model(new)] = (new, self._known[self._model(old)][1])
