"""The final fit calibrates the arm file: B and the tendon radii within their tolerance.

B of every section and the radius of every tendon are known to ``arm_tolerance``
(relative, one standard deviation): a Gaussian prior.  The search holds them at the
file's values, and a nuisance error ``dc`` then moves an estimate by
``-(Je^T Je)^-1 Je^T Jc dc``.  So the chosen model is refitted jointly with them: one
Gauss-Newton step of the prior-weighted joint problem from the search's fit, halved
until it lowers the joint cost, kept when the held-out poses do not get worse.  The
intervals are the joint marginal (the statistical half-width plus what the nuisances
add).  When the step is refused (or the fit is robust) the estimate stays and its
interval carries the whole spread the tolerance causes in it, the conservative reading.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import replace

import numpy as np

from ...calibration.uncertainty import Z95, covariance_from_information
from ...model.params import ArmParams, ArmParamsError
from .effect_rules import nuisances_beside
from .fit_result import Fit
from .problem import FittingProblem

#: a calibration that moves B or a radius by more than this many tolerances is refused
CALIBRATION_LIMIT = 3.0
#: the relative step of the nuisances' finite-difference Jacobian
NUISANCE_STEP = 1e-4


def nuisance_arm(arm: ArmParams, kinds: Sequence[str], c: np.ndarray) -> ArmParams:
    """``arm`` with B (one relative change per section, kind "B") and the tendon radii
    (one per tendon, kind "r") scaled by ``1 + c``, in the order of ``kinds``."""
    n, k = arm.n_sections, 0
    for kind in kinds:
        if kind == "B":
            scale = 1.0 + c[k:k + n]
            arm = arm.replace(
                bending_stiffness=arm.bending_stiffness * scale,
                segment_stiffness=tuple(sb * sc for sb, sc in zip(
                    arm.segment_stiffness, scale, strict=True)))
            k += n
        else:
            m = arm.n_tendons
            arm = arm.replace(tendon_radii=arm.tendon_radii
                              * (1.0 + c[k:k + m]).reshape(n, -1))
            k += m
    return arm


def calibration_summary(arm: ArmParams, kinds: Sequence[str],
                        c: np.ndarray) -> dict[str, list[float]]:
    """The scales of a calibration ``c`` by name, as the JSON gives them."""
    n, k, out = arm.n_sections, 0, {}
    for kind in kinds:
        size = n if kind == "B" else arm.n_tendons
        key = "bending_stiffness_scale" if kind == "B" else "tendon_radius_scale"
        out[key] = [float(1.0 + v) for v in c[k:k + size]]
        k += size
    return out


class NuisanceCalibration:
    """Calibrates the arm file's B and tendon radii beside a chosen model.

    ``tolerance``: the file's relative uncertainty (0: none, nothing is calibrated);
    ``test_rows``: the held-out rows the calibrated model must not do worse on.
    """

    def __init__(self, problem: FittingProblem, test_rows: np.ndarray, noise_floor: float,
                 tolerance: float, say: Callable[[str], None] = lambda msg: None) -> None:
        self.problem = problem
        self.test_rows = test_rows
        self.noise_floor = noise_floor
        self.tolerance = tolerance
        self.say = say

    def calibrate(self, fit: Fit) -> Fit:
        """``fit`` with the intervals the nuisances leave and, when the joint step is
        taken, its values, the calibrated arm and the calibration's scales."""
        if fit.solution is None or self.tolerance <= 0:
            return fit
        problem, arm = self.problem, self.problem.arm
        kinds = nuisances_beside(fit.names)
        if not kinds:
            return fit
        n, sol = arm.n_sections, fit.solution
        n_data = fit.rows.size * problem.recording.n_markers * 3
        r_data = sol.fun[:n_data]
        m = sum(n if kind == "B" else arm.n_tendons for kind in kinds)
        cols = []
        for j in range(m):
            c = np.zeros(m)
            c[j] = NUISANCE_STEP
            cols.append((problem.residuals(fit.block, fit.rows, fit.history,
                                           nuisance_arm(arm, kinds, c)) - r_data)
                        / NUISANCE_STEP)
        Jc = np.vstack([np.stack(cols, axis=1),
                        np.zeros((sol.fun.size - n_data, m))])  # the effects' prior rows
        Je, r0 = sol.jac, sol.fun
        p = Je.shape[1]
        sigma2 = max(float(r0 @ r0) / max(r0.size - p, 1), (self.noise_floor ** 2) / 3.0)
        tol = self.tolerance
        J = np.concatenate([Je, Jc], axis=1)
        A = J.T @ J / sigma2
        A[p:, p:] += np.eye(m) / tol ** 2
        cov_joint = covariance_from_information(A)[:p, :p]
        cov_fixed = covariance_from_information(Je.T @ Je / sigma2)
        # what the nuisances add to the variance of the jointly fitted estimate
        extra_joint = np.maximum(np.diag(cov_joint) - np.diag(cov_fixed), 0.0)
        bounds = {q.name: q.bounds for name in fit.names for q in problem.parameters(name)}
        names = list(fit.parameters)
        lo = np.array([bounds.get(k, (-math.inf, math.inf))[0] for k in names])
        hi = np.array([bounds.get(k, (-math.inf, math.inf))[1] for k in names])
        # the statistical (cluster-robust) standard errors of the search's fit
        stat = np.array([max(fit.parameters[k] - fit.intervals[k][0],
                             fit.intervals[k][1] - fit.parameters[k]) for k in names]) / Z95
        stepped = self._joint_step(fit, kinds, Je, Jc, r0, n_data, sigma2, lo, hi) \
            if problem.loss == "linear" else None
        if stepped is not None:  # calibrated, or already at the joint fit's minimum
            fit, extra = stepped, extra_joint
        else:
            sensitivity = covariance_from_information(Je.T @ Je) @ (Je.T @ Jc)  # (p, m)
            extra = np.maximum((tol ** 2) * np.sum(sensitivity ** 2, axis=1), extra_joint)
        intervals = dict(fit.intervals)
        for k, name in enumerate(names):
            v = fit.parameters[name]
            half = Z95 * math.sqrt(stat[k] ** 2 + extra[k])
            if not math.isfinite(half):
                continue
            # an interval does not reach past what the parameter can be (a density < 0)
            intervals[name] = [float(max(v - half, min(lo[k], v))),
                               float(min(v + half, max(hi[k], v)))]
        return replace(fit, intervals=intervals)

    def _joint_step(self, fit: Fit, kinds: list[str], Je: np.ndarray, Jc: np.ndarray,
                    r0: np.ndarray, n_data: int, sigma2: float, lo: np.ndarray,
                    hi: np.ndarray) -> Fit | None:
        """One damped Gauss-Newton step of the joint fit (effects and nuisances, the
        nuisances' prior in the same units as the data): the fit with the step's values
        and the calibrated arm; ``fit`` itself when the step would gain less than one
        unit of chi-square (the search's fit is the joint minimum already: the arm file
        is right within what the data tell); None when the step is refused."""
        problem = self.problem
        p, m, tol = Je.shape[1], Jc.shape[1], self.tolerance
        sigma = math.sqrt(sigma2)
        M = np.block([[Je, Jc], [np.zeros((m, p)), (sigma / tol) * np.eye(m)]])
        b = -np.concatenate([r0, np.zeros(m)])
        delta = np.linalg.lstsq(M, b, rcond=None)[0]
        cost0 = float(r0 @ r0)
        predicted = cost0 - float(np.sum((M @ delta - b) ** 2))
        if predicted < sigma2:  # less than one unit of chi-square to gain: nothing to move
            return fit
        worst = float(np.max(np.abs(delta[p:])))
        if worst > CALIBRATION_LIMIT * tol:
            # the prior says 3 standard deviations are all but impossible: what pulls
            # B or a radius that far is physics the chosen model leaves out, not the file
            self.say(f"  calibration of B and the radii refused: the data pull them up to "
                     f"{100 * worst:.2f} % off the file ({worst / tol:.1f}x its tolerance)")
            return None
        for damping in (1.0, 0.5, 0.25):
            x1 = np.clip(fit.x + damping * delta[:p], lo, hi)
            c1 = damping * delta[p:]
            arm1 = nuisance_arm(problem.arm, kinds, c1)
            block1 = problem.block(fit.names, x1, fit.choices)
            try:
                r_data = problem.residuals(block1, fit.rows, fit.history, arm1)
            except (ArmParamsError, ValueError, FloatingPointError):
                continue
            r_prior = r0[n_data:] + Je[n_data:] @ (x1 - fit.x)  # the priors are linear
            cost1 = float(r_data @ r_data + r_prior @ r_prior) + sigma2 / tol ** 2 * float(c1 @ c1)
            if not cost1 < cost0:
                continue
            held = problem.rms(block1, self.test_rows, fit.history, arm1)
            if not held <= fit.heldout_rms_m * (1.0 + 1e-3):
                self.say(f"  calibration of B and the radii refused: held-out "
                         f"{fit.heldout_rms_m * 1e3:.3f} -> {held * 1e3:.3f} mm")
                return None
            self.say(f"  B and the radii calibrated (RMS "
                     f"change {100 * math.sqrt(float(np.mean(c1 ** 2))):.3f} %): held-out "
                     f"{fit.heldout_rms_m * 1e3:.3f} -> {held * 1e3:.3f} mm")
            return replace(
                fit, x=x1, block=block1, heldout_rms_m=held,
                heldout_group_mse=None,  # the decisions are made; not computed again
                train_rms_m=math.sqrt(float(r_data @ r_data) / max(r_data.size / 3, 1)),
                parameters={k: float(v) for k, v in zip(fit.parameters, x1, strict=True)},
                arm=arm1, calibration=calibration_summary(problem.arm, kinds, c1))
        return None
