"""Every gate of the doctor's decision bites: for each one a case that clears every
other gate and fails that one, so removing or inverting the gate changes the outcome
(docs/doctor.md has the mutation table these tests were checked against)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_doctor_data import nominal_arm, recording_with

from tendon_arm_ros.calibration.uncertainty import Z95
from tendon_arm_ros.diagnosis.doctor import (
    Doctor,
    Fit,
    Rules,
    decide,
    judge,
)
from tendon_arm_ros.model.effects import effect
from tendon_arm_ros.model.effects.gravity import direction_chart, gravity_angles

FLOOR = 1e-3  # m
RULES = Rules(min_gain=0.1, min_explained=0.3, ic_threshold=10.0, noise_factor=1.25)
# a candidate that clears every gate: reference 4 mm, candidate 1.2 mm, IC -200
PASS = {"heldout": 1.2e-3, "ref_heldout": 4e-3, "delta_ic": -200.0, "plausible": True}


def _judge(**changes):
    case = {**PASS, **changes}
    return judge(case["heldout"], case["ref_heldout"], case["delta_ic"], case["plausible"],
                 "implausible fitted value(s): scale_2", FLOOR, RULES)


def test_a_candidate_clearing_every_gate_is_accepted():
    accepted, reason = _judge()
    assert accepted and reason.startswith("clears every test")


def test_noise_floor_gate():
    # the reference is within 1.25x the floor (1.2 mm vs 1 mm): everything else would pass
    # (gain 1.2 -> 1.0 is 17 %, explained 100 %, IC -200)
    accepted, reason = _judge(ref_heldout=1.2e-3, heldout=1.0e-3)
    assert not accepted
    assert reason == "the reference model is already within 1.25x the noise floor " \
                     "(1.20 vs 1.00 mm)"


def test_minimum_gain_gate():
    # 10.0 -> 9.5 mm with the floor at 9.4 mm: 5 % lower, but 84 % of the (small) excess
    # over the noise and IC -200
    rules = Rules(min_gain=0.1, min_explained=0.3, ic_threshold=10.0, noise_factor=1.0)
    accepted, reason = judge(9.5e-3, 10.0e-3, -200.0, True, "", 9.4e-3, rules)
    assert not accepted
    assert reason == "held-out RMS improves by only 5 % (needs 10 %)"


def test_share_explained_gate():
    # 4 mm -> 3.5 mm with a 1 mm floor: 12 % lower but only 25 % of the excess
    accepted, reason = _judge(heldout=3.5e-3)
    assert not accepted
    assert reason == "explains 25 % of the error above the noise (needs 30 %)"


@pytest.mark.parametrize("delta_ic", [+50.0, -5.0])
def test_information_criterion_gate(delta_ic):
    # the held-out numbers would pass; the criterion rises (+50) or falls too little (-5)
    accepted, reason = _judge(delta_ic=delta_ic)
    assert not accepted
    assert reason == f"information criterion changes by {delta_ic:+.1f} (needs < -10)"


def test_plausibility_gate():
    accepted, reason = _judge(plausible=False)
    assert not accepted and reason == "implausible fitted value(s): scale_2"


def test_a_combination_is_judged_by_its_criterion_against_the_model_before_it():
    """Against a reference model, the criterion is the change from the reference: a
    combination whose criterion is worse than its reference's is rejected even though
    both improved on the baseline."""
    ref = Fit(("gravity",), train_rms_m=1e-3, heldout_rms_m=4e-3, delta_ic=-1000.0,
              plausible=True, n_scalar=3000)
    better = Fit(("gravity", "friction"), train_rms_m=1e-3, heldout_rms_m=1.2e-3,
                 delta_ic=-1200.0, plausible=True, n_scalar=3000)
    worse = Fit(("gravity", "friction"), train_rms_m=1e-3, heldout_rms_m=1.2e-3,
                delta_ic=-990.0, plausible=True, n_scalar=3000)
    accepted = decide(better, ref, ref.heldout_rms_m, FLOOR, RULES, "")
    rejected = decide(worse, ref, ref.heldout_rms_m, FLOOR, RULES, "")
    assert accepted.accepted and "IC -200.0" in accepted.reason
    assert not rejected.accepted and "information criterion changes by +10.0" in rejected.reason
    # against the arm file (no reference model) the criterion is the fit's own
    assert decide(worse, None, ref.heldout_rms_m, FLOOR, RULES, "").accepted


def test_an_effect_below_the_noise_floor_gives_none():
    """Real gravity, but the nominal model misses by less than 1.25x the noise floor:
    the fit would clear every other gate (gain, share, criterion), the verdict is none."""
    rho = 0.002
    rec = recording_with({"gravity": {"vector": [3.0, 0.0, -9.3],
                                      "linear_density": [rho, 0.7 * rho, 0.4 * rho]}},
                         noise=5e-4, seed=11)
    d = Doctor(["gravity"]).fit(rec, nominal_arm()).diagnosis_
    assert d.verdict == "none" and d.status == "within_noise"
    (f,) = d.findings
    assert f.reason.startswith("the reference model is already within 1.25x the noise floor")
    assert ";" not in f.reason  # the noise floor is the only gate it fails
    assert f.heldout_rms_m < 0.9 * d.baseline["heldout_rms_m"]


def test_implausible_fitted_parameters_give_none():
    """A section 2.6x as stiff as the arm file says is outside what a real arm
    plausibly has (0.5-2): the fit finds it, the plausibility gate rejects it."""
    rec = recording_with({"stiffness": {"scale": [1.0, 2.6, 1.0]}}, seed=12)
    d = Doctor(["stiffness"]).fit(rec, nominal_arm()).diagnosis_
    (f,) = d.findings
    assert f.parameters["scale_2"] == pytest.approx(2.6, abs=0.01)
    assert d.verdict == "none" and d.status == "not_explained"
    assert f.reason == "implausible fitted value(s): scale_2"
    assert d.remaining is not None and d.remaining["excess_over_noise_m"] > 0.01


# ---------------------------------------------------------------- gravity as angles
def _readable_gravity(direction, half):
    """The report's reading of a gravity fit along ``direction`` with chart intervals
    of half-width ``half``: (parameters, intervals)."""
    u, v = direction_chart(np.asarray(direction, dtype=float))
    return effect("gravity").readable(
        {"linear_density_1": 0.03, "direction_u": u, "direction_v": v},
        {"linear_density_1": [0.02, 0.04], "direction_u": [u - half, u + half],
         "direction_v": [v - half, v + half]}, np.eye(3), Z95)


def test_gravity_direction_reads_as_tilt_and_azimuth_in_degrees():
    tilt, az = gravity_angles(np.array([math.tan(math.radians(30)), 0.0, -1.0]))
    assert (tilt, az) == pytest.approx((30.0, 0.0))
    parameters, intervals = _readable_gravity([0.0, -1.0, -1.0], 0.005)
    assert list(parameters) == ["linear_density_1", "tilt_deg", "azimuth_deg"]
    assert parameters["tilt_deg"] == pytest.approx(45.0)
    assert parameters["azimuth_deg"] == pytest.approx(-90.0)
    lo, hi = intervals["tilt_deg"]
    assert 43.0 < lo < 45.0 < hi < 47.0
    lo, hi = intervals["azimuth_deg"]
    assert -92.0 < lo < -90.0 < hi < -88.0


def test_gravity_intervals_respect_their_range():
    # a nearly hanging arm with a wide interval: the tilt interval stops at 0 and the
    # azimuth is then undetermined; it never reads like a tilt of 30 [-346.2, 406.2]
    _, intervals = _readable_gravity([0.05, 0.0, -1.0], 0.5)
    assert intervals["tilt_deg"][0] == 0.0 and intervals["tilt_deg"][1] <= 180.0
    assert intervals["azimuth_deg"] == [-180.0, 180.0]
    # an azimuth interval through +-180 is written with lo > hi
    _, intervals = _readable_gravity([-1.0, 0.02, -1.0], 0.02)
    lo, hi = intervals["azimuth_deg"]
    assert -180.0 <= hi < 0.0 < lo <= 180.0


# ---------------------------------------------------------------- the significance gate
SIGNIFICANT = Rules(min_gain=0.1, min_explained=0.3, ic_threshold=10.0, noise_factor=1.25,
                    significance=0.01)


def test_the_signed_rank_test_of_the_groups_improvement():
    from scipy.stats import wilcoxon

    from tendon_arm_ros.diagnosis.doctor.rules import group_gain_p

    ref = np.array([4.0, 5.0, 6.0, 5.0, 7.0, 3.0, np.nan])
    fit = np.array([3.0, 4.4, 5.2, 4.7, 6.1, 3.1, 1.0])  # the last group seen by one side
    p, n = group_gain_p(ref, fit)
    assert n == 6
    assert p == pytest.approx(wilcoxon(ref[:6] - fit[:6], alternative="greater").pvalue)
    assert 0.0 < p < 0.05
    assert math.isnan(group_gain_p(ref[:2], fit[:2])[0])
    assert math.isnan(group_gain_p(None, fit)[0])
    assert math.isnan(group_gain_p(ref[:6], ref[:6])[0])  # nothing changed: no test


def test_a_small_improvement_consistent_over_the_groups_is_accepted():
    from tendon_arm_ros.diagnosis.doctor.rules import group_gain_p

    # 3.50 -> 3.45 mm under a residual far above the floor: 1.4 % lower and 3 % of the
    # excess, so the relative gates refuse it; every one of 20 held-out groups improves by
    # about the same amount, which the signed-rank test accepts
    rng = np.random.default_rng(1)
    d = 0.35e-6 + 0.05e-6 * rng.standard_normal(20)
    ref = 12e-6 + 2e-6 * rng.standard_normal(20)
    consistency = group_gain_p(ref, ref - d)
    assert not judge(3.45e-3, 3.5e-3, -50.0, True, "", 0.27e-3, RULES, consistency)[0]
    accepted, reason = judge(3.45e-3, 3.5e-3, -50.0, True, "", 0.27e-3, SIGNIFICANT,
                             consistency)
    assert accepted, reason
    assert "signed-rank p" in reason and "over 20 held-out groups" in reason


def test_a_large_improvement_on_the_groups_it_touches_is_accepted():
    # a swapped pair: the groups that move those tendons improve a lot, the others not at
    # all (to rounding); a t-test calls that inconsistent, the rank test does not
    from tendon_arm_ros.diagnosis.doctor.rules import group_gain_p

    rng = np.random.default_rng(2)
    ref = np.full(23, 11e-6) + 1e-9 * rng.standard_normal(23)
    fit = ref - 1e-10 * rng.standard_normal(23)
    fit[:7] = 11e-6
    ref[:7] = [900e-6, 20e-6, 400e-6, 60e-6, 2000e-6, 35e-6, 150e-6]
    d = ref - fit
    assert d.mean() / (d.std(ddof=1) / math.sqrt(d.size)) < 2.51  # t-test at 1 %: no
    accepted, reason = judge(3.4e-3, 22e-3, -2000.0, True, "", FLOOR, SIGNIFICANT,
                             group_gain_p(ref, fit))
    assert accepted, reason


def test_a_large_improvement_carried_by_one_group_is_refused():
    # the held-out RMS falls by a third, but only because one group improves: the others
    # get a little worse.  The relative gates accept it, the signed-rank test does not
    from tendon_arm_ros.diagnosis.doctor.rules import group_gain_p

    ref = np.full(12, 4e-6)
    ref[0] = 100e-6
    fit = ref + 0.2e-6 * np.linspace(0.5, 1.5, 12)
    fit[0] = 10e-6
    consistency = group_gain_p(ref, fit)
    assert judge(1.2e-3, 4e-3, -200.0, True, "", FLOOR, RULES, consistency)[0]
    accepted, reason = judge(1.2e-3, 4e-3, -200.0, True, "", FLOOR, SIGNIFICANT, consistency)
    assert not accepted
    assert reason.startswith("the held-out improvement is not consistent across the 12 "
                             "held-out pose groups (signed-rank p 0.987, needs < 0.01)")
    # without groups to test on, nothing is accepted under the significance gate
    assert not judge(1.2e-3, 4e-3, -200.0, True, "", FLOOR, SIGNIFICANT)[0]
    # a held-out RMS that rises is refused whatever the groups say
    accepted, reason = judge(4.1e-3, 4e-3, -200.0, True, "", FLOOR, SIGNIFICANT,
                             (1e-6, 20))
    assert not accepted and reason.startswith("held-out RMS does not improve")


def test_decide_reads_the_groups_of_the_fit_and_its_reference():
    groups_ref = np.array([5.0, 6.0, 5.5, 6.5, 5.0, 5.2, 6.1, 5.8]) * 1e-6
    ref = Fit(("gravity",), heldout_rms_m=2.4e-3, heldout_group_mse=groups_ref,
              delta_ic=-100.0, n_scalar=300, plausible=True)
    better = Fit(("gravity", "friction"), heldout_rms_m=2.2e-3, delta_ic=-200.0,
                 n_scalar=300, plausible=True, heldout_group_mse=groups_ref - 0.5e-6)
    assert decide(better, ref, ref.heldout_rms_m, 1e-4, SIGNIFICANT, "").accepted
    noisy = Fit(("gravity", "friction"), heldout_rms_m=2.2e-3, delta_ic=-200.0,
                n_scalar=300, plausible=True,
                heldout_group_mse=groups_ref + np.array([-3, 2.5, -3, 2.4, -1.0, 1.0, 0.5,
                                                         -0.2]) * 1e-6)
    assert not decide(noisy, ref, ref.heldout_rms_m, 1e-4, SIGNIFICANT, "").accepted
    # against the arm file: the baseline's groups are given
    assert decide(better, None, 2.4e-3, 1e-4, SIGNIFICANT, "", groups_ref).accepted
    assert not decide(better, None, 2.4e-3, 1e-4, SIGNIFICANT, "").accepted


@pytest.mark.parametrize("level", [0.0, 0.5, -0.1, 1.0])
def test_the_significance_level_is_checked(level):
    from tendon_arm_ros.diagnosis.doctor import DoctorSettings

    with pytest.raises(ValueError, match="significance must be a one-sided test level"):
        DoctorSettings(significance=level)
