"""Bounded inverse kinematics and Section IV tracking."""

from __future__ import annotations

import numpy as np
import pytest

from tendon_arm_ros.model import curve_parameters, default_arm, forward_kinematics
from tendon_arm_ros.model.ik import IKSolver, solve_box_qp
from tendon_arm_ros.model.trajectory import paper_helix, paper_line, straight_line, track

ARM = default_arm()


def _assert_physical(solver: IKSolver, t: np.ndarray) -> None:
    assert np.all(t >= solver.tension_min - 1e-9) and np.all(t <= solver.tension_max + 1e-9)
    s = curve_parameters(solver.arm, t).arc_length[0]
    assert np.all(s >= solver.arc_length_min_fraction * solver.arm.lengths - 1e-9)


def test_fk_of_the_solution_is_the_target():
    solver = IKSolver(ARM)
    rng = np.random.default_rng(5)
    for t_true in rng.uniform(0, 80, (12, 9)):
        target = forward_kinematics(ARM, t_true).position[0]
        res = solver.solve(target)
        assert res.status == "converged", res.message
        assert res.residual_m <= 1e-6
        np.testing.assert_allclose(forward_kinematics(ARM, res.tensions).position[0], target,
                                   atol=1e-6)
        np.testing.assert_allclose(res.tip_position, target, atol=1e-6)
        _assert_physical(solver, res.tensions)


def test_orientation_weighted_target():
    t_true = np.array([40.0, 5, 0, 0, 30, 10, 12, 0, 3])
    pose = forward_kinematics(ARM, t_true)
    res = IKSolver(ARM, tolerance=1e-7).solve(pose.position[0],
                                              target_orientation=pose.rotation[0],
                                              orientation_weight=0.5)
    assert res.ok
    assert res.orientation_error_rad < 1e-4
    assert res.residual_m < 1e-6


@pytest.mark.parametrize("target", [(1.0, 1.0, 1.0), (0.0, 0.0, -1.5), (0.9, 0.0, -0.5)])
def test_unreachable_targets_are_reported_with_the_closest_tip(target):
    solver = IKSolver(ARM)
    res = solver.solve(target)
    assert res.status == "unreachable" and not res.ok
    assert res.residual_m > 1e-3
    # the reported residual is the real distance of the physical closest configuration
    tip = forward_kinematics(ARM, res.tensions).position[0]
    assert np.linalg.norm(tip - np.asarray(target)) == pytest.approx(res.residual_m, rel=1e-9)
    _assert_physical(solver, res.tensions)
    assert "mm from the target" in res.message


def test_helix_start_stays_19mm_away_whatever_the_cap():
    """DESIGN section 8: with every arc >= 50 % of L the helix start is ~19 mm away,
    closest with ~490 N on one base tendon, for caps of 490 N and more."""
    start = paper_helix()[0]
    residuals = []
    for cap in (500.0, 800.0):
        res = IKSolver(ARM, tension_max=cap).solve(start)
        assert res.status == "unreachable"
        residuals.append(res.residual_m)
        assert res.tensions.max() == pytest.approx(490.0, abs=5.0)
    assert residuals[0] == pytest.approx(0.0195, abs=0.001)
    assert residuals[1] == pytest.approx(residuals[0], abs=1e-6)


def test_no_negative_arc_lengths_even_with_a_high_cap():
    """Unbounded least squares 'reaches' Section IV targets with negative arc lengths
    at a 1 kN cap (DESIGN section 8); the bounded IK never does."""
    solver = IKSolver(ARM, tension_max=1000.0)
    for w in paper_helix(12):
        res = solver.solve(w)
        _assert_physical(solver, res.tensions)


@pytest.mark.parametrize(
    ("target", "kwargs", "message"),
    [
        ((0.1, float("nan"), -1.2), {}, "3 finite numbers"),
        ((0.1, -1.2), {}, "3 finite numbers"),
        ("abc", {}, "target must be"),
        ((0.1, 0.0, -1.3), {"warm_start": [1.0] * 8}, "warm_start must be 9"),
        ((0.1, 0.0, -1.3), {"target_orientation": [1, 2, 3, 4], "orientation_weight": 1.0},
         "unit quaternion"),
    ],
)
def test_invalid_input(target, kwargs, message):
    res = IKSolver(ARM).solve(target, **kwargs)
    assert res.status == "invalid_input"
    assert message in res.message
    assert np.all(np.isnan(res.tensions))


def test_solver_rejects_bad_bounds():
    with pytest.raises(ValueError, match="tension_min < tension_max"):
        IKSolver(ARM, tension_min=10, tension_max=5)
    with pytest.raises(ValueError, match="arc_length_min_fraction"):
        IKSolver(ARM, arc_length_min_fraction=1.5)


def test_paper_line_tracking_under_the_default_limits():
    """DESIGN section 8: with a 300 N cap the line's start is reached and its end
    misses by about 4 cm."""
    result = track(IKSolver(ARM), paper_line())
    s = result.summary()
    assert s["points"] == 150
    assert result.errors_m[0] < 1e-6
    assert 0.03 < result.errors_m[-1] < 0.045
    reached = [k for k, st in enumerate(result.path.statuses) if st == "converged"]
    assert len(reached) >= 130
    assert np.max(result.errors_m[reached]) <= 1e-6
    assert s["discontinuities"] == []  # warm starts keep the tensions continuous
    for t in result.path.tensions:
        assert np.all(t <= 300.0 + 1e-9)


def test_warm_start_keeps_the_path_smooth():
    W = straight_line((0.05, 0.05, -1.3), (0.12, -0.04, -1.28), 40)
    path = IKSolver(ARM).solve_path(W)
    assert path.all_converged
    assert np.max(path.max_tension_step) < 10.0  # N between neighbouring waypoints


def _slsqp_reference(H, g, G, h) -> float:
    from scipy.optimize import minimize

    ref = minimize(lambda z: 0.5 * z @ H @ z + g @ z, np.zeros(g.size), jac=lambda z: H @ z + g,
                   constraints=[{"type": "ineq", "fun": lambda z: h - G @ z,
                                 "jac": lambda z: -G}], method="SLSQP",
                   options={"ftol": 1e-14, "maxiter": 500})
    return float(ref.fun)


def test_active_set_qp_matches_a_reference_solution():
    rng = np.random.default_rng(0)
    for _ in range(20):
        M = rng.normal(size=(9, 9))
        H = M @ M.T + 0.1 * np.eye(9)
        g = rng.normal(size=9)
        G = np.vstack([np.eye(9), -np.eye(9), rng.normal(size=(3, 9))])
        h = rng.uniform(0.1, 1.0, 21)
        x, _ = solve_box_qp(H, g, G, h)
        assert np.all(G @ x <= h + 1e-9)
        assert 0.5 * x @ H @ x + g @ x <= _slsqp_reference(H, g, G, h) + 1e-8
