"""95 % Wald intervals of a fit, robust to residuals correlated within a pose group.

The half-width of every parameter is the larger of the plain Jacobian covariance and the
cluster-robust ("sandwich") one over pose groups; the correlation returned beside it is
the plain covariance's (a reading of one parameter through another, e.g. a gravity
direction as angles, needs it).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from ...calibration.uncertainty import Z95, covariance_from_information
from ..effects import Block
from .problem import FittingProblem


@dataclass(frozen=True)
class Intervals:
    half_widths: np.ndarray  # (p,) 95 % half-width per parameter (inf: not seen)
    correlation: np.ndarray | None  # (p, p); None when no covariance could be formed


def cluster_robust_intervals(jac: np.ndarray, fun: np.ndarray, groups: np.ndarray,
                             n_markers: int) -> Intervals:
    """Intervals of a least-squares fit with Jacobian ``jac`` and residual ``fun`` (the
    data, ``len(groups) * n_markers * 3`` rows in sample-marker-coordinate order, then
    any prior rows, which get a cluster each); ``groups``: the pose group of every
    fitted sample."""
    p = jac.shape[1]
    K3 = n_markers * 3
    g_scalar = np.concatenate([np.repeat(groups, K3),
                               -1 - np.arange(fun.size - groups.size * K3)])
    try:
        bread = covariance_from_information(jac.T @ jac)  # not pinv: see its docstring
    except np.linalg.LinAlgError:
        return Intervals(np.full(p, math.inf), None)
    meat = np.zeros((p, p))
    for g in np.unique(g_scalar):
        sel = g_scalar == g
        s = jac[sel].T @ fun[sel]
        meat += np.outer(s, s)
    G = np.unique(g_scalar).size
    n = fun.size
    correction = (G / max(G - 1, 1)) * ((n - 1) / max(n - p, 1))
    with np.errstate(invalid="ignore", over="ignore"):
        cov_robust = correction * bread @ meat @ bread
        dof = max(n - p, 1)
        cov_plain = bread * float(fun @ fun) / dof
        var = np.maximum(np.diag(cov_robust), np.diag(cov_plain))
        sd = np.sqrt(np.maximum(np.diag(cov_plain), 1e-300))
        correlation = np.clip(cov_plain / np.outer(sd, sd), -1.0, 1.0)
    var = np.where(np.isfinite(var), var, np.inf)  # unseen direction: unbounded
    return Intervals(Z95 * np.sqrt(np.maximum(var, 0.0)), correlation)


def slack_free_intervals(problem: FittingProblem, names: Sequence[str], x: np.ndarray,
                         fun: np.ndarray, jac: np.ndarray, rows: np.ndarray, history: bool,
                         scale: np.ndarray, groups: np.ndarray,
                         choices: Mapping[str, Block] | None = None) -> Intervals:
    """Intervals from the Jacobian of the smooth model (a corrected reading below zero
    pulls instead of going slack), at the fitted ``x`` (``fun``/``jac``: the fit's
    residual and Jacobian, whose prior rows are kept).  A fit can settle where a tendon's
    corrected tension is exactly zero: there the slack clip is a kink whose one-sided
    slope pins a direction the bending cannot see, and the Wald interval comes out far
    too narrow; the smooth model's slope is the one of the side the data do not pin."""
    r0 = problem.residuals(problem.block(names, x, choices), rows, history, smooth=True)
    cols = []
    for k in range(x.size):
        h = 1e-4 * scale[k]
        z = x.copy()
        z[k] += h
        cols.append((problem.residuals(problem.block(names, z, choices), rows, history,
                                       smooth=True) - r0) / h)
    J = np.stack(cols, axis=1)
    if fun.size > r0.size:  # the prior rows are linear: their Jacobian is the fit's
        J = np.vstack([J, jac[r0.size:]])
    return cluster_robust_intervals(J, np.concatenate([r0, fun[r0.size:]]), groups,
                                    problem.recording.n_markers)
