"""Arm file loading and validation."""

from __future__ import annotations

import math

import numpy as np
import pytest
import yaml

from tendon_arm_ros.model import ArmParamsError, default_arm, load_arm
from tendon_arm_ros.model.arm_file import default_arm_path, params_from_dict
from tendon_arm_ros.model.params import joint_names


def test_default_arm_is_table_one(paper_reference):
    table = paper_reference["table_I_simulation_parameters"]
    arm = default_arm()
    np.testing.assert_allclose(arm.lengths, table["length_m"])
    np.testing.assert_allclose(arm.tendon_radii[:, 0], table["tendon_radius_m"])
    # PyYAML reads "1.0e6" as a string (YAML 1.1), hence the float()
    np.testing.assert_allclose(arm.axial_stiffness,
                               [float(v) for v in table["axial_stiffness_K_N_per_m"]])
    np.testing.assert_allclose(arm.bending_stiffness, table["bending_stiffness_B"])
    np.testing.assert_allclose(arm.joint_offsets, table["joint_offset_beta_rad"])
    assert arm.variant == "paper"
    assert arm.joint_names == joint_names(3) == [
        "tendon_1_1", "tendon_1_2", "tendon_1_3", "tendon_2_1", "tendon_2_2", "tendon_2_3",
        "tendon_3_1", "tendon_3_2", "tendon_3_3"]


def test_round_trip_through_yaml(tmp_path):
    arm = default_arm()
    path = tmp_path / "arm.yaml"
    arm.save(path)
    again = load_arm(path)
    for key in ("lengths", "tendon_radii", "axial_stiffness", "bending_stiffness",
                "joint_offsets", "plane_offsets"):
        np.testing.assert_array_equal(getattr(arm, key), getattr(again, key))
    assert again.limits == arm.limits


def _base() -> dict:
    return yaml.safe_load(default_arm_path().read_text())


@pytest.mark.parametrize(
    ("mutate", "expected"),
    [
        (lambda d: d["arm"]["sections"][1].update(length=-0.2),
         r"arm.sections\[1\].length: must be > 0, got -0.2"),
        (lambda d: d["arm"]["sections"][0].update(bending_stiffness=float("nan")),
         r"arm.sections\[0\].bending_stiffness: must be finite"),
        (lambda d: d["arm"]["sections"][2].update(tendon_radius=[0.002, 0.002]),
         r"arm.sections\[2\].tendon_radius: expected one radius or a list of 3, got 2"),
        (lambda d: d["arm"]["sections"][0].update(stifness=1.0),
         r"arm.sections\[0\]: unknown key 'stifness'"),
        (lambda d: d.update(extra=1), r"unknown key 'extra'"),
        (lambda d: d["arm"]["sections"][0].pop("length"),
         r"arm.sections\[0\]: missing key 'length'"),
        (lambda d: d["arm"].update(variant="mine"), r"arm.variant: must be one of"),
        (lambda d: d["limits"].update(tension_max=-1.0), r"limits.tension_max: must be >= 0"),
        (lambda d: d["arm"]["sections"][0].update(length="long"),
         r"arm.sections\[0\].length: expected a number, got 'long'"),
        (lambda d: d["arm"].update(sections=[]), r"arm.sections: must be a non-empty list"),
        (lambda d: d["arm"]["sections"][0].update(
            segments=[{"fraction": 0.5, "bending_stiffness": 1.0},
                      {"fraction": 0.4, "bending_stiffness": 1.0}]),
         r"segments: fractions must sum to 1"),
    ],
)
def test_invalid_arm_files_name_the_key_and_value(tmp_path, mutate, expected):
    data = _base()
    mutate(data)
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ArmParamsError, match=expected) as info:
        load_arm(path)
    assert str(path) in str(info.value)


def test_broken_yaml_and_missing_file(tmp_path):
    bad = tmp_path / "broken.yaml"
    bad.write_text("arm:\n  sections: [\n    - {length: 1\n")
    with pytest.raises(ArmParamsError, match=r"broken.yaml: broken YAML at line \d+"):
        load_arm(bad)
    with pytest.raises(ArmParamsError, match="cannot read arm file"):
        load_arm(tmp_path / "nope.yaml")
    with pytest.raises(ArmParamsError, match="top level must be a mapping"):
        params_from_dict([1, 2, 3])


def test_any_number_of_sections():
    data = {"arm": {"sections": [
        {"length": 0.3, "tendon_radius": 0.004, "axial_stiffness": 1e4, "bending_stiffness": 1.0}
        for _ in range(5)]}}
    arm = params_from_dict(data)
    assert arm.n_sections == 5 and arm.n_tendons == 15
    assert len(arm.joint_names) == 15 and arm.joint_names[-1] == "tendon_5_3"
    assert math.isclose(arm.total_length, 1.5)
