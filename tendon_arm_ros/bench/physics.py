"""Benchmarks of the Cosserat-rod solver, each beside a baseline run in the same process.

Baseline: the same rod (same total-wrench formulation, same loads) solved by
textbook scipy shooting, ``solve_ivp`` (RK45, rtol 1e-9) on a flat state
(p, R as 9 numbers, M) per section and ``scipy.optimize.root`` (hybr) on the
base moment.  It doubles as an independent check: the note reports how far the
two solutions are apart.
"""

from __future__ import annotations

import time

import numpy as np

from .common import BenchRow, median_time

SECTION = "physics"
ANCHORS = ("docs/design.md §10 anchors: tdcr-modeling C++ Cosserat ≈ 100 ms per 2-section solve, "
           "sub-segment Cosserat ≈ 1 s, PyElastica-style dynamic relaxation: seconds per pose")
GRAVITY = {"vector": [9.81, 0.0, 0.0], "linear_density": [0.06, 0.04, 0.02]}


class ScipyShooting:
    """Reference shooting solver: solve_ivp + root on the same equations (straight
    routing, distributed gravity, rigid torsion, compressed moment law)."""

    def __init__(self, arm, physics) -> None:
        self.arm = arm
        self.g = np.asarray(physics.gravity, dtype=float)
        self.rho = np.asarray(physics.linear_density, dtype=float)
        L = arm.lengths
        self.L = L
        self.ei = arm.effective_bending_stiffness
        self.ea = 3.0 * arm.axial_stiffness * L
        self.ga = physics.shear_stiffness
        beta = np.cumsum(arm.joint_offsets)
        angles = (np.arange(3) * 2.0 * np.pi / 3.0)[None, :] - arm.plane_offsets[:, None] \
            - beta[:, None]
        r = arm.tendon_radii[..., None] * np.stack([np.cos(angles), np.sin(angles),
                                                    np.zeros_like(angles)], axis=-1)
        self.r = r.reshape(-1, 3)
        self.section_of = np.repeat(np.arange(arm.n_sections), 3)
        # distal mass at the start of each section
        self.mass_after = np.concatenate([np.cumsum((self.rho * L)[::-1])[::-1][1:], [0.0]])

    def _rhs(self, i: int, tau: np.ndarray):
        e_t = np.array([0.0, 0.0, -1.0])
        ft = tau.sum() * e_t
        mt = np.cross(self.r, e_t).T @ tau
        inv_se = np.array([1.0 / self.ga, 1.0 / self.ga, 1.0 / self.ea[i]])
        ei, L, rho, g = self.ei[i], self.L[i], self.rho[i], self.g
        m_after = self.mass_after[i]

        def rhs(s: float, y: np.ndarray) -> np.ndarray:
            R = y[3:12].reshape(3, 3)
            M = y[12:15]
            N = g * (m_after + rho * (L - s))
            v = e_t + (R.T @ N - ft) * inv_se
            m_b = R.T @ M - mt
            u = np.array([m_b[0], m_b[1], 0.0]) / ei * np.linalg.norm(v)
            uhat = np.array([[0.0, -u[2], u[1]], [u[2], 0.0, -u[0]], [-u[1], u[0], 0.0]])
            pdot = R @ v
            return np.concatenate([pdot, (R @ uhat).ravel(), np.cross(N, pdot)])

        return rhs

    def shoot(self, tensions: np.ndarray, m0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        from scipy.integrate import solve_ivp

        y = np.concatenate([np.zeros(3), np.eye(3).ravel(), m0])
        for i in range(self.arm.n_sections):
            tau = np.where(self.section_of >= i, tensions, 0.0)
            sol = solve_ivp(self._rhs(i, tau), (0.0, self.L[i]), y, method="RK45",
                            rtol=1e-9, atol=1e-12)
            y = sol.y[:, -1]
        return y[12:15], y[:3]

    def solve(self, tensions: np.ndarray, m0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        from scipy.optimize import root

        res = root(lambda m: self.shoot(tensions, m)[0], m0, method="hybr", tol=1e-12)
        return res.x, self.shoot(tensions, res.x)[1]


def run(quick: bool = False) -> list[BenchRow]:
    from ..model import kinematics as kin
    from ..model.arm_file import default_arm
    from ..physics import (
        PhysicsParams,
        simulate_sequence,
        simulate_sequences,
        solve,
        solve_many,
    )
    from ..physics.solver import _initial_moment, _setup_for

    arm = default_arm()
    physics = PhysicsParams.from_dict({"gravity": GRAVITY})
    plain = PhysicsParams()
    rng = np.random.default_rng(7)
    repeat = 3 if quick else 15
    base_t = np.array([20.0, 0.0, 5.0, 0.0, 8.0, 0.0, 3.0, 0.0, 1.0])
    steps = [base_t + 0.2 * k * np.array([1, 0, 0, 0, 1, 0, 0, 0, 1.0]) for k in range(repeat + 1)]
    rows: list[BenchRow] = []

    # --- warm-started sequence (what the mock hardware does at a low rate) --------------
    first = solve(arm, steps[0], physics=physics)
    baseline = ScipyShooting(arm, physics)
    warm_times, warm_iters = [], []
    prev = first
    for t in steps[1:]:
        t0 = time.perf_counter()
        prev = solve(arm, t, initial=prev, physics=physics)
        warm_times.append(time.perf_counter() - t0)
        warm_iters.append(prev.iterations)
    base_times = []
    m_prev = first.state.base_moment
    tip_base = None
    for t in steps[1:]:
        t0 = time.perf_counter()
        m_prev, tip_base = baseline.solve(t, m_prev)
        base_times.append(time.perf_counter() - t0)
    agree = float(np.abs(prev.tip_position - tip_base).max())
    rows.append(BenchRow(
        SECTION, "warm-started 3-section solve with gravity", 1e3 * float(np.median(warm_times)),
        "ms", "scipy solve_ivp(RK45) + root shooting, warm", 1e3 * float(np.median(base_times)),
        "<= 20 ms at 1e-6 m",
        f"median of {len(warm_times)} steps of 0.2 N; Newton iterations "
        f"{int(np.median(warm_iters))}; tip agrees with the baseline to {agree:.1e} m; "
        f"{ANCHORS}"))

    # --- cold solves -----------------------------------------------------------------
    colds = rng.uniform(0.0, 40.0, size=(3 if quick else 8, 9))
    cold_times, cold_base = [], []
    setup, _ = _setup_for(arm, physics)
    worst = 0.0
    for t in colds:
        t0 = time.perf_counter()
        shape = solve(arm, t, physics=physics)
        cold_times.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        guess = _initial_moment(setup, t[None], None)[0]
        _, tip_b = baseline.solve(t, guess)
        cold_base.append(time.perf_counter() - t0)
        worst = max(worst, float(np.abs(shape.tip_position - tip_b).max()))
    rows.append(BenchRow(
        SECTION, "cold 3-section solve with gravity", 1e3 * float(np.median(cold_times)), "ms",
        "scipy solve_ivp(RK45) + root shooting, cold", 1e3 * float(np.median(cold_base)),
        "<= 200 ms at 1e-6 m",
        f"{len(colds)} random tension sets 0-40 N, both from the load-free shape's moment; "
        f"worst tip disagreement {worst:.1e} m; {ANCHORS}"))

    # --- batched cold solves (the doctor's prover solves many poses at once) ------------
    batch = rng.uniform(0.0, 40.0, size=(16, 9))
    t_batch = median_time(lambda: solve_many(arm, batch, physics=physics),
                          repeat=1 if quick else 3, warmup=1)
    t_single = median_time(lambda: solve(arm, batch[0], physics=physics),
                           repeat=2 if quick else 5, warmup=1)
    rows.append(BenchRow(
        SECTION, "batched cold solve with gravity (16 poses), per pose", 1e3 * t_batch / 16, "ms",
        "one cold solve", 1e3 * t_single, "", "solve_many: one vectorised shot per Newton "
        "iteration for the whole batch"))

    # --- many recordings with the same physics (the prover's null runs, for example) ---
    friction = PhysicsParams.from_dict({"gravity": GRAVITY, "friction": {"coefficient": 0.1}})
    n_rec, n_samples = (4, 4) if quick else (8, 8)
    recordings = np.cumsum(rng.uniform(-1.0, 2.0, size=(n_rec, n_samples, 9)), axis=1) + 5.0
    recordings = np.clip(recordings, 0.0, None)
    t0 = time.perf_counter()
    simulate_sequences(arm, recordings, physics=friction)
    t_many = (time.perf_counter() - t0) / (n_rec * n_samples)
    t0 = time.perf_counter()
    for rec in recordings:
        simulate_sequence(arm, rec, physics=friction)
    t_one = (time.perf_counter() - t0) / (n_rec * n_samples)
    rows.append(BenchRow(
        SECTION, f"simulate_sequences ({n_rec} recordings x {n_samples} samples), per sample",
        1e3 * t_many, "ms", "simulate_sequence, one recording at a time", 1e3 * t_one, "",
        "gravity and friction, random walks of the tensions (steps up to 2 N)"))

    # --- no external force: one integration, versus the closed-form model ---------------
    t_rod = median_time(lambda: solve(arm, base_t, physics=plain), repeat=repeat, warmup=1)
    t_cc = median_time(lambda: kin.backbone(arm.with_variant("consistent"), base_t),
                       repeat=repeat * 5, warmup=2)
    rows.append(BenchRow(
        SECTION, "solve without external forces (no shooting)", 1e3 * t_rod, "ms",
        "constant-curvature backbone (consistent variant)", 1e3 * t_cc, "",
        "the same shape to 1e-12 m; the ratio is the price of the rod integrator"))
    return rows
