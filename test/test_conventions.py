"""One sign convention for the bending-plane offset across the model, the physics
simulator and the cosserat reference: the pattern turns in the same sense as beta."""

from __future__ import annotations

import json

import numpy as np

from tendon_arm_ros.model import default_arm, section_end_frames
from tendon_arm_ros.physics import solve


def test_plane_offset_has_one_sign_everywhere(shared_data):
    cases = json.loads((shared_data / "cosserat_golden.json").read_text())["cases"]
    case = next(c for c in cases if c["case"] == "plane_offset")
    offsets = np.array(case["effects"]["plane_offset_rad"])
    t = np.array(case["tensions"]).reshape(-1)
    arm = default_arm().with_variant("consistent")
    reference = np.array(case["section_end_positions"])
    # the model's own parameter, with the reference's sign
    model = section_end_frames(arm.replace(plane_offsets=offsets), t).position[0]
    np.testing.assert_allclose(model, reference, atol=5e-9)
    # the simulator, from either block, agrees
    from_arm = solve(arm.replace(plane_offsets=offsets), t).section_end_positions
    from_physics = solve(arm.replace(physics={"plane_offset": offsets.tolist()}),
                         t).section_end_positions
    np.testing.assert_allclose(from_arm, reference, atol=5e-8)
    np.testing.assert_allclose(from_physics, from_arm, atol=1e-10)
