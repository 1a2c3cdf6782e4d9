"""Shooting solver for the static rod of ``rod.py``.

The only unknown is the total internal moment at the base ``M(0)`` (3 numbers):
the total force ``N(s)`` is known in closed form, and the tip condition is
``M(L) = tip moment``.  Newton steps use a forward-difference Jacobian whose
three perturbed shots are integrated in the same vectorised batch as the
nominal one; steps are damped by backtracking on the residual; a solve that
does not converge falls back to continuation in the external load (gravity and
tip wrench scaled from 0, where the solution is exact, up to 1).

Stopping rule in metres: the returned shape is accepted when the Newton
correction still to come, mapped through the shot's position sensitivities,
moves no station by more than ``tolerance`` (default 1e-6 m).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..model import kinematics as kin
from ..model.kinematics import check_tensions
from ..model.params import ArmParams
from . import rod
from .params import PhysicsParams

STATIONS_MIN = 20
DIRECT_ITERATIONS = 12  # Newton iterations before falling back to load continuation


@dataclass(frozen=True)
class SolverState:
    """What a warm start needs: the base moment and the last Jacobian."""

    base_moment: np.ndarray  # (3,) N m, total internal moment at the base
    jacobian: np.ndarray | None = None  # (3, 3) d residual / d base moment
    load_scale: float = 1.0
    tensions: np.ndarray | None = None  # (9,) N, the tensions this state solves
    moment_sensitivity: np.ndarray | None = None  # (3, 9) d base moment / d tensions


@dataclass(frozen=True)
class Shape:
    """A static solution of the rod.  ``rotations`` are the model's section frames
    (material frame times Rz(-sum of joint offsets), docs/design.md §3)."""

    arc: np.ndarray  # (S,) undeformed arc length from the base
    positions: np.ndarray  # (S, 3)
    rotations: np.ndarray  # (S, 3, 3)
    section: np.ndarray  # (S,) 0-based section, -1 for the base point
    fraction: np.ndarray  # (S,) fraction of the section's undeformed length
    section_end_positions: np.ndarray  # (n, 3)
    section_end_rotations: np.ndarray  # (n, 3, 3)
    tendon_lengths: np.ndarray  # (9,) m, path length base -> termination
    internal_moment: np.ndarray  # (S, 3) total (rod + tendons) internal moment, base frame
    internal_force: np.ndarray  # (S, 3) total internal force (distal on proximal), base frame
    deformed_arc: np.ndarray  # (S,) arc length of the deformed centre line
    wrap_angle: np.ndarray  # (S,) accumulated bending angle from the base (with friction)
    twist: np.ndarray  # (S,) rad, accumulated torsion (integral of the twist strain u_3)
    converged: bool
    iterations: int
    residual: float  # N m, |M(L) - tip moment|
    position_error: float  # m, estimated distance of the stations from the exact solution
    state: SolverState
    message: str
    tensions: np.ndarray = field(default_factory=lambda: np.zeros(9))
    #: what the capture system does to the markers (the physics block's capture terms:
    #: a marker off its station, the capture frame turned, a scale); ``markers`` applies it
    capture: tuple = ()

    @property
    def tip_position(self) -> np.ndarray:
        return self.positions[-1]

    @property
    def tip_rotation(self) -> np.ndarray:
        return self.rotations[-1]

    def markers(self, marker_stations: np.ndarray) -> np.ndarray:
        """What the capture system reports (K, 3) for markers at rows of (section
        1-based, fraction in (0, 1]): the backbone's positions there, interpolated by a
        cubic spline through the section's stations, then the physics block's capture
        terms (none: the positions themselves)."""
        out = self.backbone_points(marker_stations)
        if not self.capture:
            return out
        ms = np.asarray(marker_stations, dtype=float).reshape(-1, 2)
        n = self.section_end_positions.shape[0]
        frames = self.frames(ms) if any(t.needs_frames for t in self.capture) else None
        pts = out[None]
        for term in self.capture:
            pts = term.apply(pts, None if frames is None else frames[None], ms, n)
        return pts[0]

    def frames(self, marker_stations: np.ndarray) -> np.ndarray:
        """Section frames (K, 3, 3) at rows of (section, fraction): between two stations
        the rotation from one to the next taken by the fraction of the step (exact where
        the strain is constant along the step)."""
        from scipy.spatial.transform import Rotation

        ms = np.asarray(marker_stations, dtype=float).reshape(-1, 2)
        out = np.empty((ms.shape[0], 3, 3))
        for k, (sec, fr) in enumerate(ms):
            idx = np.flatnonzero(self.section == int(sec) - 1)
            idx = np.concatenate([[idx[0] - 1], idx])
            x = self.fraction[idx].copy()
            x[0] = 0.0
            j = int(np.clip(np.searchsorted(x, fr), 1, x.size - 1))
            a, b = self.rotations[idx[j - 1]], self.rotations[idx[j]]
            alpha = (fr - x[j - 1]) / (x[j] - x[j - 1])
            turn = Rotation.from_matrix(a.T @ b).as_rotvec()
            out[k] = a @ Rotation.from_rotvec(alpha * turn).as_matrix()
        return out

    def backbone_points(self, marker_stations: np.ndarray) -> np.ndarray:
        """The backbone's positions (K, 3) at rows of (section, fraction), by a cubic
        spline through the section's stations (no capture terms)."""
        from scipy.interpolate import CubicSpline

        ms = np.asarray(marker_stations, dtype=float).reshape(-1, 2)
        n = self.section_end_positions.shape[0]
        out = np.empty((ms.shape[0], 3))
        for k, (sec, fr) in enumerate(ms):
            if sec != int(sec) or not 1 <= sec <= n or not 0.0 < fr <= 1.0:
                raise ValueError(f"marker station {k}: need (section in 1..{n}, fraction in "
                                 f"(0, 1]), got ({sec!r}, {fr!r})")
        for sec in np.unique(ms[:, 0]).astype(int):
            rows = ms[:, 0] == sec
            idx = np.flatnonzero(self.section == sec - 1)
            idx = np.concatenate([[idx[0] - 1], idx])  # include the section's start point
            x = self.fraction[idx].copy()
            x[0] = 0.0
            spline = CubicSpline(x, self.positions[idx], axis=0)
            out[rows] = spline(ms[rows, 1])
        return out


def _station_fractions(setup: rod.RodSetup) -> np.ndarray:
    fr = [0.0]
    for i in range(setup.n):
        fr.extend(np.arange(1, setup.steps[i] + 1) / setup.steps[i])
    return np.array(fr)


def _frames_to_sections(setup: rod.RodSetup, sol_rot: np.ndarray,
                        section: np.ndarray) -> np.ndarray:
    """Material frames -> the model's section frames R Rz(-cumulative joint offset)."""
    out = sol_rot.copy()
    for i in range(setup.n):
        off = setup.frame_offset[i]
        if off != 0.0:
            c, s = np.cos(off), np.sin(off)
            rz = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])  # Rz(-off)
            sel = section == i
            out[..., sel, :, :] = out[..., sel, :, :] @ rz
    return out


def _initial_moment(setup: rod.RodSetup, tensions: np.ndarray,
                    friction_direction: np.ndarray | None, scale: float = 1.0) -> np.ndarray:
    """First guess of the base moment: the moment of the loads on the load-free shape,
    taken from the consistent constant-curvature model (the same shape when routing
    is straight, and a cheap close guess otherwise).  ``friction_direction`` is
    unused: the guess ignores friction."""
    del friction_direction
    fractions = [np.arange(1, k + 1) / k for k in setup.steps]
    union = np.unique(np.concatenate(fractions))
    bb = kin.backbone(setup.model_arm, tensions, stations=union)
    K = union.size
    parts = [bb.position[:, :1]]
    for i, fr in enumerate(fractions):
        parts.append(bb.position[:, 1 + i * K + np.searchsorted(union, fr)])
    return scale * setup.external_moment_about_base(np.concatenate(parts, axis=1))


TENSION_STEP = 1e-4  # N, forward-difference step of the warm-start predictor


def _newton(setup: rod.RodSetup, tensions: np.ndarray, m0: np.ndarray,
            friction_direction: np.ndarray | None, tol: float, max_iter: int,
            scale: float = 1.0, sensitivity: bool = True):
    """Newton shooting for a batch of P problems.  Each iteration integrates, for every
    unconverged problem, the nominal shot, three base-moment perturbations (the
    Jacobian) and, with ``sensitivity``, nine tension perturbations (d base moment /
    d tensions, the next warm start's predictor) in one vectorised batch.

    Returns (solution (P,), m0 (P, 3), converged (P,), iterations, residual (P,),
    position_error (P,), jacobian (P, 3, 3), moment_sensitivity (P, 3, nt) or None)."""
    P, nt = tensions.shape
    load = max(1e-3, scale * (float(np.abs(setup.stage_force).max(initial=0.0)) * 1.5
                              + float(np.abs(setup.tip_moment).max())))
    delta = 1e-7 * load
    n_shots = 4 + (nt if sensitivity else 0)
    m_offsets = np.zeros((n_shots, 3))
    m_offsets[1:4] = delta * np.eye(3)
    t_offsets = np.zeros((n_shots, nt))
    if sensitivity:
        t_offsets[4:] = TENSION_STEP * np.eye(nt)
    m = m0.copy()
    active = np.ones(P, dtype=bool)
    best_norm = np.full(P, np.inf)
    err = np.full(P, np.inf)
    res = np.full(P, np.inf)
    J_all = np.zeros((P, 3, 3))
    sens_all = np.zeros((P, 3, nt)) if sensitivity else None
    step = np.zeros((P, 3))
    lam = np.ones(P)
    out_sol = None
    it = 0
    for it in range(1, max_iter + 1):  # noqa: B007 (reported after the loop)
        idx = np.flatnonzero(active)
        A = idx.size
        shots = (m[idx, None, :] + m_offsets[None]).reshape(-1, 3)
        t_rep = (tensions[idx, None, :] + t_offsets[None]).reshape(-1, nt)
        fd_rep = (None if friction_direction is None
                  else np.repeat(friction_direction[idx], n_shots, axis=0))
        sol = rod.integrate(setup, t_rep, shots, fd_rep, load_scale=scale)
        r = (sol.moment[:, -1] - scale * setup.tip_moment).reshape(A, n_shots, 3)
        pos = sol.position.reshape(A, n_shots, -1, 3)
        J = np.transpose(r[:, 1:4] - r[:, :1], (0, 2, 1)) / delta  # (A, 3, 3)
        dP = (pos[:, 1:4] - pos[:, :1]) / delta  # (A, 3, S, 3)
        r0 = r[:, 0]
        norm = np.linalg.norm(r0, axis=-1)
        if out_sol is None:
            out_sol = _take(sol, np.arange(A) * n_shots)
        for a, k in enumerate(idx):
            if not np.isfinite(norm[a]) or norm[a] > best_norm[k]:
                # the last step overshot (or blew up): halve it, retry from the last iterate
                lam[k] *= 0.5
                m[k] = m[k] - lam[k] * step[k]
                continue
            best_norm[k] = res[k] = norm[a]
            J_all[k] = J[a]
            try:
                dx = -np.linalg.solve(J[a], r0[a])
            except np.linalg.LinAlgError:
                dx = -np.linalg.lstsq(J[a], r0[a], rcond=None)[0]
            err[k] = float(np.abs(np.einsum("jsi,j->si", dP[a], dx)).max())
            _put(out_sol, k, sol, a * n_shots)
            if err[k] <= tol:
                active[k] = False
                if sensitivity:
                    dr_dt = (r[a, 4:] - r[a, :1]).T / TENSION_STEP  # (3, nt)
                    try:
                        sens_all[k] = -np.linalg.solve(J[a], dr_dt)
                    except np.linalg.LinAlgError:
                        sens_all[k] = 0.0
                continue
            lam[k] = 1.0
            step[k] = dx
            m[k] = m[k] + dx
        if not active.any():
            break
        if np.all(lam[active] < 1.0 / 64.0):  # damping cannot rescue it: give up
            break
    # un-converged problems keep their best iterate
    return out_sol, m, ~active, it, res, err, J_all, sens_all


def _take(sol: rod.RodSolution, idx: np.ndarray) -> rod.RodSolution:
    return rod.RodSolution(arc=sol.arc, section=sol.section, position=sol.position[idx].copy(),
                           rotation=sol.rotation[idx].copy(), moment=sol.moment[idx].copy(),
                           wrap=sol.wrap[idx].copy(), tendon_length=sol.tendon_length[idx].copy(),
                           deformed_arc=sol.deformed_arc[idx].copy(),
                           twist=sol.twist[idx].copy())


def _put(dst: rod.RodSolution, k: int, src: rod.RodSolution, j: int) -> None:
    dst.position[k] = src.position[j]
    dst.rotation[k] = src.rotation[j]
    dst.moment[k] = src.moment[j]
    dst.wrap[k] = src.wrap[j]
    dst.tendon_length[k] = src.tendon_length[j]
    dst.deformed_arc[k] = src.deformed_arc[j]
    dst.twist[k] = src.twist[j]


_SETUP_CACHE: dict[tuple[int, int], tuple[ArmParams, PhysicsParams | None, PhysicsParams,
                                          rod.RodSetup]] = {}


def _setup_for(arm: ArmParams,
               physics: PhysicsParams | None) -> tuple[rod.RodSetup, PhysicsParams]:
    """The integrator's precomputed setup, cached per (arm, physics) object pair
    (both are immutable), so warm-started sequences do not rebuild it."""
    key = (id(arm), id(physics))
    hit = _SETUP_CACHE.get(key)
    if hit is not None and hit[0] is arm and hit[1] is physics:
        return hit[3], hit[2]
    parsed = PhysicsParams.from_arm(arm) if physics is None else physics
    setup = rod.build_setup(arm, parsed)
    if len(_SETUP_CACHE) > 64:
        _SETUP_CACHE.clear()
    _SETUP_CACHE[key] = (arm, physics, parsed, setup)
    return setup, parsed


class CollapseError(ValueError):
    """The tensions would compress a section to zero length (no static shape exists)."""


def _check_collapse(setup: rod.RodSetup, tensions: np.ndarray, arm: ArmParams) -> None:
    per_section = tensions.reshape(tensions.shape[0], setup.n, -1).sum(axis=2)
    through = np.flip(np.cumsum(np.flip(per_section, axis=1), axis=1), axis=1)
    bad = through >= setup.ea
    if bad.any():
        row, i = (int(v) for v in np.argwhere(bad)[0])
        raise CollapseError(
            f"tensions{'' if tensions.shape[0] == 1 else f' of set {row}'}: "
            f"{through[row, i]:.6g} N pass through section {i + 1} ({arm.names[i]}), at or "
            f"above its axial stiffness EA = {setup.ea[i]:.6g} N: the section would be "
            f"compressed to zero length")


def solve_many(arm: ArmParams, tensions: np.ndarray, initial: list[Shape | None] | None = None,
               physics: PhysicsParams | None = None,
               friction_direction: np.ndarray | None = None) -> list[Shape]:
    """Solve a batch of tension sets (M, 9) together (one vectorised shot per Newton
    iteration for all of them).  ``friction_direction`` (M, 9): +1 pulled in, -1 paid out
    (in between: sticking, the capstan partly reversed)."""
    t = check_tensions(arm, tensions).reshape(-1, arm.n_tendons)
    P = t.shape[0]
    fd = None
    if friction_direction is not None:
        fd = np.broadcast_to(np.asarray(friction_direction, dtype=float),
                             (P, arm.n_tendons)).copy()
        if not np.all(np.abs(fd) <= 1.0):
            raise ValueError("friction_direction entries must be in [-1, 1]: +1 pulled in, "
                             "-1 paid out, in between sticking (a partly reversed capstan)")
    setup, physics = _setup_for(arm, physics)
    _check_collapse(setup, t, arm)
    tol = physics.solver.tolerance
    max_iter = physics.solver.max_iterations

    if not setup.has_external_force:
        # M' = -p' x N = 0: the base moment is the tip moment, no iteration at all
        m0 = np.broadcast_to(setup.tip_moment, (P, 3)).copy()
        sol = rod.integrate(setup, t, m0, fd)
        res = np.linalg.norm(sol.moment[:, -1] - setup.tip_moment, axis=-1)
        return [_shape(setup, sol, k, t[k], True, 1, res[k], 0.0,
                       SolverState(m0[k]), "no external force: the tip moment is carried "
                       "unchanged to the base, one integration") for k in range(P)]

    if initial is not None and len(initial) != P:
        raise ValueError(f"initial: expected {P} shapes (or None entries), got {len(initial)}")
    warm = np.array([initial is not None and initial[k] is not None for k in range(P)])
    m0 = np.zeros((P, 3))
    if warm.any():
        for k in np.flatnonzero(warm):
            state = initial[k].state
            m0[k] = state.base_moment
            if state.moment_sensitivity is not None and state.tensions is not None \
                    and state.load_scale == 1.0:
                # first-order predictor: the base moment moves with the tensions
                m0[k] = m0[k] + state.moment_sensitivity @ (t[k] - state.tensions)
    if (~warm).any():
        cold = np.flatnonzero(~warm)
        m0[cold] = _initial_moment(setup, t[cold], None if fd is None else fd[cold])
    # a direct attempt that stalls is cheaper to abandon for continuation than to nurse
    direct = min(max_iter, DIRECT_ITERATIONS)
    sol, m, conv, iters, res, err, J, sens = _newton(setup, t, m0, fd, tol, direct)
    shapes: list[Shape | None] = [None] * P
    for k in np.flatnonzero(conv):
        shapes[k] = _shape(setup, sol, k, t[k], True, iters, res[k], err[k],
                           SolverState(m[k], J[k], 1.0, t[k].copy(), sens[k]),
                           f"converged: Newton shooting, {iters} iteration(s)"
                           + (" from a warm start" if warm[k] else ""))
    for k in np.flatnonzero(~conv):
        shapes[k] = _continuation(setup, t[k:k + 1], None if fd is None else fd[k:k + 1],
                                  tol, max_iter, iters)
    return shapes  # type: ignore[return-value]


def _continuation(setup: rod.RodSetup, t: np.ndarray, fd: np.ndarray | None, tol: float,
                  max_iter: int, spent: int) -> Shape:
    """Continuation in the external load: scale 0 (exact) -> 1 in adaptive steps."""
    scale, step = 0.0, 0.25
    m = np.zeros((1, 3))
    prev: tuple[float, np.ndarray] | None = None
    total = spent
    last = None
    while scale < 1.0 and step > 1e-3:
        target = min(1.0, scale + step)
        # predictor: secant through the last two converged loads (the first from the
        # load-free shape)
        if scale == 0.0:
            guess = _initial_moment(setup, t, fd, target)
        elif prev is None:
            guess = m * (target / scale)
        else:
            guess = m + (m - prev[1]) * ((target - scale) / (scale - prev[0]))
        sol, m_new, conv, iters, res, err, J, _ = _newton(setup, t, guess, fd, tol, max_iter,
                                                          target, sensitivity=False)
        total += iters
        if conv[0]:
            if scale > 0.0:
                prev = (scale, m)
            scale, m, last = target, m_new, (sol, res, err, J)
            step = min(0.5, step * 1.5)
        else:
            step *= 0.5
    if last is not None and scale == 1.0:
        sol, res, err, J = last
        return _shape(setup, sol, 0, t[0], True, total, res[0], err[0],
                      SolverState(m[0], J[0]),
                      f"converged by continuation in the load after {total} iterations")
    sol = rod.integrate(setup, t, m, fd)
    res = np.linalg.norm(sol.moment[:, -1] - setup.tip_moment, axis=-1)
    return _shape(setup, sol, 0, t[0], False, total, res[0], float("inf"),
                  SolverState(m[0], None, scale),
                  f"did not converge: continuation reached load scale {scale:.3g} of 1 "
                  f"after {total} iterations; the shape returned is the last shot")


def _shape(setup: rod.RodSetup, sol: rod.RodSolution, k: int, tensions: np.ndarray,
           converged: bool, iterations: int, residual: float, err: float,
           state: SolverState, message: str) -> Shape:
    section = sol.section
    fraction = _station_fractions(setup)
    rotations = _frames_to_sections(setup, sol.rotation[k], section)
    ends = np.cumsum(setup.steps)
    return Shape(
        arc=sol.arc.copy(), positions=sol.position[k], rotations=rotations, section=section,
        fraction=fraction, section_end_positions=sol.position[k, ends],
        section_end_rotations=rotations[ends], tendon_lengths=sol.tendon_length[k],
        internal_moment=sol.moment[k],
        internal_force=np.concatenate([setup.stage_force[:1, 0], setup.stage_force[:, 2]]),
        deformed_arc=sol.deformed_arc[k],
        wrap_angle=sol.wrap[k], twist=sol.twist[k], converged=bool(converged),
        iterations=int(iterations), residual=float(residual), position_error=float(err),
        state=state, message=message,
        tensions=np.array(tensions, dtype=float), capture=setup.capture,
    )


def solve(arm: ArmParams, tensions: np.ndarray, initial: Shape | None = None,
          physics: PhysicsParams | None = None,
          friction_direction: np.ndarray | None = None) -> Shape:
    """Static shape of the arm for nine positive tensions (N) at the base.

    ``physics`` None -> parsed from ``arm.physics`` (every effect off when the arm
    has no ``physics:`` block).  ``initial`` warm-starts from a previous shape.
    ``friction_direction`` (9,) +1 for a tendon being pulled in (default), -1 paid out,
    in between sticking (a partly reversed capstan).
    """
    t = np.asarray(tensions)
    if t.ndim != 1:
        raise ValueError(f"solve takes one tension set of {arm.n_tendons}; "
                         f"use solve_many for a batch (got shape {t.shape})")
    fd = None if friction_direction is None else np.asarray(friction_direction)[None]
    return solve_many(arm, t[None], [initial], physics, fd)[0]
