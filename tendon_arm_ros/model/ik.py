"""Inverse kinematics in tension space with physical bounds.

The paper (Section IV) steps tensions with the pseudo-inverse of a
central-difference Jacobian and no bounds.  Unbounded, the model "reaches"
targets with negative or over-compressed arc lengths (docs/design.md §10), so
here every iterate satisfies

* ``tension_min <= t <= tension_max`` for all nine tendons, and
* ``s_i >= arc_length_min_fraction * L_i`` for every section, which by eq. (6)
  is the *linear* constraint ``sum of tensions through section i <=
  3 K_i L_i (1 - fraction)``.

Each iteration is a Levenberg-Marquardt step with the exact Jacobian: the small
convex QP ``min |J d + r|^2 + mu |d|^2`` over those constraints, solved by a
primal active-set method (9 variables, at most 21 constraints).  As ``mu``
shrinks the step tends to the minimum-norm Gauss-Newton step, so along a path
the solution stays close to the previous waypoint.  A target the bounded model
cannot reach ends at a constrained stationary point; it is reported as
``unreachable`` with the closest tip found and the residual, never as success; the
iteration stops as soon as such a target stops improving.

Along a path (:meth:`IKSolver.solve_path`) only the first waypoint may search from
fresh starting points; every later one continues from the previous solution, so the
arm stays on one solution branch.  Each step is checked: the tip's excursion while the
tensions move linearly from one waypoint's solution to the next (as the driver
interpolates them) may be at most a few path steps; a step that swings wider is
re-solved as a continuation through intermediate targets.

The model enters only through :class:`IKKinematics` (tip pose and its exact
Jacobian), so an augmented model can be tracked the same way.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from . import kinematics as kin
from .params import ArmParams

CONVERGED = "converged"
UNREACHABLE = "unreachable"
INVALID_INPUT = "invalid_input"


@dataclass(frozen=True)
class IKResult:
    status: str
    tensions: np.ndarray
    tip_position: np.ndarray
    residual_m: float
    iterations: int
    message: str = ""
    orientation_error_rad: float = 0.0

    @property
    def ok(self) -> bool:
        return self.status == CONVERGED


class WaypointStatuses:
    """What a path's per-waypoint ``statuses`` say as a whole."""

    statuses: list[str]

    @property
    def all_converged(self) -> bool:
        return all(s == CONVERGED for s in self.statuses)

    @property
    def unreachable_indices(self) -> list[int]:
        return [k for k, s in enumerate(self.statuses) if s != CONVERGED]


@dataclass(frozen=True)
class PathResult(WaypointStatuses):
    results: list[IKResult]
    tensions: np.ndarray
    tip_positions: np.ndarray
    statuses: list[str]
    residuals_m: np.ndarray
    max_tension_step: np.ndarray = field(default_factory=lambda: np.zeros(0))
    discontinuities: list[int] = field(default_factory=list)
    #: (N,) m: largest distance of the tip from the straight segment between waypoints
    #: k-1 and k while the tensions move linearly between their solutions (0 for k = 0)
    excursions_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    #: waypoints whose step was re-solved through intermediate targets
    subdivided: list[int] = field(default_factory=list)
    #: waypoints whose step still swings wider than the limit (a branch change)
    wide_steps: list[int] = field(default_factory=list)
    #: (N,) s: wall time spent on each waypoint (its step check included)
    solve_seconds: np.ndarray = field(default_factory=lambda: np.zeros(0))


class IKKinematics(Protocol):
    """What the IK needs of a model: the tip pose of tensions and its exact Jacobian."""

    def pose(self, tensions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Tip position (3,) and rotation (3, 3) of one tension set (9,)."""
        ...

    def pose_and_jacobian(self, tensions: np.ndarray, orientation: bool
                          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position, rotation and the exact Jacobian (3, 9), or (6, 9) with the tip's
        angular velocity (base frame) below the position rows when ``orientation``."""
        ...

    def positions(self, tensions: np.ndarray) -> np.ndarray:
        """Tip positions (M, 3) of a batch of tension sets (M, 9)."""
        ...


class ConstantCurvatureKinematics:
    """The paper's model (eqs. (5)-(16)); the Jacobian by complex step, exact to rounding."""

    def __init__(self, arm: ArmParams) -> None:
        self.arm = arm
        self._eye = np.eye(arm.n_tendons)

    def pose(self, tensions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p, R = kin.forward_kinematics_single(self.arm, tensions)
        return np.array(p), np.array(R)

    def pose_and_jacobian(self, tensions: np.ndarray, orientation: bool
                          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        pert = tensions[None, :] + 1j * kin._COMPLEX_STEP * self._eye
        pose = kin.forward_kinematics(self.arm, pert)
        p = pose.position[0].real
        R = pose.rotation[0].real
        Jp = (pose.position.imag / kin._COMPLEX_STEP).T
        if not orientation:
            return p, R, Jp
        dR = pose.rotation.imag / kin._COMPLEX_STEP  # (9, 3, 3)
        W = dR @ R.T
        Jw = np.stack([W[:, 2, 1], W[:, 0, 2], W[:, 1, 0]], axis=0)
        return p, R, np.vstack([Jp, Jw])

    def positions(self, tensions: np.ndarray) -> np.ndarray:
        return kin.forward_kinematics(self.arm, tensions).position


def solve_box_qp(H: np.ndarray, g: np.ndarray, G: np.ndarray, h: np.ndarray,
                 active: list[int] | None = None, max_iter: int = 60,
                 tol: float = 1e-12) -> tuple[np.ndarray, list[int]]:
    """Primal active-set method for ``min 0.5 x'Hx + g'x  s.t.  G x <= h`` from the
    feasible point x = 0 (requires h >= 0 and H positive definite).

    Returns the minimiser and the final working set (a warm start for the next call).
    """
    n = g.size
    x = np.zeros(n)
    work = [i for i in (active or []) if h[i] <= tol]
    for _ in range(max_iter):
        grad = H @ x + g
        k = len(work)
        if k:
            Gw = G[work]
            kkt = np.zeros((n + k, n + k))
            kkt[:n, :n] = H
            kkt[:n, n:] = Gw.T
            kkt[n:, :n] = Gw
            rhs = np.concatenate([-grad, np.zeros(k)])
            try:
                sol = np.linalg.solve(kkt, rhs)
            except np.linalg.LinAlgError:
                sol = np.linalg.lstsq(kkt, rhs, rcond=None)[0]
            p, lam = sol[:n], sol[n:]
        else:
            p = np.linalg.solve(H, -grad)
            lam = np.zeros(0)
        if math.sqrt(float(p @ p)) <= 1e-12 * (1.0 + math.sqrt(float(x @ x))):
            if k == 0 or lam.min() >= -1e-12:
                return x, work
            work.pop(int(np.argmin(lam)))
            continue
        Gp = G @ p
        slack = h - G @ x
        candidates = np.where(Gp > 1e-15)[0]
        candidates = [i for i in candidates if i not in work]
        alpha, blocking = 1.0, -1
        for i in candidates:
            a = max(slack[i], 0.0) / Gp[i]
            if a < alpha:
                alpha, blocking = a, i
        x = x + alpha * p
        if blocking >= 0:
            work.append(blocking)
        elif k == 0 or lam.min() >= -1e-12:
            # a full step to the minimiser on the working set, whose multipliers (from the
            # same solve) are all >= 0: that point is the QP's solution
            return x, work
    return x, work


class IKSolver:
    """Bounded, warm-started IK of the tip position (optionally orientation)."""

    #: a solve stops when its last STALL_STEPS accepted steps together reduced the
    #: residual by at most STALL_FRACTION of it (the target is outside the workspace)
    STALL_STEPS = 3
    STALL_FRACTION = 1e-3
    #: intermediate targets per re-solved step (a continuation through the path step)
    CONTINUATION_STEPS = 4
    #: the excursion limit is never below this (m): a path step of micrometres still
    #: allows the model's sub-millimetre curvature between two solutions
    MIN_EXCURSION = 1e-3
    #: at most this many Broyden updates in a row before an exact Jacobian
    BROYDEN_UPDATES = 4
    #: a start within this (N, every tendon) of the last solution reuses its Jacobian
    REUSE_JACOBIAN_N = 20.0

    def __init__(self, arm: ArmParams, *, variant: str | None = None,
                 tension_min: float | None = None, tension_max: float | None = None,
                 arc_length_min_fraction: float | None = None, tolerance: float = 1e-6,
                 max_iterations: int = 100, restarts: int = 6,
                 kinematics: IKKinematics | None = None,
                 max_excursion_steps: float = 3.0) -> None:
        self.arm = arm if variant is None else arm.with_variant(variant)
        self.kinematics = kinematics if kinematics is not None else \
            ConstantCurvatureKinematics(self.arm)
        if not max_excursion_steps > 0:
            raise ValueError(f"max_excursion_steps must be > 0, got {max_excursion_steps}")
        self.max_excursion_steps = float(max_excursion_steps)

        lim = arm.limits
        self.tension_min = float(lim.tension_min if tension_min is None else tension_min)
        self.tension_max = float(lim.tension_max if tension_max is None else tension_max)
        frac = lim.arc_length_min_fraction if arc_length_min_fraction is None \
            else arc_length_min_fraction
        self.arc_length_min_fraction = float(frac)
        if not (math.isfinite(self.tension_min) and math.isfinite(self.tension_max)
                and 0.0 <= self.tension_min < self.tension_max):
            raise ValueError(f"need 0 <= tension_min < tension_max, got {self.tension_min}, "
                             f"{self.tension_max}")
        if not 0.0 < self.arc_length_min_fraction < 1.0:
            raise ValueError("arc_length_min_fraction must be in (0, 1), got "
                             f"{self.arc_length_min_fraction}")
        if tolerance <= 0 or max_iterations < 1:
            raise ValueError("tolerance must be > 0 and max_iterations >= 1")
        self.tolerance = float(tolerance)
        self.max_iterations = int(max_iterations)
        self.restarts = int(restarts)
        n, nt = arm.n_sections, arm.n_tendons
        # constraint rows G t <= h: upper box, lower box, arc length (eq. (6))
        A = np.zeros((n, nt))
        for i in range(n):
            A[i, 3 * i:] = 1.0
        self._A = A
        self._through_max = 3.0 * arm.axial_stiffness * arm.lengths * (1.0 - frac)
        self._G = np.vstack([np.eye(nt), -np.eye(nt), A])
        self._eye = np.eye(nt)
        self._cache: tuple | None = None
        self._active: list[int] = []

    # -- helpers --------------------------------------------------------------------------
    def _h(self, t: np.ndarray) -> np.ndarray:
        return np.concatenate([self.tension_max - t, t - self.tension_min,
                               self._through_max - self._A @ t])

    def _h_rows(self, t: np.ndarray) -> np.ndarray:
        """``_h`` of every row of ``t`` (m, 9): (m, constraints)."""
        return np.hstack([self.tension_max - t, t - self.tension_min,
                          self._through_max - t @ self._A.T])

    def feasible(self, t: np.ndarray, slack: float = 1e-9) -> bool:
        return bool(np.all(self._h(t) >= -slack))

    def project(self, t: np.ndarray) -> np.ndarray:
        """A feasible point near ``t``: clip to the box, then scale down each section's
        through-tension where the arc-length bound is violated (distal sections first)."""
        t = np.clip(np.asarray(t, dtype=float).copy(), self.tension_min, self.tension_max)
        for i in range(self.arm.n_sections):
            excess = self._A[i] @ t - self._through_max[i]
            if excess > 0:
                cols = slice(3 * i, None)
                room = t[cols] - self.tension_min
                if room.sum() > 0:
                    t[cols] -= room * min(1.0, (excess + 1e-9) / room.sum())
        return t

    def _fk_jac(self, t: np.ndarray, orientation: bool):
        """FK and exact Jacobian of the solver's model."""
        return self.kinematics.pose_and_jacobian(t, orientation)

    @staticmethod
    def _rotation_error(R: np.ndarray, Rd: np.ndarray) -> np.ndarray:
        """Rotation vector (approximately) of R Rd^T, in the base frame."""
        E = R @ Rd.T
        v = 0.5 * np.array([E[2, 1] - E[1, 2], E[0, 2] - E[2, 0], E[1, 0] - E[0, 1]])
        s = np.linalg.norm(v)
        c = 0.5 * (np.trace(E) - 1.0)
        angle = math.atan2(s, c)
        return v * (angle / s) if s > 1e-12 else v

    def _residual(self, p, R, target, Rd, w_o):
        r = p - target
        if Rd is None:
            return r, r
        e = self._rotation_error(R, Rd)
        return r, np.concatenate([r, w_o * e])

    # -- public API -----------------------------------------------------------------------
    def solve(self, target, warm_start=None, target_orientation=None,
              orientation_weight: float = 0.0, search: bool = True) -> IKResult:
        """Tensions that put the tip at ``target`` (m), within the bounds.

        From ``warm_start`` when given; if that does not converge (and ``search``), also
        from fresh seeds, keeping the best.  ``search=False`` with a warm start is a pure
        continuation: the result stays on the warm start's solution branch.
        """
        nt = self.arm.n_tendons
        try:
            x_target = np.asarray(target, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            return self._invalid(f"target must be 3 numbers, got {target!r}")
        if x_target.size != 3 or not np.all(np.isfinite(x_target)):
            return self._invalid(f"target must be 3 finite numbers (m), got {target!r}")
        Rd = None
        if target_orientation is not None and orientation_weight > 0:
            Rd = self._orientation_matrix(target_orientation)
            if Rd is None:
                return self._invalid("target_orientation must be a rotation matrix or a "
                                     f"unit quaternion (x, y, z, w), got {target_orientation!r}")
        if warm_start is not None:
            ws = np.asarray(warm_start, dtype=float).reshape(-1)
            if ws.size != nt or not np.all(np.isfinite(ws)):
                return self._invalid(f"warm_start must be {nt} finite tensions")
            starts = [self.project(ws)]
        else:
            starts = []
        best: IKResult | None = None
        total_iter = 0
        k = 0
        while True:
            if k == len(starts):
                if k > (0 if warm_start is None else 1) or (k and not search):
                    break
                seeds = self._seeds(x_target)  # only when the first start failed
                # cold: every seed; warm: the zero and the all-section seed
                starts += seeds[: max(self.restarts, 1)] if warm_start is None else \
                    [seeds[0], seeds[-1]][: self.restarts]
                if k == len(starts):
                    break
            t0 = starts[k]
            res = self._solve_from(t0, x_target, Rd, float(orientation_weight))
            total_iter += res.iterations
            if best is None or res.residual_m < best.residual_m - 1e-12:
                best = res
            if best.status == CONVERGED:
                break
            k += 1
        assert best is not None
        if best.status != CONVERGED:
            best = IKResult(UNREACHABLE, best.tensions, best.tip_position, best.residual_m,
                            total_iter, self._unreachable_message(best.residual_m),
                            best.orientation_error_rad)
        else:
            best = IKResult(best.status, best.tensions, best.tip_position, best.residual_m,
                            total_iter, best.message, best.orientation_error_rad)
        return best

    def _invalid(self, message: str) -> IKResult:
        nt = self.arm.n_tendons
        return IKResult(INVALID_INPUT, np.full(nt, np.nan), np.full(3, np.nan), math.inf, 0,
                        message)

    @staticmethod
    def _orientation_matrix(q) -> np.ndarray | None:
        a = np.asarray(q, dtype=float)
        if a.shape == (3, 3) and np.all(np.isfinite(a)):
            if np.allclose(a @ a.T, np.eye(3), atol=1e-6) and np.linalg.det(a) > 0:
                return a
            return None
        if a.shape == (4,) and np.all(np.isfinite(a)) and abs(np.linalg.norm(a) - 1) < 1e-3:
            from scipy.spatial.transform import Rotation

            return Rotation.from_quat(a / np.linalg.norm(a)).as_matrix()
        return None

    def _seeds(self, target: np.ndarray) -> list[np.ndarray]:
        """Start points: zero tension, then each section pulled toward the target azimuth."""
        nt = self.arm.n_tendons
        base = np.full(nt, self.tension_min)
        seeds = [base]
        az = math.atan2(target[1], target[0])
        level = self.tension_min + 0.25 * (self.tension_max - self.tension_min)
        for sec in range(self.arm.n_sections):
            t = base.copy()
            # the section's tendon angles in the base frame are shifted by the joint offsets
            shift = -float(np.sum(self.arm.joint_offsets[: sec + 1]))
            ang = kin.TENDON_ANGLES - self.arm.plane_offsets[sec] + shift
            weight = np.maximum(np.cos(ang - az), 0.0)
            t[3 * sec:3 * sec + 3] += level * weight
            seeds.append(self.project(t))
        t = base.copy()
        for sec in range(self.arm.n_sections):
            shift = -float(np.sum(self.arm.joint_offsets[: sec + 1]))
            ang = kin.TENDON_ANGLES - self.arm.plane_offsets[sec] + shift
            t[3 * sec:3 * sec + 3] += 0.5 * level * np.maximum(np.cos(ang - az), 0.0)
        seeds.append(self.project(t))
        return seeds

    def _fk(self, t: np.ndarray):
        return self.kinematics.pose(t)

    def _start(self, t: np.ndarray, use_o: bool):
        """FK and Jacobian at ``t``, and whether that Jacobian is exact.

        Along a path the last solve's final point and Jacobian are cached: a warm start
        exactly there reuses both; one near it (a predicted next point) reuses the
        Jacobian as the first, inexact model (it is recomputed when progress slows)."""
        cached = self._cache
        if cached is not None and cached[0] == use_o and cached[1].shape == t.shape:
            if np.array_equal(cached[1], t):
                return cached[2], cached[3], cached[4], cached[5]
            if float(np.max(np.abs(cached[1] - t))) <= self.REUSE_JACOBIAN_N:
                p, R = self._fk(t)
                return p, R, cached[4], False
        p, R, J = self._fk_jac(t, use_o)
        return p, R, J, True

    def _bounded_step(self, H: np.ndarray, g: np.ndarray, t: np.ndarray, h: np.ndarray
                      ) -> np.ndarray | None:
        """The QP's solution in the common cases, or None for the general active set.

        The free step when it stays feasible; else the step with the tendons that sit on
        the pretension floor and would go below it held there, when that stays feasible
        and the floor really holds them (their multipliers ``(H d + g)_i >= 0``)."""
        d = np.linalg.solve(H, -g)
        if not np.any(self._G @ d > h):
            return d
        held = (t <= self.tension_min + 1e-12) & (d < 0)
        if not held.any() or held.all():
            return None
        free = ~held
        d = np.zeros_like(d)
        d[free] = np.linalg.solve(H[np.ix_(free, free)], -g[free])
        if np.any(self._G @ d > h) or np.any((H @ d + g)[held] < 0):
            return None
        return d

    def _solve_from(self, t0: np.ndarray, target: np.ndarray, Rd, w_o: float) -> IKResult:
        t = t0.copy()
        use_o = Rd is not None
        p, R, J_raw, exact = self._start(t, use_o)
        r_pos, r = self._residual(p, R, target, Rd, w_o)
        J = J_raw.copy()
        if use_o:
            J[3:] *= w_o
        cost = float(r @ r)
        col_scale = float(np.max(np.sum(J * J, axis=0)))
        mu = 1e-3 * col_scale + 1e-18
        active: list[int] = list(self._active)  # the last solve's, tried where still tight
        it = 0
        recent = [math.sqrt(cost)]  # residual after each accepted step
        updates = 0  # Broyden updates since the last exact Jacobian

        def done() -> bool:
            return math.sqrt(float(r_pos @ r_pos)) <= self.tolerance and (
                not use_o or cost <= 4 * self.tolerance ** 2)

        while it < self.max_iterations and not done():
            it += 1
            H = J.T @ J + mu * self._eye
            g = J.T @ r
            h = np.maximum(self._h(t), 0.0)
            d = self._bounded_step(H, g, t, h)
            if d is None:
                d, active = solve_box_qp(H, g, self._G, h, active)
            t_new = np.clip(t + d, self.tension_min, self.tension_max)  # rounding at bounds
            p_new, R_new = self._fk(t_new)
            r_pos_new, r_new = self._residual(p_new, R_new, target, Rd, w_o)
            cost_new = float(r_new @ r_new)
            if cost_new < cost:
                step = t_new - t
                step_small = math.sqrt(float(d @ d)) <= 1e-10 * (1.0 + math.sqrt(float(t @ t)))
                gain = cost - cost_new
                predicted = cost - float(np.sum((r + J @ step) ** 2))
                r_old = r
                t, p, R, r_pos, r, cost = t_new, p_new, R_new, r_pos_new, r_new, cost_new
                mu = max(mu / 5.0, 1e-20)
                if done():
                    break
                recent.append(math.sqrt(cost))
                # a target outside the bounded workspace: once the last few steps gained
                # less than a fraction of the residual, more iterations only polish a
                # closest tip that is already known to well below that fraction
                stalled = len(recent) > self.STALL_STEPS and (
                    recent[-1 - self.STALL_STEPS] - recent[-1]
                    <= self.STALL_FRACTION * recent[-1])
                if stalled and recent[-1] > 10 * self.tolerance:
                    break
                stationary = step_small or gain <= 1e-7 * cost
                if not stationary and gain > 0.5 * predicted and updates < self.BROYDEN_UPDATES:
                    # the linear model was good: a Broyden rank-one update instead of a new
                    # exact Jacobian (the exact one is recomputed whenever progress slows)
                    dd = float(step @ step)
                    if dd > 0:
                        J = J + np.outer((r - r_old) - J @ step, step) / dd
                    exact = False
                    updates += 1
                    continue
                updates = 0
                _, _, J_raw = self._fk_jac(t, use_o)
                J = J_raw.copy()
                if use_o:
                    J[3:] *= w_o
                # a constrained stationary point with the exact Jacobian: not reachable
                if stationary and exact:
                    break
                exact = True
            else:
                mu *= 8.0
                if not exact:
                    _, _, J_raw = self._fk_jac(t, use_o)
                    J = J_raw.copy()
                    if use_o:
                        J[3:] *= w_o
                    exact = True
                elif mu > 1e12 * (1.0 + col_scale):
                    break
        self._cache = (use_o, t.copy(), p, R, J / np.r_[np.ones(3), np.full(3, w_o)][:, None]
                       if use_o else J.copy(), exact)
        self._active = active
        residual = math.sqrt(float(r_pos @ r_pos))
        o_err = float(np.linalg.norm(self._rotation_error(R, Rd))) if use_o else 0.0
        status = CONVERGED if residual <= self.tolerance else UNREACHABLE
        return IKResult(status, t, p.copy(), residual, it, "", o_err)

    def solve_path(self, waypoints, warm_start=None, jump_threshold: float | None = None
                   ) -> PathResult:
        """Track waypoints (N, 3) in order on one solution branch.

        The first waypoint is solved like :meth:`solve` (from ``warm_start`` and, if that
        fails, from fresh seeds); every later one only continues from the previous
        solution, so a clipped waypoint ends at the closest tip *on the same branch*.
        A step whose excursion (the tip's largest distance from the straight segment
        between the two waypoints' tips while the tensions move linearly between their
        solutions) exceeds ``max_excursion_steps`` path steps is re-solved through
        intermediate targets; one that still swings wider is listed in ``wide_steps``.
        ``max_tension_step`` is the largest tension change between consecutive
        waypoints; steps above ``jump_threshold`` (default 25 % of the tension range)
        are flagged as ``discontinuities``.
        """
        W = np.asarray(waypoints, dtype=float)
        if W.ndim != 2 or W.shape[1] != 3:
            raise ValueError(f"waypoints must be an (N, 3) array, got shape {W.shape}")
        n = len(W)
        results: list[IKResult] = []
        seconds = np.zeros(n)
        subdivided: list[int] = []
        self._track(W, results, seconds, warm_start)
        while True:
            started = time.perf_counter()
            excursions, limits = self._step_excursions(W, results)
            seconds += (time.perf_counter() - started) / max(n, 1)  # the check, shared out
            over = [k for k in np.flatnonzero(excursions > limits) if k not in subdivided]
            if not over:
                break
            # the first wide step: re-solve it through intermediate targets, then continue
            # the rest of the path from its new solution
            k = int(over[0])
            subdivided.append(k)
            started = time.perf_counter()
            prev = next(r for r in reversed(results[:k]) if r.status != INVALID_INPUT)
            del results[k:]
            results.append(self._continuation(prev, W[k - 1], W[k]))
            seconds[k] = time.perf_counter() - started
            self._track(W, results, seconds, warm_start)
        wide = [int(k) for k in np.flatnonzero(excursions > limits)]
        tensions = np.array([r.tensions for r in results])
        tips = np.array([r.tip_position for r in results])
        steps = np.r_[0.0, np.max(np.abs(np.diff(tensions, axis=0)), axis=1)] \
            if n > 1 else np.zeros(n)
        thr = jump_threshold if jump_threshold is not None else \
            0.25 * (self.tension_max - self.tension_min)
        disc = [int(k) for k in np.where(steps > thr)[0]]
        return PathResult(results=results, tensions=tensions, tip_positions=tips,
                          statuses=[r.status for r in results],
                          residuals_m=np.array([r.residual_m for r in results]),
                          max_tension_step=steps, discontinuities=disc,
                          excursions_m=excursions, subdivided=sorted(subdivided),
                          wide_steps=wide, solve_seconds=seconds)

    def _track(self, W: np.ndarray, results: list[IKResult], seconds: np.ndarray,
               warm_start) -> None:
        """Solve the waypoints after those already in ``results``, each continued from
        the previous solution (the first one of the path from ``warm_start`` and seeds)."""
        valid = [r for r in results if r.status != INVALID_INPUT]
        prev = valid[-1] if valid else None
        before = valid[-2] if len(valid) > 1 else None
        for k in range(len(results), len(W)):
            started = time.perf_counter()
            if prev is None:
                res = self.solve(W[k], warm_start=warm_start)
            else:
                res = self._continue(W[k], self._predict(prev, before))
            results.append(res)
            seconds[k] = time.perf_counter() - started
            if res.status != INVALID_INPUT:
                prev, before = res, prev

    def _continue(self, target: np.ndarray, start: np.ndarray) -> IKResult:
        """One waypoint from a feasible start, no restarts: the start's branch."""
        if not np.all(np.isfinite(target)):
            return self._invalid(f"target must be 3 finite numbers (m), got {target.tolist()}")
        res = self._solve_from(start, target, None, 0.0)
        if res.status == CONVERGED:
            return res
        return IKResult(UNREACHABLE, res.tensions, res.tip_position, res.residual_m,
                        res.iterations, self._unreachable_message(res.residual_m))

    def _unreachable_message(self, residual: float) -> str:
        return (f"closest reachable tip is {residual * 1000:.1f} mm from the target within "
                f"tensions [{self.tension_min:g}, {self.tension_max:g}] N and arc lengths >= "
                f"{self.arc_length_min_fraction:.0%} of L")

    def _predict(self, prev: IKResult, before: IKResult | None) -> np.ndarray:
        """The next waypoint's start: the previous solution, moved on by the last step
        (a secant predictor) while both were reached; the corrector then needs fewer
        iterations, and the start stays beside the branch being followed."""
        if before is None or prev.status != CONVERGED or before.status != CONVERGED:
            return prev.tensions
        step = prev.tensions - before.tensions
        cached = self._cache
        if cached is not None and np.array_equal(cached[1], prev.tensions):
            # only the part of the last step that moved the tip: its null-space part
            # (tensions changing without the tip moving) would otherwise accumulate
            J = cached[4][:3]
            step = J.T @ np.linalg.solve(J @ J.T, J @ step)
        return self.project(prev.tensions + step)

    EXCURSION_SAMPLES = 8  # tension interpolation intervals per step for the check

    def _step_excursions(self, W: np.ndarray, results: list[IKResult]
                         ) -> tuple[np.ndarray, np.ndarray]:
        """Per waypoint k: the excursion of the step k-1 -> k and its limit (0 and inf
        where either end is invalid), in one batched FK call for the whole path."""
        n = len(results)
        excursions, limits = np.zeros(n), np.full(n, np.inf)
        ok = np.array([r.status != INVALID_INPUT for r in results])
        pairs = np.flatnonzero(ok[1:] & ok[:-1]) + 1
        if pairs.size == 0:
            return excursions, limits
        T = np.array([r.tensions for r in results])
        P = np.array([r.tip_position for r in results])
        excursions[pairs] = self._excursions(T[pairs - 1], T[pairs], P[pairs - 1], P[pairs])
        step = np.maximum(np.linalg.norm(W[pairs] - W[pairs - 1], axis=1),
                          np.linalg.norm(P[pairs] - P[pairs - 1], axis=1))
        limits[pairs] = np.maximum(self.max_excursion_steps * step, self.MIN_EXCURSION)
        return excursions, limits

    def _excursions(self, A: np.ndarray, B: np.ndarray, P0: np.ndarray, P1: np.ndarray
                    ) -> np.ndarray:
        """(M,) largest distance of the tip from the segment P0-P1 while the tensions move
        linearly from A to B (each (M, 9); P0, P1 (M, 3))."""
        m, nt = A.shape
        u = np.arange(1, self.EXCURSION_SAMPLES)[None, :, None] / self.EXCURSION_SAMPLES
        dense = (A[:, None, :] + u * (B - A)[:, None, :]).reshape(-1, nt)
        tips = self.kinematics.positions(dense).reshape(m, -1, 3)
        seg = P1 - P0
        length2 = np.einsum("mj,mj->m", seg, seg)
        along = np.einsum("mkj,mj->mk", tips - P0[:, None], seg) / np.maximum(length2,
                                                                              1e-300)[:, None]
        along = np.clip(along, 0.0, 1.0)
        closest = P0[:, None] + along[..., None] * seg[:, None]
        return np.max(np.linalg.norm(tips - closest, axis=2), axis=1)

    def excursion(self, tensions_from, tensions_to, tip_from, tip_to) -> float:
        """Largest distance (m) of the tip from the segment ``tip_from``-``tip_to`` while
        the tensions move linearly from ``tensions_from`` to ``tensions_to``."""
        def row(v) -> np.ndarray:
            return np.asarray(v, dtype=float).reshape(1, -1)

        return float(self._excursions(row(tensions_from), row(tensions_to), row(tip_from),
                                      row(tip_to))[0])

    def _continuation(self, prev: IKResult, target_from, target_to) -> IKResult:
        """Re-solve a wide step through intermediate targets, each continued from the last."""
        res = prev
        iterations = 0
        for u in np.arange(1, self.CONTINUATION_STEPS + 1) / self.CONTINUATION_STEPS:
            target = np.asarray(target_from) + u * (np.asarray(target_to) - target_from)
            res = self.solve(target, warm_start=res.tensions, search=False)
            iterations += res.iterations
        return IKResult(res.status, res.tensions, res.tip_position, res.residual_m, iterations,
                        res.message, res.orientation_error_rad)
