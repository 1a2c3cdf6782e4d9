"""The one reader of numbers and keys of an arm file (model/params.py), used by the arm
block and the physics: block alike, each raising its own error class."""

from __future__ import annotations

import numpy as np
import pytest

from tendon_arm_ros.model.params import ArmParamsError, check_keys, checked_number
from tendon_arm_ros.physics.params import PhysicsParamsError, _check_keys, _number


def test_numbers_from_yaml_and_numpy_are_read_and_bad_ones_named():
    assert checked_number("1.0e6", "arm.k") == 1.0e6  # YAML 1.1 reads it as a string
    assert checked_number(np.float32(0.5), "arm.k") == 0.5
    for bad, message in ((True, "expected a number"), ("x", "expected a number"),
                         (float("nan"), "must be finite"), (None, "expected a number")):
        with pytest.raises(ArmParamsError, match=f"arm\\.k: {message}"):
            checked_number(bad, "arm.k")
    with pytest.raises(ArmParamsError, match="must be > 0"):
        checked_number(0.0, "arm.k", positive=True)
    with pytest.raises(ArmParamsError, match="must be >= 0"):
        checked_number(-1.0, "arm.k", nonnegative=True)


def test_the_physics_block_raises_its_own_error_class():
    with pytest.raises(PhysicsParamsError, match=r"physics\.friction\.coefficient: must be >= 0"):
        _number(-0.1, "physics.friction.coefficient", nonnegative=True)
    with pytest.raises(PhysicsParamsError, match="unknown key 'wind'"):
        _check_keys({"wind": 1}, {"friction"}, "physics")


def test_unknown_keys_of_any_type_are_named():
    with pytest.raises(ArmParamsError, match=r"arm: unknown key '3' \(allowed: a, b\)"):
        check_keys({3: 1, "a": 2}, {"a", "b"}, "arm")
    check_keys({"a": 1}, {"a", "b"}, "arm")  # allowed keys pass
