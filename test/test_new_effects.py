"""The effects real arms have (issue 22): gravity in any direction, a servo's gain, zero
and play, a time offset between the streams, two tendons swapped, a pre-bent backbone,
and what the capture system does to the markers.  Each: its block's errors name the key,
its null values are the plain arm bit for bit, the augmented model and the rod agree
where both have it, a fit recovers a known value, and the prover can conceal it."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from test_doctor_data import STATIONS, nominal_arm, recording_with, schedule_tensions

from tendon_arm_ros.calibration.uncertainty import Z95
from tendon_arm_ros.diagnosis.doctor import Doctor
from tendon_arm_ros.model.arm_file import load_arm
from tendon_arm_ros.model.augmented import AugmentedModel
from tendon_arm_ros.model.effects import Truth, effect, terms_of
from tendon_arm_ros.model.effects.gravity import (
    direction_chart,
    gravity_angles,
    gravity_direction,
)
from tendon_arm_ros.model.effects.time_offset import TimeOffsetError, shift_in_time
from tendon_arm_ros.model.params import ArmParamsError
from tendon_arm_ros.physics import PhysicsParams, PhysicsParamsError, reported_tensions, solve_many
from tendon_arm_ros.recordings import Recording

ROBOT = "config/robots/opencr_v4.yaml"
NEW = ("spool_gain", "zero_offset", "servo_play", "time_offset", "tendon_swap",
       "rest_curvature", "marker_offset", "capture_frame", "capture_scale")
REST = {"curvature": [[0.05, -0.02], [0.0, 0.1], [-0.2, 0.05]]}
CAPTURE = {
    "marker_offset": {"offset": [0.003, -0.002, -0.004]},
    "capture_frame": {"rotation": [0.01, -0.02, 0.03], "translation": [0.001, 0.002, -0.003]},
    "capture_scale": {"error": 0.01, "translation": [0.001, 0.0, -0.002]},
}
ROD_STATIONS = np.array([[1, 1.0], [2, 0.5], [2, 1.0], [3, 0.5], [3, 1.0]])


@pytest.fixture(scope="module")
def robot():
    return load_arm(ROBOT)


def _tensions(n: int = 4, seed: int = 3) -> np.ndarray:
    return np.random.default_rng(seed).uniform(0.0, 30.0, (n, 9))


def _rod(block: dict, t: np.ndarray, stations: np.ndarray = ROD_STATIONS) -> np.ndarray:
    arm = nominal_arm()
    return np.stack([s.markers(stations)
                     for s in solve_many(arm, t, physics=PhysicsParams.from_dict(block))])


def _servo_session(arm, truth: dict, poses: int = 40, seed: int = 0, noise: float = 2e-4,
                   hold: int = 2) -> Recording:
    """A displacement-driven arm's recording: random section bends (so every tendon is
    pulled and released), each held for ``hold`` samples, markers at the ends of the
    sections from ``truth`` plus noise; tensions solved by the nominal model."""
    from tendon_arm_ros.model.factory import model_from_params

    rng = np.random.default_rng(seed)
    q = []
    for _ in range(poses):
        pose = np.zeros(9)
        for sec in range(3):
            angle, pull = rng.uniform(0, 2 * np.pi), rng.uniform(0.0, 0.003)
            pose[3 * sec:3 * sec + 3] = pull * np.cos(angle - np.arange(3) * 2 * np.pi / 3)
        q.extend([pose] * hold)
    q = np.array(q)
    stations = np.array([[1, 1.0], [2, 1.0], [3, 1.0]])
    markers = AugmentedModel(arm, truth).markers(q, stations) \
        + rng.normal(0.0, noise / np.sqrt(3), (q.shape[0], 3, 3))
    return Recording(time=np.arange(q.shape[0]) * 0.5,
                     tensions=model_from_params(arm).tensions(q), marker_stations=stations,
                     markers=markers, segment=np.repeat(np.arange(poses), hold),
                     displacements=q)


# ------------------------------------------------------------------ the blocks
@pytest.mark.parametrize(("block", "message"), [
    ({"zero_offset": {"offset": [0.0] * 8}}, r"effects.zero_offset.offset: expected 9 values"),
    ({"spool_gain": {"gain": [1.0, -1.0] + [1.0] * 7}},
     r"effects.spool_gain.gain\[1\]: must be > 0"),
    ({"servo_play": {"width": -1e-4}}, r"effects.servo_play.width\[0\]: must be >= 0"),
    ({"time_offset": {"delay": "soon"}}, r"effects.time_offset.delay"),
    ({"time_offset": {}}, r"effects.time_offset: missing key 'delay'"),
    ({"tendon_swap": {"pair": ["tendon_1_1"]}}, r"effects.tendon_swap.pair: expected two"),
    ({"tendon_swap": {"pair": ["tendon_1_1", "tendon_4_1"]}},
     r"effects.tendon_swap.pair\[1\]: expected a tendon name"),
    ({"tendon_swap": {"pair": ["1_2", "tendon_1_2"]}}, r"two different tendons"),
    ({"rest_curvature": {"curvature": [0.1, 0.2, 0.3]}},
     r"effects.rest_curvature.curvature: expected 3 pairs"),
    ({"rest_curvature": {"curvature": [[0, 0], [0, "x"], [0, 0]]}},
     r"effects.rest_curvature.curvature\[1\]\[1\]"),
    ({"marker_offset": {"offset": [0.0, 0.0]}}, r"effects.marker_offset.offset: expected 3"),
    ({"marker_offset": {"offset": [0.0] * 3, "station": [4, 1.0]}},
     r"effects.marker_offset.station: need a section 1..3"),
    ({"capture_frame": {"rotation": [0.0, 0.0]}}, r"effects.capture_frame.rotation: expected 3"),
    ({"capture_frame": {"turn": [0.0] * 3}}, r"effects.capture_frame: unknown key 'turn'"),
    ({"capture_scale": {"translation": [0.0] * 3}}, r"effects.capture_scale: missing key 'error'"),
])
def test_a_bad_block_names_the_key(block, message):
    with pytest.raises(ArmParamsError, match=message):
        AugmentedModel(nominal_arm(), block)


def test_the_rod_says_it_has_no_servo():
    for name in ("zero_offset", "spool_gain", "servo_play"):
        with pytest.raises(PhysicsParamsError, match=rf"physics.{name}: the Cosserat rod is "
                                                     "driven by tensions"):
            PhysicsParams.from_dict({name: effect(name).to_block(
                nominal_arm(), np.array([p.initial for p in effect(name).parameters(
                    nominal_arm())]))})


def test_null_values_are_the_plain_arm_bit_for_bit(robot):
    t = _tensions(6)
    q = np.random.default_rng(4).uniform(-0.004, 0.006, (6, 9))
    for arm, x in ((nominal_arm(), t), (robot, q)):
        plain = AugmentedModel(arm, {}).markers(x, ROD_STATIONS)
        for name in NEW:
            e = effect(name)
            entries = e.alternatives(arm) is None and [e.to_block(arm, np.array(
                [p.initial for p in e.parameters(arm)]))]
            for entry in entries or []:
                got = AugmentedModel(arm, {name: entry}).markers(x, ROD_STATIONS)
                np.testing.assert_array_equal(got, plain, err_msg=name)
    assert PhysicsParams.from_dict({"rest_curvature": {"curvature": [[0, 0]] * 3}}) \
        .terms.bent is False
    np.testing.assert_array_equal(_rod({"rest_curvature": {"curvature": [[0, 0]] * 3},
                                        "capture_frame": {"rotation": [0, 0, 0]}}, t[:2]),
                                  _rod({}, t[:2]))


def test_which_arms_each_effect_applies_to():
    assert effect("backlash").drives == {"tension"}
    for name in ("zero_offset", "spool_gain", "servo_play"):
        assert effect(name).drives == {"displacement"} and not effect(name).simulated
    assert effect("servo_play").history and effect("time_offset").history
    assert effect("time_offset").needs_time
    assert not any(effect(n).planned for n in NEW)  # the seeded plan stays as it was


# ------------------------------------------------------------------ gravity anywhere
def test_gravity_chart_covers_the_sphere_without_a_singular_common_case():
    for d in ((0, 0, -1), (0, 0, 1), (1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0),
              (0.3, -0.4, 0.2), (-0.7, 0.1, -0.2)):
        d = np.array(d, dtype=float) / np.linalg.norm(d)
        uv = direction_chart(d)
        np.testing.assert_allclose(gravity_direction(*uv), d, atol=1e-12)
        # conformal and regular there: the chart moves the direction in every way
        step = 1e-6
        J = np.stack([(gravity_direction(*(uv + step * e)) - gravity_direction(*(uv - step * e)))
                      / (2 * step) for e in np.eye(2)], axis=1)
        s = np.linalg.svd(J, compute_uv=False)
        assert s[1] > 0.2 and s[0] / s[1] < 1.0 + 1e-6, (d, s)
    np.testing.assert_array_equal(gravity_direction(0.0, 0.0), [0.0, 0.0, -1.0])
    assert np.allclose(gravity_direction(1e-4, 0.0) - [0, 0, -1], [1e-4, 0, 0], atol=1e-8)
    assert gravity_angles([0, 0, 1]) == (180.0, 0.0)
    assert gravity_angles([1, 0, 0]) == pytest.approx((90.0, 0.0))


@pytest.mark.parametrize("direction", [(0.0, 0.0, 1.0), (0.0, 1.0, 0.0), (-0.5, 0.2, -0.8)])
def test_a_gravity_fit_from_the_effects_starts_finds_upright_and_lying_arms(direction):
    """From the effect's own starts (hanging, upright, lying, the residual's direction)
    a bounded least-squares fit recovers an upright, a lying and a tilted arm's weight;
    the old direction (tilt_x, tilt_y, -1) could describe none of the first two."""
    from scipy.optimize import least_squares

    arm = nominal_arm()
    t, _ = schedule_tensions(steps=2, sweep=4, combined=2)
    t = t[::2]
    g = 9.80665 * np.array(direction) / np.linalg.norm(direction)
    truth = {"gravity": {"vector": g.tolist(), "linear_density": [0.04, 0.03, 0.02]}}
    measured = AugmentedModel(arm, truth).markers(t, STATIONS)
    e = effect("gravity")
    params = e.parameters(arm)
    lo, hi = np.array([p.bounds for p in params]).T

    def res(x):
        return (AugmentedModel(arm, {"gravity": e.to_block(arm, x)}).markers(t, STATIONS)
                - measured).ravel()

    starts = e.starts(arm, np.array([p.initial for p in params]), None)
    assert len(starts) == 6  # hanging, upright and four lying directions
    # fitted from the two starts that explain most at once
    starts = sorted(starts, key=lambda z: float(np.sum(res(z) ** 2)))[:2]
    best = min((least_squares(res, z, bounds=(lo, hi), x_scale=[p.scale for p in params])
                for z in starts), key=lambda r: r.cost)
    found = np.asarray(e.to_block(arm, best.x)["vector"])
    assert np.degrees(np.arccos(np.clip(found @ g / 9.80665 ** 2, -1, 1))) < 0.5
    np.testing.assert_allclose(best.x[:3], [0.04, 0.03, 0.02], rtol=0.02)


def test_gravity_reads_as_tilt_and_azimuth_inside_their_ranges():
    e = effect("gravity")
    for d, tilt, az in (((0, -1, -1), 45.0, -90.0), ((-1, 0.02, 0), 90.0, 178.85)):
        uv = direction_chart(d)
        p = {"linear_density_1": 0.03, "direction_u": uv[0], "direction_v": uv[1]}
        iv = {"linear_density_1": [0.02, 0.04], "direction_u": [uv[0] - 0.02, uv[0] + 0.02],
              "direction_v": [uv[1] - 0.02, uv[1] + 0.02]}
        params, ints = e.readable(p, iv, np.eye(3), Z95)
        assert list(params) == ["linear_density_1", "tilt_deg", "azimuth_deg"]
        assert params["tilt_deg"] == pytest.approx(tilt, abs=0.01)
        assert params["azimuth_deg"] == pytest.approx(az, abs=0.01)
        lo, hi = ints["tilt_deg"]
        assert lo < tilt < hi and hi - lo < 10
        lo, hi = ints["azimuth_deg"]
        assert (lo < az < hi) if lo < hi else (az > lo or az < hi)  # lo > hi: through 180
    # upright: the tilt interval stops at 180, the azimuth is undetermined
    uv = direction_chart([0, 0, 1])
    params, ints = e.readable({"direction_u": uv[0], "direction_v": uv[1]},
                              {"direction_u": [uv[0] - 0.1, uv[0] + 0.1],
                               "direction_v": [uv[1] - 0.1, uv[1] + 0.1]}, None, Z95)
    assert params["tilt_deg"] == 180.0 and ints["tilt_deg"][1] == 180.0
    assert 170.0 < ints["tilt_deg"][0] < 180.0 and ints["azimuth_deg"] == [-180.0, 180.0]
    assert e.readable(params, ints, None, Z95) == (params, ints)  # already read


def test_gravity_is_concealed_on_the_whole_sphere():
    arm = nominal_arm()
    tilts = []
    for seed in range(60):
        truth = Truth(["gravity"])
        effect("gravity").conceal(arm, np.random.default_rng(seed), truth)
        g = np.asarray(truth.block["gravity"]["vector"])
        assert np.linalg.norm(g) == pytest.approx(9.80665)
        tilts.append(truth.recover["tilt_deg"])
        assert gravity_angles(g)[0] == pytest.approx(tilts[-1], abs=1e-9)
    tilts = np.array(tilts)
    assert np.any(tilts == 0) and np.any(tilts == 180) and np.any(tilts == 90)
    assert np.any((tilts > 0) & (tilts < 90)) and np.any((tilts > 90) & (tilts < 180))


# ------------------------------------------------------------------ the servo's effects
def test_servo_gain_zero_and_play_act_on_the_displacements(robot):
    q = np.random.default_rng(5).uniform(-0.004, 0.006, (12, 9))
    gain = np.linspace(0.9, 1.1, 9)
    offset = np.linspace(-5e-4, 5e-4, 9)
    both = AugmentedModel(robot, {"spool_gain": {"gain": gain.tolist()},
                                  "zero_offset": {"offset": offset.tolist()}})
    np.testing.assert_allclose(both.markers(q, ROD_STATIONS),
                               AugmentedModel(robot, {}).markers(q * gain + offset, ROD_STATIONS),
                               atol=1e-12)
    # the play: a reversal smaller than the band moves nothing
    steps = np.array([[0.0] * 9, [0.001] * 9, [0.0009] * 9, [0.0012] * 9])
    played = AugmentedModel(robot, {"servo_play": {"width": 2e-4}}).markers(steps, ROD_STATIONS)
    expected = np.array([[0.0] * 9, [0.0009] * 9, [0.0009] * 9, [0.0011] * 9])
    np.testing.assert_allclose(played, AugmentedModel(robot, {}).markers(expected, ROD_STATIONS),
                               atol=1e-12)
    # a stream continues the play's history, as the batch does
    m = AugmentedModel(robot, {"servo_play": {"width": 2e-4}})
    np.testing.assert_allclose(np.stack([m.markers(row, ROD_STATIONS)[0] for row in steps]),
                               played, atol=1e-12)
    # on a tension-driven arm they pass the inputs
    t = _tensions()
    for name, body in (("zero_offset", {"offset": offset.tolist()}),
                       ("spool_gain", {"gain": gain.tolist()}),
                       ("servo_play", {"width": 2e-4})):
        np.testing.assert_array_equal(AugmentedModel(nominal_arm(), {name: body})
                                      .markers(t, ROD_STATIONS),
                                      AugmentedModel(nominal_arm(), {}).markers(t, ROD_STATIONS))
    terms = terms_of({"spool_gain": {"gain": gain.tolist()},
                      "zero_offset": {"offset": offset.tolist()}}, 3)
    np.testing.assert_allclose(terms.report(q * gain + offset, displacement=True), q,
                               atol=1e-15)


@pytest.mark.parametrize(("name", "block", "truth"), [
    ("zero_offset", {"offset": [0, 3e-4, 0, 0, 0, -2e-4, 0, 0, 0]},
     {"offset_1_2": 3e-4, "offset_2_3": -2e-4}),
    ("spool_gain", {"gain": [1, 1, 1, 1.08, 1, 1, 1, 1, 1]}, {"spool_2_1": 1.08}),
    ("servo_play", {"width": 2e-4}, {"play_width": 2e-4}),
])
def test_the_doctor_recovers_a_servo_effect(robot, name, block, truth):
    rec = _servo_session(robot, {name: block}, poses=36, seed=7)
    doc = Doctor([name], seed=2).fit(rec, robot)
    assert doc.diagnosis_.verdict == name
    for k, v in truth.items():
        lo, hi = doc.chosen_.intervals[k]
        assert lo <= v <= hi, (k, v, lo, hi)
    assert "mm" in doc.diagnosis_.statement or name == "spool_gain"


# ------------------------------------------------------------------ time offset
def test_a_time_offset_reads_the_inputs_of_t_minus_delay():
    x = np.array([[0.0], [1.0], [2.0], [10.0], [11.0]])
    time = np.array([0.0, 1.0, 2.0, 0.0, 1.0])  # two recordings appended: two runs
    np.testing.assert_allclose(shift_in_time(x, time, 0.25)[:, 0],
                               [0.0, 0.75, 1.75, 10.0, 10.75])  # held at the start
    np.testing.assert_allclose(shift_in_time(x, time, -0.5)[:, 0],
                               [0.5, 1.5, 2.0, 10.5, 11.0])  # held at the end
    with pytest.raises(TimeOffsetError, match="3 times for 5 samples"):
        shift_in_time(x, time[:3], 0.1)


def test_a_time_offset_needs_the_times_except_live(robot):
    arm = nominal_arm()
    t = np.repeat(_tensions(6), 2, axis=0)
    time = np.arange(t.shape[0]) * 0.5
    block = {"time_offset": {"delay": 0.3}}
    m = AugmentedModel(arm, block)
    with pytest.raises(TimeOffsetError, match="needs the samples' times"):
        m.markers(t, ROD_STATIONS)
    shifted = shift_in_time(t, time, 0.3)
    np.testing.assert_allclose(m.markers(t, ROD_STATIONS, time=time),
                               AugmentedModel(arm, {}).markers(shifted, ROD_STATIONS), atol=1e-12)
    # the fk node streams single samples without times: live, there is nothing to shift
    np.testing.assert_array_equal(m.tip_pose(t[0]).position,
                                  AugmentedModel(arm, {}).tip_pose(t[0]).position)
    # displacement-driven: the servo stream shifted the same way
    q = np.repeat(np.random.default_rng(2).uniform(-0.004, 0.006, (6, 9)), 2, axis=0)
    np.testing.assert_allclose(
        AugmentedModel(robot, block).markers(q, ROD_STATIONS, time=time),
        AugmentedModel(robot, {}).markers(shift_in_time(q, time, 0.3), ROD_STATIONS),
        atol=1e-12)
    # what the recording holds for the true tensions, and back
    rec = reported_tensions(arm, t, PhysicsParams.from_dict(block), time=time)
    np.testing.assert_allclose(rec, shift_in_time(t, time, -0.3))
    with pytest.raises(ValueError, match="cannot shift them in time"):
        from tendon_arm_ros.sim.shape import PhysicsShapeProvider
        PhysicsShapeProvider(arm.replace(physics=block))


def test_a_time_offset_is_recovered_by_a_fit_along_the_recording_time():
    """The doctor does not pass the recording's times to the model yet (its lead adds
    ``time=rec.time``): the parameter is fitted here through the model's own API."""
    from scipy.optimize import least_squares

    arm = nominal_arm()
    rng = np.random.default_rng(3)
    # a path without holds: 40 waypoints, 6 samples between each, 0.1 s apart
    pts = rng.uniform(0.0, 25.0, (41, 9)) * (rng.random((41, 9)) < 0.4)
    t = np.concatenate([a + np.arange(6)[:, None] / 6 * (b - a)
                        for a, b in itertools.pairwise(pts)])
    time = np.arange(t.shape[0]) * 0.1
    truth = reported_tensions(arm, t, PhysicsParams.from_dict({"time_offset": {"delay": 0.17}}),
                              time=time)  # what a recorder with a 0.17 s lag holds
    measured = AugmentedModel(arm, {}).markers(t, STATIONS) + rng.normal(0, 3e-4, (t.shape[0],
                                                                                  4, 3))
    e = effect("time_offset")

    def res(x):
        return (AugmentedModel(arm, {"time_offset": e.to_block(arm, x)})
                .markers(truth, STATIONS, time=time) - measured).ravel()

    fit = least_squares(res, [0.05], diff_step=[1e-3], bounds=([-1.0], [1.0]))
    assert fit.x[0] == pytest.approx(0.17, abs=0.01)
    assert e.describe(arm, fit.x).startswith("time offset 17")


# ------------------------------------------------------------------ tendon swap
def test_a_tendon_swap_is_found_among_its_alternatives():
    arm = nominal_arm()
    t, _ = schedule_tensions(steps=2, sweep=4, combined=2)
    swap = {"tendon_swap": {"pair": ["tendon_3_2", "tendon_2_1"]}}
    recorded = reported_tensions(arm, t, PhysicsParams.from_dict(swap))
    np.testing.assert_array_equal(recorded[:, [3, 7]], t[:, [7, 3]])
    rod = _rod({}, t[:3])
    np.testing.assert_allclose(AugmentedModel(arm, swap).markers(recorded[:3], ROD_STATIONS),
                               rod, atol=5e-9)  # the model undoes the recording's swap
    measured = AugmentedModel(arm, {}).markers(t, STATIONS) \
        + np.random.default_rng(1).normal(0, 3e-4, (t.shape[0], 4, 3))
    e = effect("tendon_swap")
    alternatives = e.alternatives(arm)
    assert len(alternatives) == 36 and e.parameters(arm) == []
    scores = [np.sum((AugmentedModel(arm, {"tendon_swap": a}).markers(recorded, STATIONS)
                      - measured) ** 2) for a in alternatives]
    best = alternatives[int(np.argmin(scores))]
    assert best == {"pair": ["tendon_2_1", "tendon_3_2"]}
    assert e.describe_entry(arm, best) == "tendons [tendon_2_1, tendon_3_2] swapped"
    with pytest.raises(ValueError, match="discrete"):
        e.to_block(arm, np.zeros(0))


def test_the_doctor_names_a_tendon_swap():
    """A discrete effect has no parameters: the doctor still tries it alone (its single
    candidates once skipped every effect without parameters, so a swap was never named)."""
    rec = recording_with({}, seed=5, steps=2, sweep=4, combined=2)
    rec.tensions = rec.tensions[:, [0, 1, 2, 7, 4, 5, 6, 3, 8]]  # columns 2_1 and 3_2 mixed up
    doc = Doctor(["tendon_swap", "plane_offset"]).fit(rec, nominal_arm())
    assert doc.diagnosis_.verdict == "tendon_swap"
    assert doc.final_effects_["tendon_swap"] == {"pair": ["tendon_2_1", "tendon_3_2"]}


# ------------------------------------------------------------------ a pre-bent backbone
def test_rest_curvature_model_and_rod_agree():
    t = _tensions()
    plain = _rod({}, t)
    for extra, tol in (({}, 1e-9), ({"gravity": {"vector": [1.0, 0.3, -9.7],
                                                 "linear_density": [0.03, 0.02, 0.01]}}, 2e-5),
                       ({"torsion": {"helix_rate": [0.0, 0.5, -0.3]}}, 5e-6)):
        block = {"rest_curvature": REST, **extra}
        rod = _rod(block, t)
        model = AugmentedModel(nominal_arm(), block).markers(t, ROD_STATIONS)
        assert np.max(np.abs(rod - plain)) > 0.02  # visible: centimetres
        np.testing.assert_allclose(model, rod, atol=tol, err_msg=str(list(extra)))
    # the unloaded arm is the arc its rest curvature says: the base section bends its
    # end toward +x of its frame by k L
    k = 0.2
    bb = AugmentedModel(nominal_arm(), {"rest_curvature": {"curvature": [[k, 0], [0, 0],
                                                                         [0, 0]]}})
    L = nominal_arm().lengths[0]
    end = bb.backbone(np.zeros(9), stations=[1.0]).position[0, 1]
    np.testing.assert_allclose(end, [(1 - np.cos(k * L)) / k, 0.0, -np.sin(k * L) / k],
                               atol=1e-12)


def test_the_servos_zero_refers_to_the_rest_shape(robot):
    """(D1)'s l0 is the unloaded arm as built: at the servos' zero a pre-bent arm keeps
    its pretension and its rest bend."""
    block = {"rest_curvature": {"curvature": [[1.0, 0.5], [0.0, -1.0], [0.5, 0.0]]}}
    m = AugmentedModel(robot, block)
    plain = AugmentedModel(robot, {})
    # the tensions of the straight arm at the servos' zero (its pretension, less what the
    # arm's axial squeeze gives back): the rest bend stretches no tendon
    np.testing.assert_allclose(m._prepare(np.zeros(9)), plain._prepare(np.zeros(9)),
                               atol=1e-8)
    bent = m.backbone(np.zeros(9), stations=[1.0]).position[0]
    straight = plain.backbone(np.zeros(9), stations=[1.0]).position[0]
    assert np.linalg.norm(bent[-1] - straight[-1]) > 5e-3  # the arm stays bent


def test_the_doctor_recovers_a_rest_curvature():
    arm = nominal_arm()
    truth = {"curvature": [[0.0, 0.0], [0.04, -0.03], [0.0, 0.06]]}
    rec = recording_with({"rest_curvature": truth}, seed=3, steps=2, sweep=4, combined=4)
    doc = Doctor(["rest_curvature"]).fit(rec, arm)
    assert doc.diagnosis_.verdict == "rest_curvature"
    for (i, c), v in {(2, "x"): 0.04, (2, "y"): -0.03, (3, "y"): 0.06}.items():
        lo, hi = doc.chosen_.intervals[f"curvature_{i}_{c}"]
        assert lo <= v <= hi, (i, c, v, lo, hi)
    assert "deg toward" in doc.diagnosis_.statement


# ------------------------------------------------------------------ the capture system
@pytest.mark.parametrize("name", list(CAPTURE))
def test_capture_effects_model_and_rod_agree(name):
    t = _tensions()
    block = {name: CAPTURE[name]}
    rod = _rod(block, t)
    model = AugmentedModel(nominal_arm(), block).markers(t, ROD_STATIONS)
    assert np.max(np.abs(rod - _rod({}, t))) > 2e-3
    np.testing.assert_allclose(model, rod, atol=1e-9)


def test_capture_effects_compose_in_order_and_before_the_registration():
    arm = nominal_arm().replace(measurement={"registration": {
        "translation": [0.1, 0.0, 0.0], "rotation": [0.0, 0.0, 0.5]}})
    t = _tensions(2)
    stations = np.array([[3, 1.0]])
    base = AugmentedModel(nominal_arm(), {}).backbone(t, stations=[1.0])
    p, R = base.position[:, -1], base.rotation[:, -1]
    off = np.array(CAPTURE["marker_offset"]["offset"])
    rot = np.array(CAPTURE["capture_frame"]["rotation"])
    from scipy.spatial.transform import Rotation

    Rf = Rotation.from_rotvec(rot).as_matrix()
    p1 = p + np.einsum("mij,j->mi", R, off)
    p2 = p1 @ Rf.T + CAPTURE["capture_frame"]["translation"]
    p3 = 1.01 * p2 + CAPTURE["capture_scale"]["translation"]
    Rreg = Rotation.from_rotvec([0.0, 0.0, 0.5]).as_matrix()
    expected = p3 @ Rreg.T + [0.1, 0.0, 0.0]
    got = AugmentedModel(arm, CAPTURE).markers(t, stations)[:, 0]
    np.testing.assert_allclose(got, expected, atol=1e-12)
    # a marker offset [0, 0, -d] at the tip is the measurement block's tip offset d
    d = 0.008
    a = AugmentedModel(nominal_arm(), {"marker_offset": {"offset": [0.0, 0.0, -d]}})
    b = AugmentedModel(nominal_arm().replace(measurement={"tip_marker_offset": d}), {})
    np.testing.assert_allclose(a.markers(t, stations), b.markers(t, stations), atol=1e-15)


@pytest.mark.parametrize(("name", "block", "truth"), [
    ("marker_offset", {"offset": [0.004, -0.003, 0.002]},
     {"marker_x": 0.004, "marker_y": -0.003, "marker_z": 0.002}),
    ("capture_frame", {"rotation": [0.004, -0.003, 0.006], "translation": [0.002, 0.0, -0.001]},
     {"frame_rotation_x": 0.004, "frame_rotation_z": 0.006, "frame_translation_x": 0.002}),
    ("capture_scale", {"error": 0.006, "translation": [0.001, -0.002, 0.0]},
     {"scale_error": 0.006, "scale_translation_y": -0.002}),
])
def test_the_doctor_recovers_a_capture_effect(name, block, truth):
    rec = recording_with({name: block}, seed=9, steps=2, sweep=4, combined=4)
    doc = Doctor([name]).fit(rec, nominal_arm())
    assert doc.diagnosis_.verdict == name
    for k, v in truth.items():
        lo, hi = doc.chosen_.intervals[k]
        assert lo <= v <= hi, (k, v, lo, hi)


def test_the_mock_reports_what_its_physics_block_says():
    """The simulated device builds its shape from the rod: a pre-bent backbone and a
    turned capture frame in its physics: block change the markers it reports."""
    from tendon_arm_ros.sim.shape import PhysicsShapeProvider

    arm = nominal_arm()
    t = np.array([5.0, 0, 0, 0, 3.0, 0, 0, 0, 2.0])
    plain = PhysicsShapeProvider(arm).solve(t).markers
    for block in ({"rest_curvature": REST}, {"capture_frame": CAPTURE["capture_frame"]}):
        got = PhysicsShapeProvider(arm.replace(physics=block)).solve(t).markers
        rod = _rod(block, t[None], PhysicsShapeProvider(arm).marker_stations)[0]
        assert np.max(np.abs(got - plain)) > 1e-3
        np.testing.assert_allclose(got, rod, atol=1e-12)


# ------------------------------------------------------------------ proof
@pytest.mark.parametrize("name", NEW)
def test_every_new_effect_can_be_concealed_and_shows(name, robot):
    e = effect(name)
    arm = robot if "tension" not in e.drives else nominal_arm()
    for seed in range(3):
        truth = Truth([name])
        e.conceal(arm, np.random.default_rng(seed), truth)
        entry = truth.block[name]
        terms_of({name: entry}, arm.n_sections)  # parses
        if e.alternatives(arm) is None:
            recovered = {p.name for p in e.parameters(arm)}
            assert set(truth.recover) <= recovered, (name, truth.recover)
        else:
            assert entry in e.alternatives(arm)
        assert e.describe_entry(arm, entry)


def test_the_simulated_prover_refuses_a_servo_effect():
    from tendon_arm_ros.diagnosis.prove import TrialSpec, generate

    with pytest.raises(ValueError, match="displacement-driven arms only"):
        generate(TrialSpec(0, 1, ("zero_offset",), 3e-4, quick=True), load_arm(), "augmented")


# ------------------------------------------------------------------ friction on servos
def test_displacement_friction_fixed_point_equals_the_joint_solve(robot):
    """Friction on a displacement-driven arm: the outer fixed point (capstan factors
    held, stick-slip states updated along the sequence) lands on the joint solve's
    tensions, where that converges (a short sequence with reversals), and a stream of
    single samples equals the batch."""
    from tendon_arm_ros.model.displacement import actuation_of, rest_path_lengths

    arm = robot.replace(actuation={"mode": "displacement", "series_stiffness": 20000.0,
                                   "pretension": 5.0})
    rng = np.random.default_rng(0)
    q = np.cumsum(rng.normal(0.0, 2e-4, (24, 9)), axis=0)
    block = {"friction": {"coefficient": 0.1}}
    act = actuation_of(arm)

    def d1_residual(t, q):
        # (D1) with the path lengths of the shape whose stick-slip states follow t
        m = AugmentedModel(arm, block)
        m._want_lengths = True
        m._shape(t, [np.array([1.0])] * 3)
        h = act.pretension + act.series_stiffness * (q - rest_path_lengths(arm) + m._lengths_out)
        return np.max(np.abs(t - np.maximum(h, 0.0)))

    def solved(mode, q):
        m = AugmentedModel(arm, block)
        m.friction_solve = mode
        return m._prepare(q), m.markers(q, ROD_STATIONS)

    t_fast, a = solved("fixed_point", q)
    assert d1_residual(t_fast, q) < 5e-8
    assert np.max(np.abs(a - AugmentedModel(arm, {}).markers(q, ROD_STATIONS))) > 1e-4
    # the joint solve converges on the first samples (later it stalls, |F| of N): there
    # the two are the same solution
    t_slow, b = solved("joint", q[:6])
    assert d1_residual(t_slow, q[:6]) < 5e-8
    np.testing.assert_allclose(solved("fixed_point", q[:6])[1], b, atol=1e-10)
    stream = AugmentedModel(arm, block)
    np.testing.assert_allclose(np.stack([stream.markers(row, ROD_STATIONS)[0] for row in q]),
                               a, atol=1e-10)
