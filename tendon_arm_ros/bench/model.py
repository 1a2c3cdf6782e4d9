"""Model benchmarks: FK (single and batch), Jacobian, IK per waypoint — each beside a
baseline measured in the same run."""

from __future__ import annotations

import statistics
import time

import numpy as np

from .common import BenchRow, median_time, paired_median_times

SECTION = "model"


def naive_fk(arm, tensions) -> tuple[np.ndarray, np.ndarray]:
    """Baseline: a direct transcription of eqs. (5)-(16) with 4x4 homogeneous
    matrices and the paper's 0.1 N nudge for the straight case (as in Section IV)."""
    t = np.asarray(tensions, dtype=float).reshape(arm.n_sections, 3).copy()
    n = arm.n_sections
    ang = np.arange(3) * 2 * np.pi / 3
    s = np.empty(n)
    b = np.zeros((n, 2))
    for i in range(n - 1, -1, -1):
        if np.ptp(t[i]) == 0:
            t[i, 0] += 0.1
        s[i] = arm.lengths[i] - t[i:].sum() / (3 * arm.axial_stiffness[i])
        own = s[i] * arm.tendon_radii[i, 0] * np.array([np.sum(t[i] * np.cos(ang)),
                                                        np.sum(t[i] * np.sin(ang))])
        if i < n - 1:
            c, sn = np.cos(-arm.joint_offsets[i + 1]), np.sin(-arm.joint_offsets[i + 1])
            own = own + np.array([[c, -sn], [sn, c]]) @ b[i + 1]
        b[i] = own
    T = np.eye(4)
    for i in range(n):
        phi = np.hypot(*b[i]) / arm.bending_stiffness[i]
        th = np.arctan2(b[i, 1], b[i, 0])
        lam = s[i] / phi

        def rz(a):
            return np.array([[np.cos(a), -np.sin(a), 0, 0], [np.sin(a), np.cos(a), 0, 0],
                             [0, 0, 1, 0], [0, 0, 0, 1]])

        ry = np.array([[np.cos(-phi), 0, np.sin(-phi), 0], [0, 1, 0, 0],
                       [-np.sin(-phi), 0, np.cos(-phi), 0], [0, 0, 0, 1]])
        A = rz(th) @ ry @ rz(-th)
        A[:3, 3] = [lam * (1 - np.cos(phi)) * np.cos(th), lam * (1 - np.cos(phi)) * np.sin(th),
                    -lam * np.sin(phi)]
        T = T @ rz(-arm.joint_offsets[i]) @ A
    return T[:3, 3], T[:3, :3]


def _scipy_ik_baseline(arm, solver, waypoints) -> tuple[list[float], list[float]]:
    """scipy least_squares (trf, box bounds, 2-point numerical Jacobian) per waypoint,
    warm-started — the reference of docs/design.md §10."""
    from scipy.optimize import least_squares

    from ..model import forward_kinematics

    times, residuals = [], []
    x0 = np.full(arm.n_tendons, solver.tension_min + 1.0)
    for w in waypoints:
        t0 = time.perf_counter()
        sol = least_squares(lambda t, w=w: forward_kinematics(arm, t).position[0] - w, x0,
                            bounds=(solver.tension_min, solver.tension_max), jac="2-point",
                            xtol=1e-12, ftol=1e-12, gtol=1e-12)
        times.append(time.perf_counter() - t0)
        residuals.append(float(np.linalg.norm(sol.fun)))
        x0 = sol.x
    return times, residuals


def run(quick: bool = False) -> list[BenchRow]:
    from ..model import default_arm, forward_kinematics, jacobian
    from ..model.ik import IKSolver
    from ..model.kinematics import central_difference_jacobian
    from ..model.task_paths import paper_helix, paper_line, reachable_helix, straight_line

    arm = default_arm()
    rng = np.random.default_rng(0)
    t = rng.uniform(0, 100, arm.n_tendons)
    reps = 300 if quick else 3000
    rows: list[BenchRow] = []

    fk_single = median_time(lambda: forward_kinematics(arm, t), repeat=reps)
    fk_naive = median_time(lambda: naive_fk(arm, t), repeat=max(reps // 5, 50))
    rows.append(BenchRow(SECTION, "FK, one configuration", fk_single * 1e6, "us",
                         "naive 4x4-matrix transcription", fk_naive * 1e6, "<= 20 us median"))

    n_batch = 20_000 if quick else 100_000
    T = rng.uniform(0, 100, (n_batch, arm.n_tendons))
    forward_kinematics(arm, T[:1000])
    batch_times = []
    for _ in range(3 if quick else 7):
        t0 = time.perf_counter()
        forward_kinematics(arm, T)
        batch_times.append(time.perf_counter() - t0)
    rate = n_batch / statistics.median(batch_times)
    loop_n = 500 if quick else 2000
    t0 = time.perf_counter()
    for row in T[:loop_n]:
        forward_kinematics(arm, row)
    loop_rate = loop_n / (time.perf_counter() - t0)
    rows.append(BenchRow(SECTION, f"FK, batch of {n_batch}", rate, "configs/s",
                         "loop of single calls", loop_rate, ">= 1e6 configs/s"))

    j_exact = median_time(lambda: jacobian(arm, t), repeat=reps // 3)
    j_cd = median_time(lambda: central_difference_jacobian(arm, t), repeat=reps // 3)
    err = float(np.abs(jacobian(arm, t) - central_difference_jacobian(arm, t)).max())
    rows.append(BenchRow(SECTION, "Jacobian, exact (complex step)", j_exact * 1e6, "us",
                         "central differences, step 1e-3 (batched)", j_cd * 1e6, "",
                         f"max |exact - CD| = {err:.1e} m/N"))

    # the line at the arm's 300 N cap (as before); the helices at the demo's 250 N cap
    solver = IKSolver(arm)
    demo_solver = IKSolver(arm, tension_min=2.0, tension_max=250.0)
    n_base = 8 if quick else 25
    for name, W, ik in (("line", paper_line(), solver),
                        ("reachable helix", reachable_helix(), demo_solver)):
        path = ik.solve_path(W)
        reached = [k for k, st in enumerate(path.statuses) if st == "converged"]
        base_t, base_res = _scipy_ik_baseline(arm, ik, W[:n_base])
        note = (f"solve_path: {len(reached)}/{len(W)} reached, max residual of reached "
                f"{path.residuals_m[reached].max() if reached else float('nan'):.1e} m, "
                f"largest excursion between waypoints {path.excursions_m.max() * 1e3:.1f} "
                f"mm; scipy baseline on the first {n_base} points, its median residual "
                f"{statistics.median(base_res):.1e} m")
        rows.append(BenchRow(SECTION, f"IK per waypoint along a path, {name}",
                             statistics.median(path.solve_seconds) * 1e3, "ms",
                             "scipy least_squares, numerical Jacobian",
                             statistics.median(base_t) * 1e3,
                             "<= 1 ms median, >= 30x the baseline", note))
    # the paper's helix lies outside the bounded workspace: every waypoint is clipped
    W = paper_helix()
    path = demo_solver.solve_path(W)
    clipped = [k for k, st in enumerate(path.statuses) if st != "converged" and k > 0]
    base_t, base_res = _scipy_ik_baseline(arm, demo_solver, W[:n_base])
    rows.append(BenchRow(SECTION, "IK per clipped waypoint, paper helix (250 N)",
                         statistics.median(path.solve_seconds[clipped]) * 1e3, "ms",
                         "scipy least_squares, numerical Jacobian",
                         statistics.median(base_t) * 1e3, "<= 5 ms median",
                         f"{len(clipped)} clipped waypoints, worst "
                         f"{path.solve_seconds[clipped].max() * 1e3:.1f} ms, up to "
                         f"{path.residuals_m.max() * 1e3:.0f} mm from the request; largest "
                         f"excursion {path.excursions_m.max() * 1e3:.1f} mm; scipy's median "
                         f"residual {statistics.median(base_res) * 1e3:.0f} mm"))
    # the in-process half of the plan service: 150 points of its benchmark line
    line = straight_line((-0.05, 0.4, -1.0), (0.1, 0.2, -1.05), 150)
    plan_s = median_time(lambda: solver.solve_path(line), repeat=3 if quick else 10, warmup=1)
    rows.append(BenchRow(SECTION, "solve_path, 150-point plan line (in process)",
                         plan_s * 1e3, "ms", "paper: 10 ms/point x 150", 1500.0,
                         "<= 150 ms"))
    rows.append(_augmented_planning_row(quick))
    return rows


def _augmented_planning_row(quick: bool) -> BenchRow:
    """Planning on the doctor's augmented model (model/planning.py) against the nominal
    model, the same 150-point reachable helix at the demo's 250 N cap."""
    from tendon_arm_ros.model.arm_file import load_arm
    from tendon_arm_ros.model.augmented import AugmentedModel
    from tendon_arm_ros.model.constant_curvature import ConstantCurvatureModel
    from tendon_arm_ros.model.planning import ModelPlanner
    from tendon_arm_ros.model.task_paths import reachable_helix

    arm = load_arm().with_variant("consistent")
    effects = {"gravity": {"vector": [1.7, 0.0, -9.66], "linear_density": [0.06, 0.04, 0.02]},
               "friction": {"coefficient": 0.03}}
    waypoints = reachable_helix(150)
    nominal = ModelPlanner(ConstantCurvatureModel(arm), tension_max=250.0)
    augmented = ModelPlanner(AugmentedModel(arm.replace(effects=effects)), tension_max=250.0)
    plan = augmented.plan(waypoints)
    t_nominal, t_augmented = paired_median_times(
        lambda: nominal.plan(waypoints), lambda: augmented.plan(waypoints),
        repeat=3 if quick else 10)
    return BenchRow(SECTION, "plan on the augmented model (gravity + friction), 150-point "
                    "reachable helix", t_augmented * 1e3, "ms", "nominal model, same path",
                    t_nominal * 1e3, "within 2x of nominal",
                    f"{plan.rounds} rounds; {sum(s == 'converged' for s in plan.statuses)}/150 "
                    f"within {plan.residuals_m.max() * 1e3:.2f} mm on the augmented model")
