"""Fitting a set of effects: bounded least squares on the training rows, an immutable result.

:class:`EffectFitter` fits the parameters of a model of some effects (a candidate or a
combination) with its own forward-difference Jacobian, scores the result on the
held-out rows and by the information criterion, and returns a
:class:`~.fit_result.Fit`.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import Any

import numpy as np
from scipy.optimize import OptimizeResult

from ...model.params import ArmParamsError
from ..effects import Block
from .effect_rules import corrected_readings, kinks_at_slack
from .fit_result import Fit
from .intervals import cluster_robust_intervals, slack_free_intervals
from .problem import FittingProblem
from .rules import within_tolerance

#: forward-difference step of the fits' Jacobian, as a fraction of each parameter's scale
#: (or of its value, when larger): large against the load fixed point's 1e-10 m stop,
#: small against the curvature of the fit over one scale
FD_STEP = 1e-4
#: starts fitted at most; more are screened by their cost where they start
FITTED_STARTS = 2


def slack_corrected(problem: FittingProblem, block: Block, rows: np.ndarray) -> bool:
    """True when a load-cell correction in ``block`` makes some reading of ``rows`` a
    tension below zero (which the model clips: a slack tendon)."""
    rec = problem.recording
    return bool(np.any(corrected_readings(block, rec.tensions, problem.arm.n_sections,
                                          rec.time)[rows] < 0.0))


class EffectFitter:
    """Fits models of named effects on ``problem``, scores them on ``test_rows``.

    ``noise_floor``: 3-D RMS of the marker noise (the priors' and robust loss' unit);
    ``groups``: the pose group of every sample (intervals); ``arm_tolerance``: the arm
    file's relative uncertainty (a rescaling within it is no finding).
    """

    def __init__(self, problem: FittingProblem, test_rows: np.ndarray, groups: np.ndarray,
                 noise_floor: float, arm_tolerance: float,
                 say: Callable[[str], None] = lambda msg: None) -> None:
        self.problem = problem
        self.test_rows = test_rows
        self.groups = groups
        self.noise_floor = noise_floor
        self.arm_tolerance = arm_tolerance
        self.say = say

    def fit(self, names: Sequence[str], rows: np.ndarray,
            starts: Sequence[np.ndarray] | None = None, continuation: bool = False,
            choices: dict[str, Block] | None = None) -> Fit:
        """Fit the effects ``names`` on ``rows`` from every start (the null values by
        default), keep the lowest cost.  ``continuation``: when the fit leaves a tendon
        slack under effects that kink there, also go through the smooth problem's
        minimum (see :func:`~.effect_rules.kinks_at_slack`).

        A discrete effect (``Effect.alternatives``: a swapped pair of tendons) has
        nothing to fit: every alternative is tried with the other effects fitted beside
        it (``choices`` fixes them instead), the lowest cost is kept, and the
        information criterion is charged ``2 log K`` for the choice among ``K``."""
        names = tuple(names)
        discrete = [n for n in names if self.problem.alternatives(n) is not None
                    and n not in (choices or {})]
        if discrete:
            return self._fit_alternatives(names, rows, discrete, starts, continuation,
                                          dict(choices or {}))
        return self._fit(names, rows, starts, continuation, dict(choices or {}))

    def _fit_alternatives(self, names: tuple[str, ...], rows: np.ndarray,
                          discrete: list[str], starts: Sequence[np.ndarray] | None,
                          continuation: bool, choices: dict[str, Block]) -> Fit:
        options = [self.problem.alternatives(n) or [] for n in discrete]
        best: Fit | None = None
        for combo in itertools.product(*options):
            fit = self._fit(names, rows, starts, continuation,
                            {**choices, **dict(zip(discrete, combo, strict=True))})
            if not fit.failed and (best is None or fit.solution.cost < best.solution.cost):
                best = fit
        if best is None:
            return Fit(names, note="the fit failed (see the log)")
        penalty = 2.0 * sum(math.log(max(len(o), 1)) for o in options)
        return replace(best, delta_ic=best.delta_ic + penalty)

    def _fit(self, names: tuple[str, ...], rows: np.ndarray,
             starts: Sequence[np.ndarray] | None, continuation: bool,
             choices: dict[str, Block]) -> Fit:
        from scipy.optimize import least_squares

        problem = self.problem
        params = [p for n in names for p in problem.parameters(n)]
        history = problem.needs_history(names)
        lo = np.array([p.bounds[0] for p in params])
        hi = np.array([p.bounds[1] for p in params])
        scale = np.array([p.scale for p in params])
        x0_default = np.array([p.initial for p in params])
        if starts is None:
            starts = [x0_default]
        n_scalar = problem.n_scalar(rows)
        prior_sd = np.array([p.prior_sd or 0.0 for p in params])
        prior = np.flatnonzero(prior_sd > 0)
        sigma = self.noise_floor / math.sqrt(3.0)

        def fun(z: np.ndarray, smooth: bool) -> np.ndarray:
            r = problem.residuals(problem.block(names, z, choices), rows, history,
                                  smooth=smooth)
            if prior.size:  # priors in units of the per-coordinate noise
                r = np.concatenate([r, sigma * (z[prior] - x0_default[prior])
                                    / prior_sd[prior]])
            return r

        def solve(x0: np.ndarray, smooth: bool = False) -> Any:
            last: dict[str, np.ndarray] = {}

            def fun_kept(z: np.ndarray) -> np.ndarray:
                last["z"], last["r"] = z.copy(), fun(z, smooth)
                return last["r"]

            def jac(z: np.ndarray) -> np.ndarray:
                # a step set by each parameter's scale: scipy's diff_step is relative to
                # |x|, which gives a parameter on or near zero a column of rounding noise
                r0 = last["r"] if "z" in last and np.array_equal(last["z"], z) \
                    else fun(z, smooth)
                h = FD_STEP * np.maximum(scale, np.abs(z))
                h = np.where(z + h <= hi, h, -h)  # inside the bounds
                J = np.empty((r0.size, z.size))
                for j in range(z.size):
                    zj = z.copy()
                    zj[j] += h[j]
                    J[:, j] = (fun(zj, smooth) - r0) / h[j]
                return J

            problem.reset_warm_start()
            if not params:  # every effect discrete: nothing to fit, one evaluation
                try:
                    r = fun(x0, smooth)
                except (ArmParamsError, ValueError, FloatingPointError) as exc:
                    self.say(f"  evaluation of {'+'.join(names)} failed: {exc}")
                    return None
                return OptimizeResult(x=x0, fun=r, jac=np.zeros((r.size, 0)),
                                      cost=0.5 * float(r @ r))
            # off a bound: trf's bound scaling stalls a start sitting on one
            x0 = np.clip(x0, lo + 0.2 * scale, hi - 0.2 * scale)
            try:
                return least_squares(fun_kept, x0, jac=jac, bounds=(lo, hi), x_scale=scale,
                                     method="trf", loss=problem.loss, f_scale=3.0 * sigma,
                                     max_nfev=60 * (len(params) + 1),
                                     xtol=1e-10, ftol=1e-10)
            except (ArmParamsError, ValueError, FloatingPointError) as exc:
                self.say(f"  fit of {'+'.join(names)} failed from {x0}: {exc}")
                return None

        if len(starts) > FITTED_STARTS:
            starts = self._screened(starts, fun, lo, hi, scale)
        best = None
        for x0 in starts:
            sol = solve(x0)
            if sol is not None and (best is None or sol.cost < best.cost):
                best = sol
        if continuation and best is not None and kinks_at_slack(names) \
                and slack_corrected(problem, problem.block(names, best.x, choices), rows):
            # the slack clip kinks the landscape into local minima; the smooth model agrees
            # with it at the truth and has no kinks: its minimum is one more start
            smooth = solve(best.x, smooth=True)
            sol = solve(smooth.x) if smooth is not None else None
            if sol is not None and sol.cost < best.cost:
                best = sol
        if best is None:
            return Fit(names, note="the fit failed (see the log)")
        x = best.x
        block = problem.block(names, x, choices)
        n_data = best.fun.size - prior.size
        r_data = problem.residuals(block, rows, history) if problem.loss != "linear" \
            else best.fun[:n_data]
        rss = float(r_data @ r_data)
        train_rms = math.sqrt(rss / max(n_scalar / 3, 1))
        heldout, group_mse = problem.heldout_scores(block, history, None, self.test_rows,
                                                    self.groups)
        ic = n_scalar * math.log(max(rss, 1e-300) / n_scalar) + len(params) * math.log(n_scalar)
        base_ic = problem.baseline_ic(rows)
        if params:
            plain = cluster_robust_intervals(best.jac, best.fun, self.groups[rows],
                                             problem.recording.n_markers)
            half, correlation = plain.half_widths, plain.correlation
        else:
            half, correlation = np.zeros(0), np.eye(0)
        if kinks_at_slack(names):
            smooth = slack_free_intervals(problem, names, x, best.fun, best.jac, rows,
                                          history, scale, self.groups[rows], choices)
            half = np.maximum(half, smooth.half_widths)
            correlation = smooth.correlation if smooth.correlation is not None \
                else correlation
        par = {p.name: float(v) for p, v in zip(params, x, strict=True)}
        ints = {p.name: [float(v - h), float(v + h)]
                for p, v, h in zip(params, x, half, strict=True)}
        implausible = [p.name for p, v in zip(params, x, strict=True)
                       if not p.plausible[0] <= v <= p.plausible[1]]
        note = f"implausible fitted value(s): {', '.join(implausible)}" if implausible else ""
        within = within_tolerance(names, x, self.arm_tolerance,
                                  lambda n: problem.parameter_slice(names, n))
        if within:
            note = "; ".join([note] if note else []) + (
                f"every fitted scale of {', '.join(within)} is within the arm file's "
                f"tolerance (1 +- {self.arm_tolerance:g}): the file's own uncertainty")
        return Fit(names, par, ints, train_rms, heldout, group_mse, ic - base_ic,
                   plausible=not implausible and not within, note=note,
                   within_tolerance=bool(within) and len(within) == len(names),
                   n_scalar=n_scalar, x=x, block=block,
                   correlation=np.eye(len(params)) if correlation is None else correlation,
                   solution=best, rows=rows, history=history, choices=choices)

    def _screened(self, starts: Sequence[np.ndarray], fun: Callable[..., np.ndarray],
                  lo: np.ndarray, hi: np.ndarray, scale: np.ndarray) -> list[np.ndarray]:
        """The ``FITTED_STARTS`` starts of lowest cost where they start (one evaluation
        each instead of a fit each: a gravity fit has a start per way an arm can hang)."""
        costs = []
        for x0 in starts:
            self.problem.reset_warm_start()
            try:
                r = fun(np.clip(x0, lo + 0.2 * scale, hi - 0.2 * scale), False)
                costs.append(float(r @ r))
            except (ArmParamsError, ValueError, FloatingPointError):
                costs.append(math.inf)
        order = np.argsort(costs, kind="stable")[:FITTED_STARTS]
        return [starts[i] for i in sorted(order)]

    def refit_past_the_slack_clip(self, fit: Fit) -> Fit:
        """``fit`` refitted through the smooth problem when it has effects that kink at a
        slack tendon and leaves some tendon slack; the refit's values replace the fit's
        when they are the better minimum (the criterion stays the one it was chosen on).
        For the chosen model only: in every fit of the search it would cost several
        times over, and a local minimum there moves the values, not the verdict."""
        if not kinks_at_slack(fit.names) or fit.x is None or fit.solution is None \
                or not slack_corrected(self.problem, fit.block, fit.rows):
            return fit  # no tendon slack: no kink, and the fit it would repeat is this one
        refit = self.fit(fit.names, fit.rows, [fit.x], continuation=True,
                         choices=fit.choices)
        if refit.solution is None or not refit.solution.cost < fit.solution.cost * (1.0 - 1e-9):
            return fit
        self.say(f"  {'+'.join(fit.names)}: a lower minimum past the slack clip "
                 f"(cost {fit.solution.cost:.4g} -> {refit.solution.cost:.4g})")
        return replace(fit, parameters=refit.parameters, intervals=refit.intervals,
                       train_rms_m=refit.train_rms_m, heldout_rms_m=refit.heldout_rms_m,
                       heldout_group_mse=refit.heldout_group_mse,
                       x=refit.x, block=refit.block, solution=refit.solution,
                       correlation=refit.correlation)

