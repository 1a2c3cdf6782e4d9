"""Bounded inverse kinematics and Section IV tracking."""

from __future__ import annotations

import numpy as np
import pytest

from tendon_arm_ros.model import curve_parameters, default_arm, forward_kinematics
from tendon_arm_ros.model.ik import ConstantCurvatureKinematics, IKSolver, solve_box_qp
from tendon_arm_ros.model.task_paths import (
    paper_helix,
    paper_line,
    reachable_helix,
    straight_line,
    track,
)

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
    """docs/design.md §10: with every arc >= 50 % of L the helix start is ~19 mm away,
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
    at a 1 kN cap (docs/design.md §10); the bounded IK never does."""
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
    """docs/design.md §10: with a 300 N cap the line's start is reached and its end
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


# --- one branch along a path -------------------------------------------------------------

DEMO_CAP = 250.0  # N, the main job's cap


def _demo_solver(**kw) -> IKSolver:
    return IKSolver(ARM, tension_min=2.0, tension_max=DEMO_CAP, **kw)


def _step_limit(solver: IKSolver, W: np.ndarray, path) -> np.ndarray:
    steps = np.maximum(np.linalg.norm(np.diff(W, axis=0), axis=1),
                       np.linalg.norm(np.diff(path.tip_positions, axis=0), axis=1))
    return np.r_[0.0, np.maximum(solver.max_excursion_steps * steps, solver.MIN_EXCURSION)]


@pytest.mark.parametrize("name", ["line", "reachable helix", "paper helix"])
def test_no_excursion_between_waypoints_beyond_a_few_path_steps(name):
    """The tip, moved by tensions interpolated linearly between neighbouring solutions (as
    the driver does), stays within 3 path steps of the straight segment between them: the
    IK does not change branch along the path, not even where every waypoint is clipped."""
    W = {"line": paper_line(), "reachable helix": reachable_helix(),
         "paper helix": paper_helix()}[name]
    solver = _demo_solver()
    path = solver.solve_path(W)
    assert path.wide_steps == []
    limit = _step_limit(solver, W, path)
    assert np.all(path.excursions_m <= limit + 1e-12), np.max(path.excursions_m / limit[1:].min())
    # measured independently of the solver's own check: FK along the interpolated tensions
    u = np.linspace(0, 1, 17)[1:-1, None]
    for k in range(1, len(W)):
        a, b = path.tensions[k - 1], path.tensions[k]
        tips = forward_kinematics(ARM, a + u * (b - a)).position
        p0, p1 = path.tip_positions[k - 1], path.tip_positions[k]
        chord = np.linalg.norm(p1 - p0)
        # distance to the segment is at most the distance to the nearer end point
        far = np.min(np.linalg.norm(tips[:, None] - np.stack([p0, p1])[None], axis=2), axis=1)
        assert far.max() <= limit[k] + chord, (k, far.max())
    for t in path.tensions:
        _assert_physical(solver, t)


def test_a_branch_jump_is_caught_and_resolved_by_continuation():
    """Two tension sets with the same tip: moving linearly between them swings the tip
    by millimetres while the path moves by a tenth of one.  A path step that lands on
    the other set is re-solved through intermediate targets and ends beside the set it
    came from."""
    solver = _demo_solver()
    target = np.array([0.12, 0.05, -1.33])
    rng = np.random.default_rng(1)
    solutions = [solver.solve(target, warm_start=rng.uniform(2, 200, 9), search=False)
                 for _ in range(30)]
    solutions = [s for s in solutions if s.ok]
    pairs = [(a, b) for i, a in enumerate(solutions) for b in solutions[i + 1:]]
    swing = [solver.excursion(a.tensions, b.tensions, a.tip_position, b.tip_position)
             for a, b in pairs]
    a, b = pairs[int(np.argmax(swing))]
    assert max(swing) > 3 * solver.MIN_EXCURSION
    W = target + np.array([[0.0, 0.0, 0.0], [1e-4, 0.0, 0.0], [2e-4, 0.0, 0.0]])

    class JumpingSolver(IKSolver):
        """Lands waypoint 1 on the other branch, as a restart from seeds used to."""
        jumped = False

        def _continue(self, w, start):
            if not self.jumped and np.allclose(w, W[1]):
                self.jumped = True
                return self.solve(w, warm_start=b.tensions, search=False)
            return super()._continue(w, start)

    jumping = JumpingSolver(ARM, tension_min=2.0, tension_max=DEMO_CAP)
    path = jumping.solve_path(W, warm_start=a.tensions)
    assert jumping.jumped
    assert path.subdivided == [1] and path.wide_steps == []
    assert path.all_converged
    assert np.all(path.excursions_m <= _step_limit(jumping, W, path))
    assert np.abs(path.tensions[1] - a.tensions).max() < np.abs(b.tensions - a.tensions).max()


def test_clipped_waypoints_exit_early_near_the_closest_tip():
    """Along the paper's helix every waypoint is outside the workspace: each stops once it
    no longer improves, with well under half the iterations of solves run until they are
    stationary, and ends within 0.5 % of their residual."""
    W = paper_helix()
    path = _demo_solver().solve_path(W)
    assert path.unreachable_indices == list(range(len(W)))
    patient = _demo_solver(max_iterations=400)
    patient.STALL_FRACTION = 0.0
    full = patient.solve_path(W)
    iterations = sum(r.iterations for r in path.results)
    assert iterations < 0.5 * sum(r.iterations for r in full.results)
    assert max(r.iterations for r in path.results[1:]) < patient.max_iterations // 4
    assert np.all(path.residuals_m <= 1.005 * full.residuals_m)


def test_the_ik_takes_any_model_with_fk_and_an_exact_jacobian():
    """The model enters only through IKKinematics: a model whose tip sits 5 cm further out
    in x is tracked to the shifted targets with the same tensions."""
    base = ConstantCurvatureKinematics(ARM)
    shift = np.array([0.05, 0.0, 0.0])

    class Shifted:
        def pose(self, t):
            p, R = base.pose(t)
            return p + shift, R

        def pose_and_jacobian(self, t, orientation):
            p, R, J = base.pose_and_jacobian(t, orientation)
            return p + shift, R, J

        def positions(self, T):
            return base.positions(T) + shift

    W = straight_line((0.05, 0.05, -1.3), (0.12, -0.04, -1.28), 20)
    plain = IKSolver(ARM).solve_path(W)
    shifted = IKSolver(ARM, kinematics=Shifted()).solve_path(W + shift)
    assert plain.all_converged and shifted.all_converged
    np.testing.assert_allclose(shifted.tip_positions, W + shift, atol=1e-6)
    np.testing.assert_allclose(shifted.tensions, plain.tensions, atol=1e-3)


def test_path_with_an_invalid_waypoint_keeps_the_rest():
    W = straight_line((0.05, 0.05, -1.3), (0.12, -0.04, -1.28), 10)
    W[4] = np.nan
    path = IKSolver(ARM).solve_path(W)
    assert path.statuses[4] == "invalid_input" and "finite" in path.results[4].message
    assert all(s == "converged" for k, s in enumerate(path.statuses) if k != 4)
