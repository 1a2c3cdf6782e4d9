"""The arm's frames as TF publishes them, without ROS (model/frames.py): the section-end
frames of the kernel's plain-float path equal the backbone's, the chain of relative
transforms composes back to them, and a mount is validated and normalised."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tendon_arm_ros.model import frames
from tendon_arm_ros.model import kinematics as kin
from tendon_arm_ros.model.arm_file import load_arm
from tendon_arm_ros.model.factory import load_model
from tendon_arm_ros.model.frames import section_frames


@pytest.mark.parametrize("variant", ["paper", "consistent"])
def test_section_ends_of_the_single_path_are_the_backbones(variant):
    rng = np.random.default_rng(7)
    arm = load_arm()
    twisted = arm.replace(joint_offsets=np.array([0.3, -0.7, 1.1]))
    worst = 0.0
    for a in (arm, twisted):
        for t in rng.uniform(0.0, 150.0, (25, 9)):
            fast = kin.section_end_frames(a, t, variant=variant)
            bb = kin.backbone(a, t, variant=variant, stations=[1.0])
            tip = kin.forward_kinematics(a, t, variant=variant)
            worst = max(worst, np.abs(fast.position[0] - bb.position[0, 1:]).max(),
                        np.abs(fast.rotation[0] - bb.rotation[0, 1:]).max(),
                        np.abs(fast.position[0, -1] - tip.position[0]).max())
    assert worst < 1e-14  # measured 6e-16: the same numbers, summed in another order


def test_the_model_helper_uses_the_models_frames_and_falls_back_to_its_backbone():
    model = load_model()
    t = np.array([60.0, 15.0, 0.0, 0.0, 30.0, 5.0, 8.0, 0.0, 2.5])

    class BackboneOnly:  # an ArmModel without section_frames (an augmented model's case)
        arm = model.arm

        def backbone(self, tensions, stations_per_section=20, stations=None):
            return model.backbone(tensions, stations_per_section, stations)

    a, b = section_frames(model, t), section_frames(BackboneOnly(), t)
    assert a.position.shape == (1, 3, 3) and a.rotation.shape == (1, 3, 3, 3)
    np.testing.assert_allclose(a.position, b.position, atol=1e-15)
    np.testing.assert_allclose(a.rotation, b.rotation, atol=1e-15)


def test_the_chain_composes_back_to_the_frames_in_the_base():
    model = load_model()
    ends = section_frames(model, np.array([0.0, 80.0, 5.0, 30.0, 0.0, 0.0, 0.0, 12.0, 0.0]))
    chain = frames.chain(ends.position[0], ends.rotation[0])
    # composed with scipy's rotations, not the module's own
    p, R = np.zeros(3), Rotation.identity()
    for k, (t, q) in enumerate(chain):
        p, R = R.apply(t) + p, R * Rotation.from_quat(q)
        np.testing.assert_allclose(p, ends.position[0, k], atol=1e-14)
        np.testing.assert_allclose(R.as_matrix(), ends.rotation[0, k], atol=1e-14)
    # the module's compose agrees
    tp, qp = chain[0]
    for t, q in chain[1:]:
        tp, qp = frames.compose((tp, qp), (t, q))
    np.testing.assert_allclose(tp, ends.position[0, -1], atol=1e-14)


def test_a_mount_is_validated_and_normalised():
    m = frames.mount([0.1, 0.2, 0.3], [0.0, 0.0, 3.0, 4.0])
    np.testing.assert_allclose(m.quaternion, [0.0, 0.0, 0.6, 0.8])
    assert m.normalised_from == pytest.approx(5.0)
    R = Rotation.from_quat([0.0, 0.0, 0.6, 0.8])
    expected = R.apply([[1.0, 0.0, 0.0]]) + np.array([0.1, 0.2, 0.3])
    np.testing.assert_allclose(m.apply([[1.0, 0.0, 0.0]]), expected, atol=1e-15)
    for t, q, why in (([0, 0], [0, 0, 0, 1], "needs 3"), ([0, 0, np.nan], [0, 0, 0, 1],
                      "not finite"), ([0, 0, 0], [0, 0, 0, 0], "zero norm"),
                      ([0, 0, 0], [1, 0, 0], "needs 4"), ([0, 0, 0], [np.inf, 0, 0, 1],
                                                         "not finite")):
        with pytest.raises(frames.FrameError, match=why):
            frames.mount(t, q)
    for name, why in (("", "non-empty"), ("/world", "leading slash"), ("a b", "whitespace"),
                      (None, "non-empty")):
        with pytest.raises(frames.FrameError, match=why):
            frames.check_frame_id(name, "mount_parent_frame")
    assert frames.check_frame_id("world", "x") == "world"
