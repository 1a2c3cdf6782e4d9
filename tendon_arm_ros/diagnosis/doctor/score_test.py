"""The score (Lagrange-multiplier) test of a candidate against the current model.

The residual sum of squares that one Gauss-Newton step over the current model's
parameters and the candidate's (at their null values, a load along the current
residual's world offset) would remove, written as the change of the same information
criterion a full refit is judged by: cheap enough to rank every remaining candidate
before the best few are refitted jointly.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from ...model.params import ArmParamsError
from .fit_result import Fit
from .problem import FittingProblem

#: the score test's finite-difference step, as a fraction of each parameter's scale
SCORE_STEP = 0.1


def score_candidates(problem: FittingProblem, rows: np.ndarray, candidates: Sequence[str],
                     current: Fit, start_beside: Callable[[str, Fit], np.ndarray]
                     ) -> list[tuple[str, float]]:
    """(name, score) of every one of ``candidates`` not in ``current`` (its fit on
    ``rows``); lower is better.  ``start_beside(name, current)``: the candidate's null
    values beside the current model."""
    n_data = rows.size * problem.recording.n_markers * 3
    out: list[tuple[str, float]] = []
    if current.solution is None:
        return out
    r0 = current.solution.fun[:n_data]
    J0 = current.solution.jac[:n_data]
    rss = float(r0 @ r0)
    n_scalar = current.n_scalar
    for name in candidates:
        if name in current.names or not problem.parameters(name):
            continue
        params = problem.parameters(name)
        x0 = start_beside(name, current)
        lo = np.array([p.bounds[0] for p in params])
        hi = np.array([p.bounds[1] for p in params])
        scale = np.array([p.scale for p in params])
        x0 = np.clip(x0, lo + 0.2 * scale, hi - 0.2 * scale)
        names = [*current.names, name]
        history = current.history or problem.needs_history([name])
        problem.reset_warm_start()
        base = problem.residuals(problem.block(names, np.concatenate([current.x, x0]),
                                               current.choices),
                                 rows, history)
        cols = []
        for j in range(x0.size):
            h = SCORE_STEP * scale[j] * (1.0 if x0[j] + SCORE_STEP * scale[j] <= hi[j] else -1.0)
            z = x0.copy()
            z[j] += h
            try:
                rj = problem.residuals(problem.block(names, np.concatenate([current.x, z]),
                                                     current.choices), rows, history)
            except (ArmParamsError, ValueError, FloatingPointError):
                rj = base
            cols.append((rj - base) / h)
        J = np.concatenate([J0, np.stack(cols, axis=1)], axis=1)
        try:
            step, *_ = np.linalg.lstsq(J, -base, rcond=None)
        except np.linalg.LinAlgError:
            continue
        new = base + J @ step
        drop = max(rss - float(new @ new), 0.0) if np.isfinite(new).all() else 0.0
        score = n_scalar * math.log(max(rss - drop, 1e-300) / max(rss, 1e-300)) \
            + x0.size * math.log(max(n_scalar, 2))
        out.append((name, score))
    return out
