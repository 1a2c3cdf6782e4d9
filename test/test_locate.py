"""Step 1: the residual split into components that separate effects, in words."""

from __future__ import annotations

import numpy as np
from test_doctor_data import nominal_arm, recording_with

from tendon_arm_ros.diagnosis.locate import bending_frames, locate
from tendon_arm_ros.model.constant_curvature import ConstantCurvatureModel


def _locate(effects, **kw):
    rec = recording_with(effects, seed=7, **kw)
    arm = nominal_arm()
    pred = ConstantCurvatureModel(arm).markers(rec.tensions, rec.marker_stations)
    return locate(rec, arm, pred, noise_floor_m=5e-4)


def test_lying_arm_weight_is_a_world_direction_present_at_zero_tension():
    loc = _locate({"gravity": {"vector": [9.81, 0, 0], "linear_density": [0.01, 0.01, 0.005]}})
    d = np.asarray(loc["world"]["mean_vector_m"])
    assert d[0] / np.linalg.norm(d) > 0.9 and loc["world"]["mean_share"] > 0.3
    text = " ".join(loc["sentences"])
    assert "common world offset" in text and "lowest tensions" in text
    assert loc["per_section_rms_m"]["3"] > loc["per_section_rms_m"]["1"]


def test_friction_shows_a_loading_unloading_hysteresis():
    loc = _locate({"friction": {"coefficient": 0.2}})
    assert loc["hysteresis_m"] > 1e-3 and loc["hysteresis_pairs"] > 10
    assert "hysteresis" in " ".join(loc["sentences"])
    assert "common world offset" not in " ".join(loc["sentences"])


def test_plane_offset_is_tangential_and_stiffness_radial():
    po = _locate({"plane_offset": {"offset": [0.0, 0.15, 0.0]}})
    st = _locate({"stiffness": {"scale": [1.0, 0.85, 1.0]}})
    assert po["bending_plane_share"]["tangential"] > 0.5
    assert st["bending_plane_share"]["radial"] > 0.5


def test_null_is_at_the_noise_floor():
    loc = _locate({})
    assert loc["rms_m"] < 1.25 * 5e-4 * 1.1
    assert "consistent with noise alone" in " ".join(loc["sentences"])


def test_bending_frames_are_orthonormal():
    arm = nominal_arm()
    t = np.random.default_rng(0).uniform(0, 40, (5, 9))
    f = bending_frames(arm, t, np.array([[1, 1.0], [3, 0.5]]))
    gram = np.einsum("tkab,tkcb->tkac", f, f)
    np.testing.assert_allclose(gram, np.broadcast_to(np.eye(3), gram.shape), atol=1e-12)
