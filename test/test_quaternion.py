"""The package's one quaternion converter (model/kinematics.py), for one matrix and batches."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from tendon_arm_ros.model import kinematics as kin


def _rotations() -> np.ndarray:
    """Random rotations plus ones near 180 degrees about each axis (Shepperd's branches
    where the largest term is a diagonal entry, not the trace)."""
    rand = Rotation.random(300, random_state=11).as_matrix()
    near_pi = [Rotation.from_rotvec((np.pi - 1e-3) * np.eye(3)[i] + 1e-4 * np.ones(3))
               .as_matrix() for i in range(3)]
    return np.concatenate([rand, near_pi, np.eye(3)[None]])


def test_one_matrix_and_a_batch_give_the_same_quaternions_as_scipy():
    R = _rotations()
    batch = kin.rotation_to_quaternion(R)
    one = np.array([kin.rotation_to_quaternion(r) for r in R])
    ref = Rotation.from_matrix(R).as_quat()
    ref = np.where(ref[:, 3:4] < 0, -ref, ref)
    np.testing.assert_allclose(batch, ref, atol=1e-12, rtol=0)
    np.testing.assert_allclose(one, ref, atol=1e-12, rtol=0)
    assert one.shape == (R.shape[0], 4) and kin.rotation_to_quaternion(R[0]).shape == (4,)
    assert np.all(batch[:, 3] >= 0)
    assert kin.rotation_to_quaternion(R.reshape(-1, 2, 3, 3)[:1]).shape == (1, 2, 4)


def test_the_quaternion_turns_the_straight_arm_like_its_matrix():
    R = _rotations()
    q = kin.rotation_to_quaternion(R)
    down = np.array([0.0, 0.0, -1.0])  # the straight arm points along -z
    np.testing.assert_allclose(Rotation.from_quat(q).apply(down), R @ down, atol=1e-12)
