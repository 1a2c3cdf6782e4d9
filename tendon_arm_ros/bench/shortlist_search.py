"""The doctor's older selection, kept as the benchmarks' baseline search strategy.

The shortlist search adds the second effect from the few best single candidates ranked
against the arm file's model (not against the current model), and fits the loads on a
lighter subset of the training rows.  ``tendon-arm diagnose|prove --selection shortlist``
and the diagnosis benchmark run the doctor with it beside the conditional search.
"""

from __future__ import annotations

import math

import numpy as np

from ..diagnosis.doctor import SearchContext, SearchOutcome, fit_single_candidates
from ..diagnosis.doctor.effect_rules import is_load
from ..diagnosis.doctor.samples import draw_rows


class ShortlistSearch:
    """``Doctor(search=ShortlistSearch())``: the selection before the conditional one."""

    fit_samples = 400  # training rows (the conditional search: 200)

    def __init__(self, load_fit_samples: int = 100) -> None:
        self.load_fit_samples = load_fit_samples  # the loads' lighter subset of those rows

    def select(self, context: SearchContext) -> SearchOutcome:
        s, registry = context.settings, context.registry
        light = draw_rows(context.fit_rows, self.load_fit_samples, s.seed + 2)

        def rows_for(names: list[str]) -> np.ndarray:
            if not context.problem.needs_history(names) and any(is_load(n) for n in names):
                return light
            return context.fit_rows

        singles = fit_single_candidates(context, rows_for)
        fit = registry.fit
        accepted = sorted([rid for rid in singles if registry.accepted(rid)],
                          key=lambda rid: fit(rid).heldout_rms_m)
        if not accepted:
            return SearchOutcome(singles, None)
        current = accepted[0]
        while (len(fit(current).names) < s.max_effects
               and fit(current).heldout_rms_m > s.extra_noise_factor * context.noise_floor):
            others = sorted([rid for rid in singles if fit(rid).names[0] not in fit(current).names
                             and math.isfinite(fit(rid).delta_ic)],
                            key=lambda rid: fit(rid).delta_ic)
            best_next = None
            for other in others[:s.second_candidates]:
                names = [*fit(current).names, fit(other).names[0]]
                combination = context.fitter.fit(
                    names, rows_for(names), [np.concatenate([fit(current).x, fit(other).x])])
                rid = registry.add(combination, findable=False)  # fitted once, never reused
                decision = context.judge_against(rid, fit(current), s.extra_noise_factor)
                if decision.accepted and (best_next is None or combination.heldout_rms_m
                                          < fit(best_next).heldout_rms_m):
                    best_next = rid
            if best_next is None:
                break
            current = best_next
        return SearchOutcome(singles, current)
