"""The search: from the candidates fitted alone to the chosen model.

Every candidate is first fitted alone and judged against the arm file's model
(:func:`fit_single_candidates`).  :class:`ConditionalSearch` then adds one effect at a
time while the model still misses, each step scoring every remaining candidate against
the *current* model (:mod:`.score_test`), refitting the best few jointly and judging the
addition against the model before it, with a second look: a beam over near-tied first
picks, a backward pass that drops an effect the addition made unneeded, and a refit of
what remains when a rescaling of the arm file in a combination falls back inside the
file's tolerance.  Every fit goes into the diagnosis' :class:`~.registry.FitRegistry`, one
record per set of effects, which the search reuses and the report reads.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np

from .effect_rules import start_values
from .fit_result import Fit
from .fitting import EffectFitter
from .problem import FittingProblem
from .registry import FitRegistry, RecordId, WorstGroups
from .rules import Decision, Rules, decide, passes_if_plausible, within_tolerance
from .score_test import score_candidates
from .settings import DoctorSettings

#: first picks within this factor of the best held-out RMS are followed (the beam)
BEAM_REACH = 1.25
#: how strongly the residual's mean must point one way to be a world offset
WORLD_OFFSET_SHARE = 0.3


@dataclass(frozen=True)
class SearchOutcome:
    singles: list[RecordId]  # every candidate fitted alone, in the candidates' order
    chosen: RecordId | None  # the chosen model (None: no model clears the tests)


@dataclass
class SearchContext:
    """Everything a search strategy reads and records: the settings, the fitting problem
    and its fitter, the registry of fits and decisions, the yardsticks."""

    settings: DoctorSettings
    problem: FittingProblem
    fitter: EffectFitter
    registry: FitRegistry
    worst_groups: WorstGroups
    fit_rows: np.ndarray
    noise_floor: float
    baseline_heldout: float
    baseline_offset: np.ndarray | None  # unit world offset of the arm file's residual
    #: the arm file's mean squared error per held-out pose group (the significance gate)
    baseline_group_mse: np.ndarray | None = None

    def say(self, msg: str) -> None:
        self.settings.say(msg)

    def fit_of(self, rid: RecordId) -> Fit:
        return self.registry.fit(rid)

    def rules(self, noise_factor: float | None = None) -> Rules:
        rules = self.settings.rules
        return rules if noise_factor is None else replace(rules, noise_factor=noise_factor)

    # ------------------------------------------------------------ decisions
    def judge_against_baseline(self, rid: RecordId, within_tolerance: Fit | None = None
                               ) -> Decision:
        """Judge the record against the arm file's model (or a model with its criterion
        and the held-out errors of ``within_tolerance``, the file rescaled within its
        tolerance) and record the decision."""
        held, groups = (self.baseline_heldout, self.baseline_group_mse) \
            if within_tolerance is None else (within_tolerance.heldout_rms_m,
                                              within_tolerance.heldout_group_mse)
        decision = decide(self.fit_of(rid), None, held, self.noise_floor, self.rules(),
                          self.registry.reason(rid), groups)
        self.registry.decide(rid, decision)
        return decision

    def judge_against(self, rid: RecordId, reference: Fit, noise_factor: float) -> Decision:
        """Judge the record against the model ``reference`` and record the decision."""
        decision = decide(self.fit_of(rid), reference, reference.heldout_rms_m,
                          self.noise_floor, self.rules(noise_factor), self.registry.reason(rid))
        self.registry.decide(rid, decision)
        return decision

    # ------------------------------------------------------------ starts
    def world_offset(self, fit: Fit) -> np.ndarray | None:
        """Unit mean residual vector (measured - model) of ``fit`` on the training rows,
        when it holds a sizeable share of the residual; else None."""
        rows = self.fit_rows
        r = -(self.problem.residuals(fit.block, rows, fit.history).reshape(rows.size, -1, 3))
        seen = np.all(self.problem.recording.visible()[rows][..., None], axis=-1)
        v = r[seen] if seen.any() else r.reshape(-1, 3)
        mean = v.mean(axis=0)
        share = float(mean @ mean / max(np.mean(np.sum(v ** 2, axis=1)), 1e-300))
        if share > WORLD_OFFSET_SHARE and np.linalg.norm(mean) > 0:
            return mean / np.linalg.norm(mean)
        return None

    def starts_alone(self, name: str, world_offset: np.ndarray | None = None
                     ) -> list[np.ndarray] | None:
        """Starting values of ``name`` alone (None: its null values); a load starts
        along ``world_offset``, the arm file's residual's by default."""
        offset = self.baseline_offset if world_offset is None else world_offset
        starts = start_values(name, self.problem.arm, self.problem.null_values(name), offset)
        limit = self.settings.max_starts
        return starts[:limit] if starts is not None and limit is not None else starts

    def start_beside(self, name: str, current: Fit) -> np.ndarray:
        """Starting values of ``name`` added to ``current`` (a load along the current
        residual's world offset)."""
        starts = self.starts_alone(name, self.world_offset(current))
        return starts[0] if starts else self.problem.null_values(name)


def fit_single_candidates(context: SearchContext,
                          rows_for: Callable[[list[str]], np.ndarray] | None = None
                          ) -> list[RecordId]:
    """Every candidate fitted alone (``rows_for(names)``: its training rows, the
    context's by default) and judged against the arm file's model; then against the
    arm file's tolerance (:func:`judge_against_tolerance`)."""
    singles: list[RecordId] = []
    for name in context.settings.candidates:
        # nothing to fit and nothing to choose (an effect without parameters on this arm);
        # a discrete effect (a swapped pair) has no parameters but its alternatives
        if not context.problem.parameters(name) and context.problem.alternatives(name) is None:
            continue
        t0 = time.perf_counter()
        rows = context.fit_rows if rows_for is None else rows_for([name])
        rid = context.registry.add(context.fitter.fit([name], rows, context.starts_alone(name)))
        decision = context.judge_against_baseline(rid)
        singles.append(rid)
        f = context.fit_of(rid)
        context.say(f"  {name:22s} held-out {f.heldout_rms_m * 1e3:8.3f} mm  dIC "
                    f"{f.delta_ic:+10.1f}  {'ACCEPT' if decision.accepted else 'reject'}  "
                    f"({time.perf_counter() - t0:.1f} s)")
    judge_against_tolerance(context, singles)
    return singles


def judge_against_tolerance(context: SearchContext, singles: Sequence[RecordId]) -> None:
    """What the arm file's own tolerance explains is no finding: when a scale kept within
    it (B, a radius, a gain) fits the held-out poses better than the arm file, every
    accepted candidate is judged against that fit instead of the arm file."""
    registry = context.registry
    tolerated = [rid for rid in singles if registry.fit(rid).within_tolerance
                 and math.isfinite(registry.fit(rid).heldout_rms_m)]
    if not tolerated:
        return
    best = registry.fit(min(tolerated, key=lambda rid: registry.fit(rid).heldout_rms_m))
    if best.heldout_rms_m >= context.baseline_heldout:
        return
    context.say(f"  the arm file's tolerance ({best.label} within 1 +- "
                f"{context.settings.arm_tolerance:g}) reaches {best.heldout_rms_m * 1e3:.3f} "
                "mm: the reference for every candidate")
    for rid in singles:
        if registry.fit(rid).within_tolerance or not registry.accepted(rid):
            continue
        decision = context.judge_against_baseline(rid, best)
        if not decision.accepted:
            registry.decide(rid, Decision(False, decision.reason + (
                f" (against {best.label} within the arm file's tolerance, "
                f"{best.heldout_rms_m * 1e3:.2f} mm)")))


class ConditionalSearch:
    """Forward selection conditional on the current model, with a second look (the
    module docstring).  Its options are the settings' (``max_effects``,
    ``second_candidates``, ``beam_width``, ``extra_noise_factor``,
    ``concentrated_factor``)."""

    fit_samples = 200  # one yardstick: every candidate and combination on these rows

    def select(self, context: SearchContext) -> SearchOutcome:
        singles = fit_single_candidates(context)
        return SearchOutcome(singles, _ConditionalRun(context).run(singles))


class _ConditionalRun:
    """One run of the conditional search over one diagnosis' registry."""

    def __init__(self, context: SearchContext) -> None:
        self.context = context
        self.registry = context.registry
        self.settings = context.settings

    def fit(self, rid: RecordId) -> Fit:
        return self.registry.fit(rid)

    def heldout(self, rid: RecordId) -> float:
        return self.registry.fit(rid).heldout_rms_m

    def still_misses(self, rid: RecordId) -> bool:
        """The model misses by more than the floor allows, overall or on its worst
        held-out groups (a mismatch confined to part of the recording)."""
        floor, s = self.context.noise_floor, self.settings
        return self.heldout(rid) > s.extra_noise_factor * floor \
            or self.context.worst_groups(self.fit(rid)) > s.concentrated_factor * floor

    def fit_new(self, names: Sequence[str], start: np.ndarray) -> RecordId:
        """Fit and record a set of effects tried for the first time."""
        fit = self.context.fitter.fit(names, self.context.fit_rows, [start])
        return self.registry.add(fit)

    def run(self, singles: Sequence[RecordId]) -> RecordId | None:
        context, registry, s = self.context, self.registry, self.settings
        accepted = sorted([rid for rid in singles if registry.accepted(rid)], key=self.heldout)
        # a candidate that fails only the plausibility gate may be compensating for a
        # second effect (a radius scale of 2 standing in for the coupling rule): it may
        # start a path, but the model a path ends in must be plausible
        provisional = [rid for rid in singles if not registry.accepted(rid)
                       and not self.fit(rid).plausible and not self.fit(rid).within_tolerance
                       and passes_if_plausible(self.fit(rid), context.baseline_heldout,
                                               context.noise_floor, s.rules,
                                               context.baseline_group_mse)]
        starts = sorted(accepted + provisional, key=self.heldout)
        if not starts:
            return None
        # the beam: the first pick and every near-tie of it (an effect imitating a bigger
        # one can beat the true one on its own by a little)
        lead = self.heldout(starts[0])
        beam = [rid for rid in starts[:s.beam_width] if self.heldout(rid) <= BEAM_REACH * lead]
        if accepted and accepted[0] not in beam:
            beam.append(accepted[0])
        finals: list[RecordId] = []
        for start in beam:
            current, seen = start, {frozenset(self.fit(start).names)}
            while len(self.fit(current).names) < s.max_effects and self.still_misses(current):
                nxt = self.forward_step(current)
                if nxt is None:
                    break
                nxt = self.backward_step(nxt)
                key = frozenset(self.fit(nxt).names)
                if key in seen:
                    current = nxt
                    break
                seen.add(key)
                current = nxt
            if self.fit(current).plausible:
                finals.append(current)
        if not finals:
            return None
        best = min(self.heldout(rid) for rid in finals)
        close = [rid for rid in finals if self.heldout(rid) <= (1.0 + 0.5 * s.min_gain) * best]
        return min(close, key=lambda rid: (len(self.fit(rid).names), self.fit(rid).delta_ic))

    def forward_step(self, current: RecordId) -> RecordId | None:
        """Score every remaining candidate against ``current`` (score test), refit the
        best ``second_candidates`` jointly, and return the best accepted addition."""
        context, registry, s = self.context, self.registry, self.settings
        floor = context.noise_floor
        now = self.fit(current)
        scores = score_candidates(context.problem, context.fit_rows, s.candidates, now,
                                  context.start_beside)
        if not scores:
            return None
        ranked = sorted(scores, key=lambda kv: kv[1])
        context.say("  score test vs " + "+".join(now.names) + ": " + ", ".join(
            f"{n} {v:+.0f}" for n, v in ranked[:6]))
        best: RecordId | None = None
        # the search goes on past a model within the floor overall when its worst held-out
        # groups are not; the addition's noise gate then agrees, or every find is refused
        concentrated = context.worst_groups(now) > s.concentrated_factor * floor
        gate = 0.0 if concentrated else s.extra_noise_factor
        for name, _score in ranked[:s.second_candidates]:
            now = self.fit(current)
            names = [*now.names, name]
            rid = registry.find(names)
            if rid is None:
                rid = self.fit_new(names, np.concatenate([now.x, context.start_beside(name, now)]))
            decision = context.judge_against(rid, self.fit(current), gate)
            context.say(f"  {'+'.join(names):30s} held-out {self.heldout(rid) * 1e3:8.3f} mm  "
                        f"{'ACCEPT' if decision.accepted else 'reject'}")
            if not decision.accepted:
                rid = self.second_look(rid)
                if rid is None or self.heldout(rid) >= self.heldout(current):
                    continue
            if registry.accepted(rid) and (best is None or self.heldout(rid) < self.heldout(best)):
                best = rid
        return best

    def second_look(self, rid: RecordId) -> RecordId | None:
        """A second look at a refused combination one of whose rescalings of the arm
        file fell back inside the file's tolerance (a radius scale that imitated part of
        an EI taper goes back to 1 once the taper is in the model): the rest is refitted
        alone from the combination's values, since its own fit from the null values can
        end in another minimum; the better of the rest's two fits is kept, judged
        against the arm file."""
        context, registry = self.context, self.registry
        combination = self.fit(rid)
        collapsed = self.collapsed_rescalings(combination)
        rest = [n for n in combination.names if n not in collapsed]
        if not collapsed or not rest:
            return None
        start = np.concatenate([combination.x[context.problem.parameter_slice(
            combination.names, n)] for n in rest])
        refit = context.fitter.fit(rest, context.fit_rows, [start])
        if not math.isfinite(refit.heldout_rms_m):
            return None
        old = registry.find(rest)
        if old is not None and self.fit(old).solution is not None \
                and refit.solution is not None \
                and not refit.solution.cost < self.fit(old).solution.cost:
            return None  # the fit it has is as good: nothing new to look at
        if old is None:
            old = registry.add(refit)
        else:  # one record per set of effects: the better fit replaces the first
            registry.replace(old, refit)
        decision = context.judge_against_baseline(old)
        context.say(f"  second look: {'+'.join(collapsed)} back inside the file's tolerance; "
                    f"{'+'.join(rest)} refitted from there: held-out "
                    f"{self.heldout(old) * 1e3:.3f} mm  "
                    f"{'ACCEPT' if decision.accepted else 'reject'}")
        return old

    def collapsed_rescalings(self, fit: Fit) -> list[str]:
        """The effects of a combination that rescale the arm file and whose every fitted
        scale fell back inside its tolerance: with the rest in the model, not needed."""
        if fit.x is None or len(fit.names) < 2:
            return []
        return within_tolerance(fit.names, fit.x, self.settings.arm_tolerance,
                                lambda n: self.context.problem.parameter_slice(fit.names, n))

    def backward_step(self, rid: RecordId) -> RecordId:
        """After an addition, drop every earlier effect the model no longer needs: an
        effect stays only if adding it back to the rest clears the tests."""
        context, registry, s = self.context, self.registry, self.settings
        current = rid
        for name in list(self.fit(current).names[:-1]):
            now = self.fit(current)
            if len(now.names) < 2:
                break
            rest = [n for n in now.names if n != name]
            reduced = registry.find(rest)
            if reduced is None:
                reduced = self.fit_new(rest, np.concatenate([
                    now.x[context.problem.parameter_slice(now.names, n)] for n in rest]))
            smaller = self.fit(reduced)
            # the model with ``name`` judged against the one without it (a trial decision,
            # not recorded: the record's own decision is the one against its reference)
            keeps = decide(now, smaller, smaller.heldout_rms_m, context.noise_floor,
                           context.rules(s.extra_noise_factor), "").accepted
            if not keeps and math.isfinite(smaller.heldout_rms_m) and smaller.plausible:
                context.say(f"  backward: {name} no longer needed with {'+'.join(rest)}")
                current = reduced
        return current
