"""Path planning on the doctor's augmented model (model/planning.py)."""

from __future__ import annotations

import numpy as np
import pytest

from tendon_arm_ros.model import kinematics as kin
from tendon_arm_ros.model.arm_file import load_arm
from tendon_arm_ros.model.augmented import AugmentedModel
from tendon_arm_ros.model.constant_curvature import ConstantCurvatureModel
from tendon_arm_ros.model.ik import CONVERGED, INVALID_INPUT, IKSolver
from tendon_arm_ros.model.planning import PLANNING_LOAD_TOLERANCE, ModelPlanner
from tendon_arm_ros.model.task_paths import paper_line

CAP = 250.0
TILTED_WEIGHT = {"gravity": {"vector": [1.7, 0.0, -9.66],
                             "linear_density": [0.06, 0.04, 0.02]}}
FRICTION = {"friction": {"coefficient": 0.05}}
LOAD_CELL = {"load_cell_bias": {"bias": [0.5, -0.3, 0.0, 0.0, 0.2, 0.0, 0.0, 0.0, 0.4]},
             "load_cell_gain": {"gain": [1.02, 1.0, 0.97, 1.0, 1.0, 1.0, 1.01, 1.0, 1.0]}}


@pytest.fixture(scope="module")
def arm():
    return load_arm().with_variant("consistent")


@pytest.fixture(scope="module")
def line():
    return paper_line(40)[:34]  # the reachable part at 250 N


def _augmented(arm, *blocks):
    effects: dict = {}
    for b in blocks:
        effects.update(b)
    return AugmentedModel(arm.replace(effects=effects))


def _independent_tips(arm, effects, commanded, initial=None):
    """The augmented model's tips along the commanded tensions, from a fresh model."""
    model = AugmentedModel(arm.replace(effects=effects))
    c = commanded if initial is None else np.vstack([initial, commanded])
    tips = model.tip_pose(c).position
    return tips if initial is None else tips[1:]


def test_nominal_model_plans_exactly_like_the_ik(arm, line):
    planner = ModelPlanner(ConstantCurvatureModel(arm), tension_max=CAP)
    plan = planner.plan(line)
    ref = IKSolver(arm, tension_max=CAP).solve_path(line)
    np.testing.assert_array_equal(plan.tensions, ref.tensions)
    np.testing.assert_array_equal(plan.commanded, ref.tensions)
    assert plan.rounds == 0 and plan.statuses == ref.statuses


def test_gravity_and_friction_are_compensated_along_the_path(arm, line):
    effects = {**TILTED_WEIGHT, **FRICTION}
    model = _augmented(arm, TILTED_WEIGHT, FRICTION)
    planner = ModelPlanner(model, tension_max=CAP, tolerance=2e-4)
    plan = planner.plan(line)
    assert plan.rounds >= 2
    converged = np.array([s == CONVERGED for s in plan.statuses])
    assert converged.mean() >= 0.9, plan.messages
    # checked by an independent evaluation of the augmented model, not the planner's
    tips = _independent_tips(arm, effects, plan.commanded)
    miss = np.linalg.norm(tips - line, axis=1)
    assert np.all(miss[converged] <= 2e-4 + PLANNING_LOAD_TOLERANCE)
    # the planner's copy of the model stops its fixed point at PLANNING_LOAD_TOLERANCE
    np.testing.assert_allclose(miss, plan.residuals_m, atol=PLANNING_LOAD_TOLERANCE)
    # the nominal plan on the same arm misses by centimetres: the effect is real
    nominal = ModelPlanner(ConstantCurvatureModel(arm), tension_max=CAP).plan(line)
    nominal_miss = np.linalg.norm(_independent_tips(arm, effects, nominal.commanded) - line,
                                  axis=1)
    assert np.sqrt(np.mean(nominal_miss ** 2)) > 20 * np.sqrt(np.mean(miss[converged] ** 2))
    assert np.sqrt(np.mean(nominal_miss ** 2)) > 3e-3


def test_friction_direction_follows_the_planned_history(arm, line):
    """The same waypoints planned forward and backward need different tensions
    (loading vs unloading), and each plan is right for its own direction."""
    effects = dict(FRICTION)
    planner = ModelPlanner(_augmented(arm, FRICTION), tension_max=CAP, tolerance=2e-4)
    forward = planner.plan(line)
    backward = planner.plan(line[::-1])
    middle = len(line) // 2
    t_fwd = forward.tensions[middle]
    t_bwd = backward.tensions[len(line) - 1 - middle]
    assert np.max(np.abs(t_fwd - t_bwd)) > 0.5  # N: hysteresis, not averaged away
    for plan, targets in ((forward, line), (backward, line[::-1])):
        tips = _independent_tips(arm, effects, plan.commanded)
        ok = np.array([s == CONVERGED for s in plan.statuses])
        assert ok.mean() >= 0.9
        assert np.max(np.linalg.norm(tips - targets, axis=1)[ok]) <= 2e-4 + PLANNING_LOAD_TOLERANCE


def test_load_cell_model_is_inverted(arm, line):
    model = _augmented(arm, LOAD_CELL)
    plan = ModelPlanner(model, tension_max=CAP).plan(line)
    bias = np.array(LOAD_CELL["load_cell_bias"]["bias"])
    gain = np.array(LOAD_CELL["load_cell_gain"]["gain"])
    np.testing.assert_allclose(plan.commanded, gain * plan.tensions + bias)
    # the tendons feel the nominal solution: the shape is the nominal model's
    nominal_tips = kin.forward_kinematics(arm, plan.tensions).position
    ok = np.array([s == CONVERGED for s in plan.statuses])
    assert np.max(np.linalg.norm(nominal_tips - line, axis=1)[ok]) <= 1e-4


def test_commands_stay_inside_the_driver_limits(arm, line):
    model = _augmented(arm, TILTED_WEIGHT, LOAD_CELL)
    planner = ModelPlanner(model, tension_min=1.0, tension_max=CAP)
    far = np.vstack([line, [[0.9, 0.0, -0.6]]])  # the last one is out of reach
    plan = planner.plan(far)
    assert np.all(plan.commanded <= CAP + 1e-9) and np.all(plan.commanded >= 1.0 - 1e-9)
    s = kin.arc_lengths(planner.nominal, plan.tensions.reshape(-1, 3, 3))
    assert np.all(s >= 0.5 * planner.nominal.lengths - 1e-9)
    assert plan.statuses[-1] != CONVERGED
    assert "mm from the target" in plan.messages[-1]
    assert plan.residuals_m[-1] > 0.05


def test_bad_waypoints_get_a_reason(arm):
    planner = ModelPlanner(_augmented(arm, TILTED_WEIGHT), tension_max=CAP)
    with pytest.raises(ValueError, match="shape"):
        planner.plan(np.zeros((3, 2)))
    plan = planner.plan(np.array([[0.0, 0.0, -1.38], [np.nan, 0.0, -1.3]]))
    assert plan.statuses[1] == INVALID_INPUT and "finite" in plan.messages[1]
    assert plan.statuses[0] == CONVERGED


def test_a_load_cell_correction_that_leaves_no_range_is_refused(arm):
    model = _augmented(arm, {"load_cell_bias": {"bias": [300.0] + [0.0] * 8}})
    with pytest.raises(ValueError, match="no tension range"):
        ModelPlanner(model, tension_max=CAP)


def test_batched_newton_steps_solve_the_same_qp_as_the_active_set_method(arm, monkeypatch):
    """The planner's batched step (model/planning.py) against the IK's general active-set
    QP, on steps that push tendons through the floor, the cap and the arc-length limit."""
    import tendon_arm_ros.model.ik as ik_module
    from tendon_arm_ros.model.ik import solve_box_qp

    fallbacks = []

    def counted(*args, **kwargs):
        fallbacks.append(1)
        return solve_box_qp(*args, **kwargs)

    monkeypatch.setattr(ik_module, "solve_box_qp", counted)

    planner = ModelPlanner(_augmented(arm, TILTED_WEIGHT), tension_max=CAP)
    solver = planner.solver
    rng = np.random.default_rng(7)
    m = 400
    t = rng.uniform(0.0, 60.0, (m, 9))
    t[rng.random((m, 9)) < 0.3] = 0.0  # on the floor
    t[rng.random((m, 9)) < 0.05] = CAP  # on the cap
    t[:40, 6:] = solver._through_max[2] / 3.0 - 1.0  # tip section near its arc limit
    t[40:80, 0] = CAP - 5.0  # near the cap
    t = np.clip(t, 0.0, CAP)
    J = kin.jacobian(planner.nominal, t)
    error = rng.normal(0.0, 0.02, (m, 3))  # 2 cm requests: many steps hit a bound
    batched = planner._newton_steps(t, J, error)
    assert len(fallbacks) < m // 10  # the batch itself solved nearly all of them
    for k in range(m):
        Jk = J[k]
        H = Jk.T @ Jk + (1e-4 * np.max(np.sum(Jk * Jk, axis=0)) + 1e-18) * np.eye(9)
        g = -Jk.T @ error[k]
        h = np.maximum(solver._h(t[k]), 0.0)
        d, _ = solve_box_qp(H, g, solver._G, h, list(np.flatnonzero(h <= 1e-9)))
        step = batched[k] - t[k]
        assert np.all(solver._G @ step <= h + 1e-9), f"step {k} leaves the constraints"
        # H is ill-conditioned along tension directions the tip does not see: compare the
        # objective and the tip motion, not the tensions (the batch may be the better one)
        objective, reference = (0.5 * x @ H @ x + g @ x for x in (step, d))
        assert objective <= reference + 1e-9 * abs(reference), f"step {k}"
        assert np.linalg.norm(Jk @ (step - d)) <= 1e-6 * (1.0 + np.linalg.norm(Jk @ d))
    # the batch really met bounds (the test is not only of free steps)
    assert np.mean(np.any((batched <= 1e-12) & (t > 0), axis=1)) > 0.1
    assert np.any((batched >= CAP - 1e-9) & (t < CAP))
    assert np.any(np.isclose(batched[:40, 6:].sum(axis=1), solver._through_max[2]))
