"""The physics: block (parsing, errors that name the key and value) and the
``tendon-arm simulate`` command."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from tendon_arm_ros.cli import main
from tendon_arm_ros.model.arm_file import load_arm
from tendon_arm_ros.model.params import ArmParamsError
from tendon_arm_ros.physics import PhysicsParams, PhysicsParamsError, solve

REPO = Path(__file__).resolve().parents[1]
EXAMPLE = REPO / "config" / "arm_physics_example.yaml"


def test_empty_block_is_the_plain_rod():
    p = PhysicsParams.from_dict(None)
    assert not p.has_gravity and not p.has_external_force and not p.has_helix
    assert p.friction == 0.0 and not p.torsion
    assert (p.moment_law, p.axial_reading) == ("compressed", "3K")
    assert PhysicsParams.from_dict({}).to_dict() == {}


def test_example_file_round_trips_and_solves():
    arm = load_arm(EXAMPLE)
    p = PhysicsParams.from_arm(arm)
    assert p.has_gravity and p.friction == 0.05
    assert p.spacers_per_section.tolist() == [10, 8, 6]
    again = PhysicsParams.from_dict(p.to_dict(), n_sections=3)
    assert again.to_dict() == p.to_dict()
    shape = solve(arm, np.array([20.0, 0.0, 5.0, 0.0, 8.0, 0.0, 3.0, 0.0, 1.0]))
    assert shape.converged and shape.positions.shape == (1 + 20 + 24 + 24, 3)


@pytest.mark.parametrize(("block", "message"), [
    ({"gravty": {}}, "unknown key 'gravty'"),
    ({"gravity": {"vector": [0, 0]}}, r"gravity.vector: expected 3 values"),
    ({"gravity": {"linear_density": [0.1, -0.1, 0.1]}},
     r"gravity.linear_density\[1\]: must be >= 0, got -0.1"),
    ({"gravity": {"spacer_mass": [0.1, 0.1, 0.1]}}, "spacers_per_section: required"),
    ({"gravity": {"spacers_per_section": [1, 2.5, 3]}},
     r"spacers_per_section\[1\]: must be a whole number, got 2.5"),
    ({"tip_wrench": {"force": "heavy"}}, r"tip_wrench.force: expected a list of 3 numbers"),
    ({"plane_offset": [0.1, "x", 0.0]}, r"plane_offset\[1\]: expected a number, got 'x'"),
    ({"helix_rate": [0.0, float("nan"), 0.0]}, r"helix_rate\[1\]: must be finite"),
    ({"torsion": {"enabled": "yes"}}, "torsion.enabled: expected true or false, got 'yes'"),
    ({"torsion": {"torsional_stiffness": [1.0, 0.0, 1.0]}},
     r"torsional_stiffness\[1\]: must be > 0"),
    ({"ei_profile": [[1.0, 1.0], [1.0], [1.0, 1.0]]}, r"ei_profile\[1\]: expected 2 values"),
    ({"friction": {"coefficient": -0.1}}, "friction.coefficient: must be >= 0, got -0.1"),
    ({"load_cell": {"gain": [1.0] * 8}}, "load_cell.gain: expected 9 values"),
    ({"constitutive": {"moment_law": "linear"}},
     "moment_law: must be one of compressed, textbook, got 'linear'"),
    ({"constitutive": {"axial_reading": "2K"}}, "axial_reading: must be one of 3K, K"),
    ({"solver": {"steps_per_section": 10}}, "steps_per_section: must be a whole number >= 20"),
    ({"friction": 0.1}, "friction: must be a mapping, got 0.1"),
])
def test_bad_blocks_name_the_key_and_value(block, message):
    with pytest.raises(PhysicsParamsError, match=message):
        PhysicsParams.from_dict(block, source="arm.yaml: physics")
    assert issubclass(PhysicsParamsError, ArmParamsError)


def test_errors_from_an_arm_file_name_the_file(tmp_path):
    data = yaml.safe_load(EXAMPLE.read_text())
    data["physics"]["friction"]["coefficient"] = "lots"
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(data))
    arm = load_arm(bad)
    with pytest.raises(PhysicsParamsError, match=r"bad.yaml: physics.friction.coefficient: "
                                                 r"expected a number, got 'lots'"):
        solve(arm, np.zeros(9))


def test_simulate_command_json(capsys, tmp_path):
    tensions = ["20", "0", "5", "0", "8", "0", "3", "0", "1"]
    plot = tmp_path / "shape.png"
    assert main(["simulate", "--arm", str(EXAMPLE), "--tensions", *tensions, "--json",
                 "--plot", str(plot)]) == 0
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    out = json.loads(capsys.readouterr().out)
    shape = solve(load_arm(EXAMPLE), np.array(tensions, dtype=float))
    assert np.allclose(out["tip_position"], shape.tip_position, atol=1e-12)
    assert len(out["backbone"]) == shape.positions.shape[0]
    assert out["converged"] is True
    # command-line loads replace the file's
    assert main(["simulate", "--tensions", *tensions, "--gravity", "9.81", "0", "0",
                 "--linear-density", "0.06", "0.04", "0.02", "--tip-force", "0", "0.02", "0",
                 "--json"]) == 0
    loaded = json.loads(capsys.readouterr().out)
    assert loaded["tip_position"][0] > out["tip_position"][0] + 1e-3


def test_simulate_command_errors(capsys):
    assert main(["simulate", "--tensions", "1", "2", "3", "4", "5", "6", "7", "8", "9",
                 "--gravity", "0", "0", "-9.81"]) == 2
    assert "--gravity needs a mass" in capsys.readouterr().err
    assert main(["simulate", "--tensions", "1", "2", "3", "4", "5", "6", "7", "8", "-9"]) == 2
    assert "negative" in capsys.readouterr().err
    assert main(["simulate", "--tensions", *["1"] * 9, "--linear-density", "0.1", "0.1"]) == 2
    assert "linear_density: expected 3 values" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["simulate", "--tensions", "1", "2"])
