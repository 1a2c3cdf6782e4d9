"""The decision rules: the gates a fit must clear against its reference model.

:func:`judge` is the pure rule on numbers; :func:`decide` applies it to a fit and a
reference model (the arm file's, a within-tolerance rescaling of it, or the model before
an addition) and returns a :class:`Decision`, a value of its own beside the fit.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from .effect_rules import rescales_the_arm_file
from .fit_result import Fit


@dataclass(frozen=True)
class Rules:
    """The decision rules a candidate must clear against its reference model."""

    min_gain: float = 0.1  # held-out RMS at least this much lower (relative)
    min_explained: float = 0.3  # share of the reference's error variance above the noise
    ic_threshold: float = 10.0  # the information criterion must drop by more than this
    noise_factor: float = 1.25  # the reference must miss by more than this x the floor
    #: None: the relative gates (min_gain, min_explained).  A level (0.01): instead of
    #: them, the held-out improvement must be consistent across the held-out pose groups,
    #: a one-sided signed-rank test of the groups' mean squared errors at that level
    significance: float | None = None


def group_gain_p(reference_mse: np.ndarray | None, fit_mse: np.ndarray | None
                 ) -> tuple[float, int]:
    """One-sided p-value of the Wilcoxon signed-rank test that the held-out improvement
    (the reference's mean squared error minus the fit's, one value per held-out pose
    group) is positive, and the number of groups; (nan, n) when it cannot be formed.

    A rank test, not a t-test: an effect moves the poses that use it, so the
    improvements are large on some groups and near zero on the rest (a swapped pair of
    tendons: 22 -> 3 mm where they move, nothing elsewhere), which a t-test reads as
    inconsistent."""
    if reference_mse is None or fit_mse is None or reference_mse.shape != fit_mse.shape:
        return math.nan, 0
    d = (reference_mse - fit_mse)[np.isfinite(reference_mse) & np.isfinite(fit_mse)]
    if d.size < 3 or not np.any(d != 0):
        return math.nan, int(d.size)
    from scipy.stats import wilcoxon

    return float(wilcoxon(d, alternative="greater").pvalue), int(d.size)


@dataclass(frozen=True)
class Decision:
    """Whether a fit is accepted against its reference, and why (every gate it fails)."""

    accepted: bool
    reason: str


def judge(heldout: float, ref_heldout: float, delta_ic: float, plausible: bool,
          implausible_reason: str, floor: float, rules: Rules,
          consistency: tuple[float, int] = (math.nan, 0)) -> tuple[bool, str]:
    """Accept a candidate against its reference model only if it clears every gate;
    returns (accepted, reason), the reason listing every gate it fails.
    ``consistency``: :func:`group_gain_p` of the fit against the reference (read when
    ``rules.significance`` is set)."""
    excess = ref_heldout ** 2 - floor ** 2
    explained = (ref_heldout ** 2 - heldout ** 2) / excess if excess > 0 else 0.0
    gain = 1.0 - heldout / ref_heldout
    fails = []
    if ref_heldout <= rules.noise_factor * floor:
        fails.append(f"the reference model is already within {rules.noise_factor:g}x the "
                     f"noise floor ({ref_heldout * 1e3:.2f} vs {floor * 1e3:.2f} mm)")
    p_value, n_groups = consistency
    if rules.significance is not None:
        if gain <= 0:
            fails.append(f"held-out RMS does not improve ({ref_heldout * 1e3:.2f} -> "
                         f"{heldout * 1e3:.2f} mm)")
        elif not p_value < rules.significance:
            fails.append(f"the held-out improvement is not consistent across the "
                         f"{n_groups} held-out pose groups (signed-rank p {p_value:.3g}, "
                         f"needs < {rules.significance:g})")
    else:
        if gain < rules.min_gain:
            fails.append(f"held-out RMS improves by only {100 * gain:.0f} % "
                         f"(needs {100 * rules.min_gain:.0f} %)")
        if explained < rules.min_explained:
            fails.append(f"explains {100 * max(explained, 0):.0f} % of the error above the "
                         f"noise (needs {100 * rules.min_explained:.0f} %)")
    if delta_ic > -rules.ic_threshold:
        fails.append(f"information criterion changes by {delta_ic:+.1f} "
                     f"(needs < -{rules.ic_threshold:g})")
    if not plausible:
        fails.append(implausible_reason or "implausible fitted parameters")
    if fails:
        return False, "; ".join(fails)
    consistent = f", signed-rank p {p_value:.2g} over {n_groups} held-out groups" \
        if rules.significance is not None else ""
    return True, ("clears every test: held-out RMS "
                  f"{ref_heldout * 1e3:.2f} -> {heldout * 1e3:.2f} mm "
                  f"({100 * gain:.0f} % lower, {100 * explained:.0f} % of the excess over "
                  f"noise{consistent}), IC {delta_ic:+.1f}, parameters plausible")


def decide(fit: Fit, reference: Fit | None, reference_heldout: float, floor: float,
           rules: Rules, why_implausible: str,
           reference_group_mse: np.ndarray | None = None) -> Decision:
    """:func:`judge` of ``fit`` against a reference model: ``reference`` (its criterion
    is compared per measured coordinate, the two may have been fitted on different
    rows), or, when None, a model with the arm file's criterion, held-out RMS
    ``reference_heldout`` and held-out groups' errors ``reference_group_mse``.
    ``why_implausible``: the reason to give when the fit is not plausible (the last one
    recorded for this set of effects)."""
    if not math.isfinite(fit.heldout_rms_m):
        return Decision(False, why_implausible or "no held-out error (fit failed)")
    if reference is None:
        dic = fit.delta_ic
    else:
        n = max(fit.n_scalar, reference.n_scalar)
        dic = (fit.delta_ic / fit.n_scalar - reference.delta_ic / reference.n_scalar) * n
    groups = reference.heldout_group_mse if reference is not None else reference_group_mse
    accepted, reason = judge(fit.heldout_rms_m, reference_heldout, dic, fit.plausible,
                             why_implausible, floor, rules,
                             group_gain_p(groups, fit.heldout_group_mse))
    return Decision(accepted, reason)


def passes_if_plausible(fit: Fit, baseline_heldout: float, floor: float,
                        rules: Rules, baseline_group_mse: np.ndarray | None = None) -> bool:
    """True when ``fit`` fails the arm file's tests only by an implausible value."""
    if not math.isfinite(fit.heldout_rms_m):
        return False
    return judge(fit.heldout_rms_m, baseline_heldout, fit.delta_ic, True, "", floor,
                 rules, group_gain_p(baseline_group_mse, fit.heldout_group_mse))[0]


def within_tolerance(names: Sequence[str], x: np.ndarray, tolerance: float,
                     slice_of: Callable[[str], slice]) -> list[str]:
    """The effects of ``names`` that rescale the arm file and whose every fitted scale in
    ``x`` (``slice_of(name)``: where its parameters are) is within ``tolerance`` of 1."""
    if tolerance <= 0:
        return []
    return [n for n in names if rescales_the_arm_file(n)
            and np.all(np.abs(x[slice_of(n)] - 1.0) <= tolerance)]
