"""Adding an effect is one definition: a toy effect written here (one modulus error for
the whole backbone, as if every section were cut from one rod of the wrong grade) is
registered, and the augmented model, the Cosserat rod, the doctor and the prover pick it
up without a line of theirs changing."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import pytest
from test_doctor_data import STATIONS, nominal_arm, schedule_tensions

from tendon_arm_ros.diagnosis.doctor import Doctor
from tendon_arm_ros.diagnosis.prove import TrialSpec, effect_groups, prove
from tendon_arm_ros.model.augmented import AugmentedModel
from tendon_arm_ros.model.effects import (
    Effect,
    Key,
    Parameter,
    Terms,
    Truth,
    effect_names,
    register,
    unregister,
)
from tendon_arm_ros.model.params import ArmParams, ArmParamsError
from tendon_arm_ros.physics import PhysicsParams, solve_many
from tendon_arm_ros.recordings import Recording


class Modulus(Effect):
    name = "modulus"
    short = "one Young's modulus error for every section"
    keys = (Key("scale", 1, "1", "E of the whole backbone scaled"),)
    summary = "the backbone's Young's modulus scaled (every section alike)"
    signature = "every section bends too much or too little by the same factor"
    assumption = "E from the data sheet"
    headline = "modulus scale {scale}"
    prover_group = "material"
    prover_rank = 9

    def read(self, get, body: Mapping[str, Any], n: int, where: str) -> dict[str, Any]:
        return {"scale": float(get("scale", positive=True)[0])}

    def contribute(self, values: Mapping[str, Any], terms: Terms) -> None:
        terms.stiffness_scale = np.full(terms.n, values["scale"])

    def parameters(self, arm: ArmParams) -> list[Parameter]:
        return [Parameter("scale", "1", 1.0, (0.3, 3.0), (0.5, 2.0), 0.05)]

    def to_block(self, arm: ArmParams, x: np.ndarray) -> dict[str, Any]:
        return {"scale": float(x[0])}

    def conceal(self, arm: ArmParams, rng: np.random.Generator, truth: Truth) -> None:
        scale = float(np.exp(rng.choice([-1.0, 1.0]) * rng.uniform(0.1, 0.3)))
        truth.block[self.name] = {"scale": scale}
        truth.recover["scale"] = scale


@pytest.fixture
def modulus():
    e = register(Modulus())
    try:
        yield e
    finally:
        unregister(e.name)
    assert "modulus" not in effect_names()


def test_the_model_and_the_rod_evaluate_the_new_effect(modulus):
    arm = nominal_arm()
    t = np.random.default_rng(2).uniform(0.0, 30.0, (3, 9))
    stations = np.array([[1, 1.0], [3, 1.0]])
    block = {"modulus": {"scale": 1.2}}
    same_by_section = {"stiffness": {"scale": [1.2, 1.2, 1.2]}}
    model = AugmentedModel(arm, block).markers(t, stations)
    np.testing.assert_array_equal(model, AugmentedModel(arm, same_by_section).markers(t, stations))
    assert np.max(np.abs(model - AugmentedModel(arm, {}).markers(t, stations))) > 1e-3
    rod = PhysicsParams.from_dict(block)
    shapes = [s.markers(stations) for s in solve_many(arm, t, physics=rod)]
    np.testing.assert_allclose(np.stack(shapes), model, atol=1e-6)
    assert PhysicsParams.from_dict(rod.to_dict()).to_dict() == {"modulus": {"scale": 1.2}}
    with pytest.raises(ArmParamsError, match=r"effects.modulus.scale: must be > 0"):
        AugmentedModel(arm, {"modulus": {"scale": -1.0}})


def test_the_doctor_names_and_fits_the_new_effect(modulus):
    arm = nominal_arm()
    t, seg = schedule_tensions()
    truth = AugmentedModel(arm, {"modulus": {"scale": 0.85}})
    markers = truth.markers(t, STATIONS) + np.random.default_rng(4).normal(0.0, 3e-4,
                                                                          (t.shape[0], 4, 3))
    rec = Recording(time=np.arange(t.shape[0]) * 0.25, tensions=t, marker_stations=STATIONS,
                    markers=markers, segment=seg, source="synthetic.csv")
    doc = Doctor(["modulus", "plane_offset"]).fit(rec, arm)
    assert doc.diagnosis_.verdict == "modulus"
    lo, hi = doc.diagnosis_.to_dict()["findings"][0]["intervals"]["scale"]
    assert lo <= 0.85 <= hi
    assert "modulus scale 0.85" in doc.diagnosis_.statement


def test_the_prover_conceals_and_scores_the_new_effect(modulus):
    assert "modulus" in effect_groups()["material"]
    spec = TrialSpec(0, 11, ("modulus",), 3e-4, quick=True, candidates=("modulus", "gravity"))
    result = prove(specs=[spec], backend="sequential", source="physics").results[0]
    assert result.source == "physics" and not result.error
    assert result.verdict == ["modulus"] and result.correct
    assert result.recovered == {"scale": True}
