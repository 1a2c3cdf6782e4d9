"""Section IV trajectories: the paper's helix, and the reachable helix of its shape."""

from __future__ import annotations

import numpy as np
import pytest

from tendon_arm_ros.model import curve_parameters, default_arm
from tendon_arm_ros.model.ik import IKSolver
from tendon_arm_ros.model.task_paths import (
    helix,
    paper_helix,
    reachable_helix,
    track,
)

ARM = default_arm()
DEMO_CAP = 250.0  # N


def _turns_and_pitch(W: np.ndarray) -> tuple[float, float, float]:
    angle = np.unwrap(np.arctan2(W[:, 1], W[:, 0]))
    turns = (angle[-1] - angle[0]) / (2 * np.pi)
    radius = float(np.mean(np.hypot(W[:, 0], W[:, 1])))
    rise = W[-1, 2] - W[0, 2]
    return float(turns), radius, float(rise)


def test_reachable_helix_has_the_papers_shape_scaled():
    paper, ours = paper_helix(150), reachable_helix(150)
    p_turns, p_radius, p_rise = _turns_and_pitch(paper)
    turns, radius, rise = _turns_and_pitch(ours)
    assert turns == pytest.approx(p_turns) == pytest.approx(2.0)
    scale = radius / p_radius
    assert 0 < scale < 1
    assert rise == pytest.approx(scale * p_rise)  # the same pitch relative to the radius
    # it starts where the paper's does in angle: on the +x axis
    assert ours[0, 1] == pytest.approx(0.0) and ours[0, 0] == pytest.approx(radius)
    assert ours[0, 2] < paper[0, 2]  # placed lower, where the workspace is wide enough


def test_reachable_helix_is_reached_everywhere_at_the_demo_cap():
    solver = IKSolver(ARM, tension_min=2.0, tension_max=DEMO_CAP)
    result = track(solver, reachable_helix(150))
    assert result.path.all_converged
    assert result.max_error_m <= 1e-6
    assert result.reachable_fraction() == 1.0
    assert result.path.tensions.max() <= DEMO_CAP
    # with room below the cap for the tension loop's transients
    assert result.path.tensions.max() <= 0.92 * DEMO_CAP
    s = curve_parameters(ARM, result.path.tensions).arc_length
    assert np.all(s >= 0.5 * ARM.lengths - 1e-9)


def test_paper_helix_is_planned_and_its_reach_reported():
    solver = IKSolver(ARM, tension_min=2.0, tension_max=DEMO_CAP)
    result = track(solver, paper_helix(150))
    assert result.reachable_fraction() == 0.0  # not one waypoint within 1 mm at 250 N
    assert 0.2 < result.max_error_m < 0.35
    assert result.errors_m[result.worst_index] == result.max_error_m


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"points": 1}, "at least 2 points"),
    ({"radius": 0.0}, "radius > 0"),
    ({"turns": float("nan")}, "finite"),
    ({"start_z": float("inf")}, "finite"),
])
def test_helix_rejects_bad_shapes(kwargs, message):
    with pytest.raises(ValueError, match=message):
        helix(**kwargs)


def test_reachable_helix_rejects_a_bad_scale():
    with pytest.raises(ValueError, match="scale"):
        reachable_helix(scale=-1.0)
