"""``tendon-arm prove --real`` on a slice: effects concealed in the FTDCR v4 recording
(read from ../shared/data/real, not copied), diagnosed blind against its calibrated arm.

The slice is a few trials with effects far above the robot's own residual and a null,
so a doctor that stops naming what is there (or starts naming what is not) fails it."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from tendon_arm_ros.model.factory import model_from_params
from tendon_arm_ros.real_robot import prove as real

REPO = Path(__file__).resolve().parents[1]
ARM = REPO / "config" / "robots" / "opencr_v4.yaml"
MAPPING = REPO / "config" / "robots" / "opencr_v4_mapping.yaml"
TRAIN = "tdcr_sysid_20260511-183002_train.csv"
# the doctor's candidates in this slice: a few of the prover's, still more than one per
# trial (it is never told which one is concealed)
CANDIDATES = ("tendon_swap", "time_offset", "marker_offset", "capture_frame", "capture_scale")


@pytest.fixture(scope="module")
def ref(shared_data, tmp_path_factory) -> real.Reference:
    # a light calibration (fewer samples and steps than the prover's) keeps the slice short
    path = shared_data / "real" / "opencr_mujoco_v4" / TRAIN
    # the reference is diagnosed as the prover's is, with two of the chain's candidates (the
    # robot's hysteresis: a play or a lag), so a null is not the robot's own lag named, and
    # saturated as the prover's is, with two of its candidates: the robot's own delay and
    # marker offset are part of the reference and of a concealed one's truth
    return real.reference(path, MAPPING, ARM, cache_dir=tmp_path_factory.mktemp("cal"),
                          max_fit_samples=300, max_nfev=15, own_candidates=("time_offset",),
                          diagnosed=True, diagnose_candidates=("servo_play", "time_offset"),
                          saturate=("time_offset", "marker_offset"))


def test_the_noise_floor_is_measured_on_the_recording(ref):
    # the robot's own residual is an order of magnitude above its noise
    assert 1e-4 < ref.noise_floor_m < 6e-4
    assert ref.own_rms_m > 5 * ref.noise_floor_m
    assert "measured" in ref.noise_method


def test_concealment_moves_the_recording_as_the_effect_says(ref):
    arm = ref.arm.replace(effects={})  # the calibrated arm alone (below: a diagnosed one)
    rng = np.random.default_rng(3)
    sub, held = real._subset(ref.recording, rng, 6)
    assert held.any() and not held.all()
    groups = sub.pose_groups()
    assert not set(groups[held]) & set(groups[~held])  # no pattern in both
    # an input-side effect: its own model maps the concealed inputs back
    rec, truth, size = real.conceal(arm, sub, "zero_offset", np.random.default_rng(4))
    from tendon_arm_ros.model.effects import terms_of

    terms = terms_of(truth.block, arm.n_sections)
    back = terms.transmit(rec.displacements, displacement=True)
    assert np.allclose(back, sub.displacements, atol=1e-12)
    assert np.array_equal(rec.markers, sub.markers, equal_nan=True) and size > 0
    # a physical effect: the model's difference is added to the measured markers
    rec, truth, size = real.conceal(arm, sub, "tip_load", np.random.default_rng(5))
    assert np.array_equal(rec.displacements, sub.displacements) and size > 0
    base = model_from_params(arm).markers(sub.displacements, sub.marker_stations)
    from tendon_arm_ros.model.augmented import AugmentedModel

    moved = AugmentedModel(arm, truth.block).markers(sub.displacements, sub.marker_stations)
    assert np.allclose(rec.markers - sub.markers, moved - base, atol=1e-12)


# (a time shift is undone only to the recording's interpolation between its samples, so
# it is not among these exact checks)
@pytest.mark.parametrize("name", ["zero_offset", "spool_gain", "tendon_swap"])
def test_an_effect_concealed_on_a_diagnosed_reference_is_undone_by_its_own_model(ref, name):
    # a reference that carries the robot's own physics (a play, drum gains): the concealed
    # effect goes on top, and the reference with it on top (the doctor's composition: the
    # candidate replaces the arm's entry of its name) reproduces what the reference
    # predicted from the unconcealed inputs, exactly
    from tendon_arm_ros.real_robot.chain import predict

    gains = (1.0 + 0.05 * np.sin(np.arange(9))).tolist()
    arm = ref.arm.replace(effects={"servo_play": {"width": 1e-4},
                                   "spool_gain": {"gain": gains}})
    sub, _ = real._subset(ref.recording, np.random.default_rng(3), 4)
    rec, truth, size = real.conceal(arm, sub, name, np.random.default_rng(8))
    assert size > 0 and not np.array_equal(rec.displacements, sub.displacements)
    own = dict(arm.effects)
    full = {**own, name: real.combined(name, own.get(name, {}), truth.block[name])}
    if name == "spool_gain":  # a drum gain on a drum gain: their product
        assert np.allclose(full[name]["gain"],
                           np.asarray(gains) * np.asarray(truth.block[name]["gain"]))
    back = predict(arm.replace(effects=full), rec)
    assert np.allclose(back, predict(arm, sub), atol=1e-9, equal_nan=True)


def test_the_saturated_reference_carries_the_robots_own_share(ref):
    # the robot's own marker offset and capture scale, fitted on (a few patterns of) the
    # recording on top of the reference's own physics, join the reference; a concealed
    # value goes on top of them and its truth is their sum
    from tendon_arm_ros.real_robot.chain import predict

    # the fixture's reference is saturated with a delay and a marker offset: its own
    # values are its entries
    assert ref.own["marker_offset"] == real.entry_values(ref.arm, "marker_offset")
    assert set(ref.own) == {"time_offset", "marker_offset"}
    sub, _ = real._subset(ref.recording, np.random.default_rng(2), 8)
    names = ("marker_offset", "capture_scale")
    base = ref.arm.replace(effects={k: v for k, v in ref.arm.effects.items() if k not in names})
    extra = real.saturated(base, sub, ref.noise_floor_m, names, max_samples=150)
    assert set(extra) == set(names)
    sat = base.replace(effects={**dict(base.effects), **extra})

    def rms(arm):
        return float(np.sqrt(np.nanmean(np.sum((predict(arm, sub) - sub.markers) ** 2, -1))))

    assert rms(sat) < rms(base)
    own = real.entry_values(sat, "marker_offset")
    assert list(own) == ["marker_x", "marker_y", "marker_z"]
    assert np.allclose(list(own.values()), extra["marker_offset"]["offset"])
    assert set(real.entry_values(sat, "capture_scale")) == {
        "scale_error", "scale_translation_x", "scale_translation_y", "scale_translation_z"}
    # nothing new to fit when the arm carries them already
    assert real.saturated(sat, sub, ref.noise_floor_m, names) == {}
    # a concealed offset at the same station: the offsets add, the station stays
    station = extra["marker_offset"]["station"]
    body = real.combined("marker_offset", sat.effects["marker_offset"],
                         {"offset": [1e-3, 0.0, 0.0], "station": station})
    assert body["station"] == station
    assert np.allclose(body["offset"], np.add(extra["marker_offset"]["offset"], [1e-3, 0, 0]))
    truth = real.with_own("marker_offset", {"marker_x": 1e-3}, {"marker_offset": own})
    assert truth["marker_x"] == pytest.approx(1e-3 + own["marker_x"])
    with pytest.raises(ValueError, match="cannot conceal marker_offset at station"):
        real.combined("marker_offset", sat.effects["marker_offset"],
                      {"offset": [0.0, 0.0, 0.0], "station": [2, 0.5]})
    # fields in another order (a hand-written file) are read by name; an entry without
    # every field the parameters describe is refused, not misread
    turned = sat.replace(effects={**dict(sat.effects),
                                  "capture_scale": {"translation": [1e-3, 0.0, 0.0],
                                                    "error": 0.01}})
    assert real.entry_values(turned, "capture_scale") == pytest.approx(
        {"scale_error": 0.01, "scale_translation_x": 1e-3, "scale_translation_y": 0.0,
         "scale_translation_z": 0.0})
    bad = sat.replace(effects={**dict(sat.effects), "capture_scale": {"error": 0.01}})
    with pytest.raises(ValueError, match="is not one the doctor's parameters"):
        real.entry_values(bad, "capture_scale")


def test_a_slice_of_the_real_prover_names_what_was_concealed(ref):
    # a swapped pair and a delay: effects one tip marker can tell apart (a turned capture
    # frame and a marker offset at the tip it cannot always: docs/real_data.md)
    specs = [real.RealTrialSpec(0, 11, "tendon_swap"),
             real.RealTrialSpec(1, 12, "time_offset"),
             real.RealTrialSpec(2, 13, None)]
    # sizes well above the robot's residual: drawn until the effect is large
    report = real.prove_real(None, None, None, specs=_large(ref, specs), ref=ref,
                             candidates=CANDIDATES, fit_samples=60)
    s = report.summary()
    by = {r.truth: r for r in report.results}
    assert not s["errors"]
    assert by["none"].verdict == "none"
    for name in ("tendon_swap", "time_offset"):
        r = by[name]
        assert r.verdict == name, (name, r.verdict, r.reason)
        assert r.final_heldout_m < r.baseline_heldout_m
    assert by["time_offset"].recovered == {"delay": True}, by["time_offset"].checks
    assert math.isfinite(s["top1"]) and "| time_offset |" in report.markdown()


def _large(ref: real.Reference, specs: list[real.RealTrialSpec]) -> list[real.RealTrialSpec]:
    """The specs with seeds whose concealed effect moves the markers by at least twice
    the robot's own residual (a slice must not depend on a draw near the threshold)."""
    out = []
    for s in specs:
        seed = s.seed
        while s.effect is not None:
            rng = np.random.default_rng(seed)
            sub, _ = real._subset(ref.recording, rng, s.patterns)
            _, _, size = real.conceal(ref.arm, sub, s.effect, rng)
            if size > 2 * ref.own_rms_m:
                break
            seed += 1000
        out.append(real.RealTrialSpec(s.index, seed, s.effect, s.patterns))
    return out
