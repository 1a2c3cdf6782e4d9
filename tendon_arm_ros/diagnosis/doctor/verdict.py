"""The verdict and its prose: rivals that cannot be told apart, the status, what the
final model leaves (where, and which recording would expose it) and the statement."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ...model.params import ArmParams
from ...recordings import Recording
from ..effects import EFFECTS, describe_parameters
from ..locate import locate
from .fit_result import Fit
from .problem import WORST_GROUP_SHARE, FittingProblem
from .registry import FitRegistry, RecordId, WorstGroups

#: what to record to separate two effects the library has no experiment for
SEPARATE_ANY = ("poses that load each tendon alone, plane sweeps per section and "
                "mid-section markers")


def identifiability_warnings(registry: FitRegistry, singles: Sequence[RecordId],
                             chosen: RecordId | None, baseline_heldout: float,
                             floor: float) -> list[str]:
    """A warning for every accepted candidate that explains the data about as well as
    the chosen model's lead effect, unless the search fitted it in the lead's place
    beside the rest of the chosen model and it did clearly worse there."""
    if chosen is None:
        return []
    model = registry.fit(chosen)
    accepted = sorted([registry.fit(rid) for rid in singles if registry.accepted(rid)],
                      key=lambda f: f.heldout_rms_m)
    lead = next((f for f in accepted if f.names[0] in model.names), None)
    if lead is None:
        return []
    lead_name = lead.names[0]
    excess = baseline_heldout ** 2 - floor ** 2
    warnings = []
    for rival in accepted:
        rival_name = rival.names[0]
        if rival_name in model.names:
            continue
        close = (rival.heldout_rms_m ** 2 - lead.heldout_rms_m ** 2) < 0.15 * excess \
            or rival.heldout_rms_m < 1.1 * lead.heldout_rms_m
        swapped = registry.find([*(n for n in model.names if n != lead_name), rival_name])
        if swapped is not None and len(model.names) > 1 and \
                registry.fit(swapped).heldout_rms_m > 1.1 * model.heldout_rms_m:
            close = False
        if close:
            how = EFFECTS[lead_name].separates.get(rival_name) or \
                EFFECTS[rival_name].separates.get(lead_name) or SEPARATE_ANY
            warnings.append(
                f"{lead_name} and {rival_name} both explain this data (held-out "
                f"{lead.heldout_rms_m * 1e3:.2f} vs {rival.heldout_rms_m * 1e3:.2f} "
                f"mm): not identifiable here; to separate them, record {how}.")
    return warnings


def record_advice(loc: dict[str, Any], rec: Recording) -> str:
    """Which recording would expose what a model leaves, from where its residual is."""
    advice = []
    if rec.n_markers < 3:
        advice.append("markers at the end of every section and in the middle of the tip "
                      "section (3_50)")
    if loc.get("hysteresis_pairs", 0) and loc.get("hysteresis_m", 0.0) > 2 * (
            loc.get("noise_floor_m") or 0.0):
        advice.append("each tendon loaded and unloaded in small and large steps (friction "
                      "vs a dead band)")
    world = loc.get("world", {})
    if world.get("mean_share", 0.0) > 0.3:
        advice.append("the arm hanging and tilted, and poses that bend the tip section both "
                      "ways (loads and load-cell offsets)")
    share = {k: v for k, v in loc.get("bending_plane_share", {}).items() if math.isfinite(v)}
    if share and max(share, key=share.get) == "tangential":
        advice.append("plane sweeps of every section with a mid-section marker (offsets vs "
                      "helical routing)")
    if share and max(share, key=share.get) == "radial":
        advice.append("distal tendons loaded alone and tendons of one section one at a time "
                      "(coupling, radius, stiffness, gain)")
    if share and max(share, key=share.get) == "axial":
        advice.append("every tendon pulled together in steps (axial compliance)")
    if not advice:
        advice.append("repeated cycles with holds of several samples at more poses")
    return "; ".join(advice)


@dataclass(frozen=True)
class Verdict:
    status: str  # one of report_rows.STATUSES
    remaining: dict[str, Any] | None  # what the final model leaves (not all explained)
    statement: str  # the finding in words


def conclude(problem: FittingProblem, worst_groups: WorstGroups, chosen: Fit | None,
             location: dict[str, Any], baseline_heldout: float, floor: float,
             explain_factor: float, concentrated_factor: float,
             arm_tolerance: float) -> Verdict:
    """The status of the final model (``chosen``; None: the arm file's), what it leaves
    when it misses by more than ``explain_factor`` times the floor (or its worst held-out
    groups by more than ``concentrated_factor``), and the statement."""
    final_held = baseline_heldout if chosen is None else chosen.heldout_rms_m
    remaining = None
    worst = worst_groups(chosen)
    if final_held > explain_factor * floor or worst > concentrated_factor * floor:
        status = "partly_explained" if chosen is not None else "not_explained"
        remaining = what_is_left(problem, worst_groups, chosen, final_held, location, floor)
    else:
        status = "explained" if chosen is not None else "within_noise"
    return Verdict(status, remaining, statement(problem.arm, chosen, location,
                                                baseline_heldout, floor, arm_tolerance,
                                                remaining))


def what_is_left(problem: FittingProblem, worst_groups: WorstGroups, chosen: Fit | None,
                 final_held: float, location: dict[str, Any], floor: float
                 ) -> dict[str, Any]:
    """What the final model leaves: size above the noise, where (the locator on the
    final residual) and which recording would expose it."""
    rec = problem.recording
    if chosen is None:
        loc = location
    else:
        pred = problem.predict(chosen.block, np.arange(rec.n_samples), chosen.history,
                               chosen.arm)
        loc = locate(rec, chosen.arm or problem.arm, pred, floor)
    excess = math.sqrt(max(final_held ** 2 - floor ** 2, 0.0))
    return {"heldout_rms_m": final_held, "excess_over_noise_m": excess,
            "noise_factor": final_held / floor, "worst_groups_rms_m": worst_groups(chosen),
            "worst_groups_share": WORST_GROUP_SHARE, "location": loc,
            "record": record_advice(loc, rec)}


def statement(arm: ArmParams, chosen: Fit | None, location: dict[str, Any],
              baseline_heldout: float, floor: float, arm_tolerance: float,
              remaining: dict[str, Any] | None = None) -> str:
    """The finding in words: where the arm file's model fails, the verdict with what
    each effect is and its fitted size, the calibration, and what is left."""
    loc_words = " ".join(location["sentences"])
    left = ""
    if remaining is not None:
        where = " ".join(remaining["location"]["sentences"][:2])
        left = (f" Not fully explained: {remaining['excess_over_noise_m'] * 1e3:.2f} mm above "
                f"the noise floor remain ({remaining['noise_factor']:.1f}x the floor; "
                f"{remaining['worst_groups_rms_m'] * 1e3:.2f} mm on the worst "
                f"{100 * remaining['worst_groups_share']:.0f} % of the held-out poses). "
                f"What is left: {where} To expose it, record {remaining['record']}.")
    if chosen is None:
        return (f"{loc_words} Verdict: none. No candidate effect clears every test "
                f"(held-out RMS {baseline_heldout * 1e3:.2f} mm, noise floor "
                f"{floor * 1e3:.2f} mm).{left}")
    parts, k = [], 0
    for name in chosen.names:
        e = EFFECTS[name]
        if name in chosen.choices:  # a discrete effect: the alternative it was found at
            modelled = e.describe_entry(arm, chosen.choices[name])
        else:
            n = len(e.parameters(arm))
            modelled = describe_parameters(arm, name, chosen.x[k:k + n])
            k += n
        parts.append(f"{name} ({e.summary}; expected signature: {e.signature}; the model "
                     f"leaves it out: {e.assumption}), modelled as {modelled}")
    calibrated = ""
    if chosen.calibration:
        words = []
        for key, what in (("bending_stiffness_scale", "B"),
                          ("tendon_radius_scale", "tendon radii")):
            if key in chosen.calibration:
                dev = 100 * (np.asarray(chosen.calibration[key]) - 1.0)
                words.append(f"{what} by {np.min(dev):+.2f} to {np.max(dev):+.2f} %")
        calibrated = (f" With it, the fit calibrated the arm file's {' and '.join(words)} "
                      f"(its tolerance: {100 * arm_tolerance:g} %).")
    return (f"{loc_words} Verdict: {' + '.join(parts)}; held-out RMS "
            f"{baseline_heldout * 1e3:.2f} mm -> {chosen.heldout_rms_m * 1e3:.2f} mm "
            f"(noise floor {floor * 1e3:.2f} mm).{calibrated}{left}")
