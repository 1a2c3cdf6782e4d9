"""Displacement-driven tendons: the arm file's ``actuation:`` block.

Many real arms set tendon *lengths* (position-controlled servos), not tensions.
Between the servo and the arm each tendon is a series spring of stiffness ``k``
(the tendon's own elasticity, the routing, the servo horn), set up with a
pretension ``t0``.  With ``q`` the servo displacement (m, positive = pulled in)
and ``l(t)`` the tendon's path length through the deformed arm, the tension is

    t = max(0, t0 + k (q - (l0 - l(t))))                                  (D1)

where ``l0`` is the path length of the unloaded straight arm: the spring
stretches by what the servo pulls in minus what the arm gives back by
shortening the tendon's path.  ``max(0, .)`` is slack: a tendon cannot push.
Through a constant-curvature section ``k`` of arc length ``s_k`` (eq. (6), so
axial compression is included) and bending angle ``phi_k`` in the plane
``theta_k``, a tendon at radius ``r`` and angle ``a`` has the path length
``s_k - r phi_k cos(theta_k - a)``; ``l`` sums that over the sections the
tendon crosses.

Because the shape depends on the tensions, (D1) is solved for all nine tensions
together, per sample (:func:`solve_d1`).  With ``G(t) = t - h(t)`` and
``h = t0 + k (q - l0 + l(t))``, (D1) is the complementarity problem ``t >= 0``,
``G(t) >= 0``, ``t G(t) = 0`` (a tendon is taut, ``G = 0``, or slack, ``t = 0``),
i.e. ``Phi(t) = 0`` with the Fischer-Burmeister function
``Phi_i = sqrt(t_i^2 + G_i^2) - t_i - G_i``.  Semismooth Newton on ``Phi`` with an
Armijo line search on ``psi = |Phi|^2 / 2``, which is continuously differentiable
(steepest descent where a Newton step does not descend), converges from any start
to a stationary point of ``psi``.  ``dG/dt = I + k C`` with ``C = -dl/dt`` the arm's
compliance as the tendons see it (closed form, :class:`QuadraticPaths`: ``l`` is
quadratic in ``t`` for both variants); the symmetric part of ``C`` is positive
semidefinite (exactly at the straight arm of the ``consistent`` variant, a sum of
Gram matrices; checked at every solution of ``bench/tension_solve.py``'s sweep), so
``dG/dt`` is a P-matrix: the stationary point is the unique solution, and near it
the steps are Newton's on the taut set (quadratic, the active set found exactly).
With ``slack_smoothing: w > 0`` the kink is replaced by ``w log(1 + exp(h / w))``:
``Phi = t - w log(1 + exp(h / w))``, damped Newton on the same merit.  A sample it
cannot solve (a non-finite displacement, no convergence, a solution with an arc
length or a path length <= 0) is reported, not raised (:class:`TensionSolution`);
:func:`solve_tensions` raises for it.

For positive tensions (D1) inverts in closed form:
``q = (t - t0) / k + l0 - l(t)`` (:func:`displacements_for`), which is how IK
plans in displacements: it solves in tensions, then maps them.

The block::

    actuation:
      mode: displacement           # or tension (the default: inputs are tensions)
      series_stiffness: 3000.0     # N/m: one value, one per section, or nine
      pretension: [1.0, 1.0, 1.0]  # N: one value, one per section, or nine
      slack_smoothing: 0.0         # N; 0 = the exact max(0, .)
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from . import kinematics as kin
from .constant_curvature import ConstantCurvatureModel
from .measurement import marker_positions_from_backbone
from .params import TENDONS_PER_SECTION, ArmParams, ArmParamsError, check_keys

MODES = ("tension", "displacement")
_KEYS = {"mode", "series_stiffness", "pretension", "slack_smoothing"}
_COMPLEX_STEP = 1e-30
NEWTON_TOLERANCE = 1e-9  # N: the solve stops where |t - max(0, h(t))| <= this, (D1)
SOLVE_ITERATIONS = 100
LINE_SEARCH_HALVINGS = 40
BATCH_HALVINGS = 8  # path lengths with a history: each halving is a whole-batch shape
STRIKES = 3
_ARMIJO = 1e-4  # sufficient decrease of the merit, a fraction of the predicted one
_DESCENT = 1e-10  # a Newton step must descend at least this much (times |d|^2.1)
_FB_DIAGONAL = 1.0 / np.sqrt(2.0)


class DisplacementError(ValueError):
    """Displacements of the wrong shape or non-finite, or a solve that failed."""


@dataclass(frozen=True)
class Actuation:
    """Numeric form of an ``actuation:`` block (tendon order ``tendon_1_1 … tendon_n_3``)."""

    mode: str
    series_stiffness: np.ndarray  # (3n,) N/m
    pretension: np.ndarray  # (3n,) N
    slack_smoothing: float = 0.0  # N

    @property
    def displacement(self) -> bool:
        return self.mode == "displacement"


def _per_tendon(value: Any, n: int, where: str, *, positive: bool) -> np.ndarray:
    nt = TENDONS_PER_SECTION * n
    if isinstance(value, bool):
        raise ArmParamsError(f"{where}: expected a number, {n} or {nt} numbers, got {value!r}")
    try:
        arr = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ArmParamsError(f"{where}: expected a number, {n} or {nt} numbers, "
                             f"got {value!r}") from None
    if arr.size == 1:
        arr = np.full(nt, arr[0])
    elif arr.size == n:
        arr = np.repeat(arr, TENDONS_PER_SECTION)
    elif arr.size != nt:
        raise ArmParamsError(f"{where}: expected a number, {n} (per section) or {nt} "
                             f"(per tendon) numbers, got {arr.size}")
    if not np.all(np.isfinite(arr)):
        raise ArmParamsError(f"{where}: values must be finite, got {value!r}")
    if positive and np.any(arr <= 0):
        raise ArmParamsError(f"{where}: values must be > 0, got {value!r}")
    if not positive and np.any(arr < 0):
        raise ArmParamsError(f"{where}: values must be >= 0, got {value!r}")
    return arr


def parse_actuation(block: Mapping[str, Any] | None, n_sections: int,
                    source: str = "<actuation>") -> Actuation:
    """Validate an ``actuation:`` block; errors name the file and the key."""
    nt = TENDONS_PER_SECTION * n_sections
    if not block:
        return Actuation("tension", np.full(nt, np.inf), np.zeros(nt))
    where = f"{source}: actuation"
    if not isinstance(block, Mapping):
        raise ArmParamsError(f"{where}: must be a mapping, got {block!r}")
    check_keys(block, _KEYS, where)
    mode = block.get("mode", "tension")
    if mode not in MODES:
        raise ArmParamsError(f"{where}.mode: must be one of {MODES}, got {mode!r}")
    if mode == "tension":
        return Actuation("tension", np.full(nt, np.inf), np.zeros(nt))
    for key in ("series_stiffness", "pretension"):
        if key not in block:
            raise ArmParamsError(f"{where}: mode displacement needs {key!r}")
    smoothing = block.get("slack_smoothing", 0.0)
    if isinstance(smoothing, bool) or not isinstance(smoothing, int | float) \
            or not np.isfinite(smoothing) or smoothing < 0:
        raise ArmParamsError(f"{where}.slack_smoothing: expected a number >= 0 (N), "
                             f"got {smoothing!r}")
    return Actuation(
        mode="displacement",
        series_stiffness=_per_tendon(block["series_stiffness"], n_sections,
                                     f"{where}.series_stiffness", positive=True),
        pretension=_per_tendon(block["pretension"], n_sections, f"{where}.pretension",
                               positive=False),
        slack_smoothing=float(smoothing),
    )


def actuation_of(arm: ArmParams) -> Actuation:
    return parse_actuation(arm.actuation, arm.n_sections, arm.source)


def check_displacements(arm: ArmParams, displacements: Any) -> np.ndarray:
    """Validate and reshape displacements to (M, 3n).  Accepts (3n,) or (M, 3n)."""
    q = _displacement_rows(arm, displacements)
    bad = ~np.isfinite(q)
    if bad.any():
        row, col = np.argwhere(bad)[0]
        raise DisplacementError(f"displacement {arm.joint_names[col]} is not finite "
                                f"(sample {row})")
    return q


# --------------------------------------------------------------------- path lengths


def _routing(arm: ArmParams) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3n) 1 where tendon q crosses section k, and (n, 3n, 2) its offset vector
    ``r (cos a, sin a)`` in the frame of section k (zero where it does not cross)."""
    n = arm.n_sections
    nt = arm.n_tendons
    crosses = np.zeros((n, nt))
    offsets = np.zeros((n, nt, 2))
    for i in range(n):
        angle = kin.TENDON_ANGLES - arm.plane_offsets[i]
        for k in range(i, -1, -1):
            cols = slice(TENDONS_PER_SECTION * i, TENDONS_PER_SECTION * (i + 1))
            crosses[k, cols] = 1.0
            offsets[k, cols, 0] = arm.tendon_radii[i] * np.cos(angle)
            offsets[k, cols, 1] = arm.tendon_radii[i] * np.sin(angle)
            angle = angle - arm.joint_offsets[k]  # into the frame of section k - 1
    return crosses, offsets


def rest_path_lengths(arm: ArmParams) -> np.ndarray:
    """(3n,) path length ``l0`` of every tendon in the unloaded straight arm."""
    crosses, _ = _routing(arm)
    return arm.lengths @ crosses


class QuadraticPaths:
    """Path lengths and their exact Jacobian in closed form; both variants make them
    quadratic in the tensions.  In section k the moment is ``m_k = sum_j t_j d_kj``
    (every tendon crossing k, at its offset ``d_kj`` in the frame of k, eqs. (13)-(14)).
    ``consistent``: ``phi_k cos(theta_k - a_q) r_q = s_k (d_kq . m_k) / B_k``, so
    ``l_q = sum_k C_kq (L_k - S_k . t) (1 - A_kq . t)`` with ``A_kq = d_kq d_k^T / B_k``
    (symmetric: the compliance of a conservative arm).  ``paper`` (eq. (12): the distal
    term ``B_N Phi_N`` unscaled): each tendon's moment is weighted by the arc length of
    the section it ends in, ``s_o(j)``, so ``l_q = sum_k C_kq (s_k - sum_j A_kqj s_o(j) t_j)``.
    A few einsums per call."""

    def __init__(self, arm: ArmParams) -> None:
        crosses, offsets = _routing(arm)
        self.paper = arm.variant == "paper"
        self.C = crosses  # (n, 3n)
        self.S = crosses / (3.0 * arm.axial_stiffness)[:, None]  # eq. (6) with 3K
        self.L = arm.lengths.copy()
        self.A = np.einsum("kqc,kjc->kqj", offsets, offsets) \
            / arm.effective_bending_stiffness[:, None, None]
        self.owner = np.repeat(np.arange(arm.n_sections), TENDONS_PER_SECTION)
        self.P = np.einsum("kq,kqj->qj", crosses, self.A)  # paper: sum over the sections
        self.axial = crosses.T @ self.S  # (3n, 3n): d (sum_k C_kq s_k) / dt = -axial
        n, nt = crosses.shape
        self._A_flat = self.A.reshape(n * nt, nt).T  # t @ this = (A_kq . t) flattened
        self._CA_flat = (crosses[:, :, None] * self.A).reshape(n, nt * nt)

    def _parts(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        s = self.L - t @ self.S.T  # (M, n)
        a = (t @ self._A_flat).reshape(t.shape[0], *self.C.shape)  # (M, n, 3n): A_kq . t
        return s, a

    def lengths(self, t: np.ndarray) -> np.ndarray:
        if self.paper:
            s = self.L - t @ self.S.T
            return s @ self.C - (t * s[:, self.owner]) @ self.P.T
        s, a = self._parts(t)
        return s @ self.C - np.einsum("mk,mkq->mq", s, a * self.C)

    def jacobian(self, t: np.ndarray) -> np.ndarray:
        if self.paper:
            s = self.L - t @ self.S.T
            return (-self.axial[None] - self.P[None] * s[:, self.owner][:, None, :]
                    + (self.P[None] * t[:, None, :]) @ self.S[self.owner])
        s, a = self._parts(t)
        nt = self.C.shape[1]
        # -sum_k C_kq S_kj (1 - A_kq . t) - sum_k C_kq s_k A_kqj
        return (-np.swapaxes(self.C * (1.0 - a), 1, 2) @ self.S
                - (s @ self._CA_flat).reshape(t.shape[0], nt, nt))


def _fast_paths(arm: ArmParams) -> QuadraticPaths | None:
    return QuadraticPaths(arm) if arm.variant in ("consistent", "paper") else None


def path_lengths(arm: ArmParams, tensions: np.ndarray, variant: str | None = None
                 ) -> np.ndarray:
    """(M, 3n) path length of every tendon through the constant-curvature shape the
    tensions (M, 3n) produce: ``sum_k s_k - r phi_k cos(theta_k - a)`` over the
    sections it crosses, with ``s_k`` from eq. (6).  Complex-safe (no norms: ``phi
    cos(theta - a)`` is the rotation vector dotted with the offset)."""
    t = kin.check_tensions(arm, tensions, allow_negative=True)
    s = kin.arc_lengths(arm, t)
    b = kin.bending_vectors(arm, t, s, variant)
    u = b / arm.effective_bending_stiffness[None, :, None]  # phi (cos theta, sin theta)
    crosses, offsets = _routing(arm)
    return s @ crosses - np.einsum("mkc,kqc->mq", u, offsets)


def path_length_jacobian(arm: ArmParams, tensions: np.ndarray,
                         variant: str | None = None) -> np.ndarray:
    """(M, 3n, 3n) exact ``d l_i / d t_j`` by complex step (one batched call)."""
    t = np.asarray(tensions, dtype=float).reshape(-1, arm.n_tendons)
    M, nt = t.shape
    perturbed = t[:, None, :] + 1j * _COMPLEX_STEP * np.eye(nt)[None]
    lengths = path_lengths(arm, perturbed.reshape(M * nt, nt), variant)
    return np.transpose((lengths.imag / _COMPLEX_STEP).reshape(M, nt, nt), (0, 2, 1))


# --------------------------------------------------------------------- the solve


def _slack(h: np.ndarray, width: float) -> tuple[np.ndarray, np.ndarray]:
    """``max(0, h)`` (or its softplus of ``width``) and its derivative."""
    if width <= 0:
        return np.maximum(h, 0.0), (h > 0).astype(float)
    z = h / width
    return width * np.logaddexp(0.0, z), 0.5 * (1.0 + np.tanh(0.5 * z))


LengthFn = Callable[[np.ndarray], np.ndarray]
JacobianFn = Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True)
class TensionSolution:
    """Per-sample result of :func:`solve_d1`."""

    tensions: np.ndarray  # (M, 3n) N; where not solved the best iterate (NaN: input not finite)
    solved: np.ndarray  # (M,) bool: (D1) holds to the tolerance and the shape is physical
    residual: np.ndarray  # (M,) N: max_i |t_i - max(0, h_i(t))|, the residual of (D1)
    iterations: np.ndarray  # (M,) int
    reasons: dict[int, str] = field(default_factory=dict)  # row -> why it was not solved

    @property
    def n_unsolved(self) -> int:
        return int(np.count_nonzero(~self.solved))

    def failures(self) -> list[tuple[int, str]]:
        return sorted(self.reasons.items())


def _fischer_burmeister(a: np.ndarray, b: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``phi(a, b) = sqrt(a^2 + b^2) - a - b`` (zero iff a >= 0, b >= 0, a b = 0) and its
    partial derivatives; at (0, 0) the element (1/sqrt 2 - 1, 1/sqrt 2 - 1) of the
    generalised gradient."""
    r = np.hypot(a, b)
    both = (a > 0) & (b > 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        # both positive: the same value without the cancellation of r - a - b
        phi = np.where(both, -2.0 * a * b / np.where(both, r + a + b, 1.0), r - a - b)
        safe = r > 0
        rr = np.where(safe, r, 1.0)
        da = np.where(safe, a / rr, _FB_DIAGONAL) - 1.0
        db = np.where(safe, b / rr, _FB_DIAGONAL) - 1.0
    return phi, da, db


def _start(base: np.ndarray, k: np.ndarray, l0: np.ndarray, width: float) -> np.ndarray:
    # the straight arm's path lengths: (D1) with l = l0
    return _slack(base + k * l0, width)[0]


def solve_d1(arm: ArmParams, displacements: Any, *, lengths: LengthFn | None = None,
             length_jacobian: JacobianFn | None = None, initial: np.ndarray | None = None,
             tolerance: float = NEWTON_TOLERANCE, max_iterations: int = SOLVE_ITERATIONS
             ) -> TensionSolution:
    """Tensions (M, 3n) that satisfy (D1) for displacements (M, 3n), sample by sample,
    never raising on a sample (the method: the module docstring).

    With ``slack_smoothing: 0`` (D1) is the complementarity problem ``t >= 0``,
    ``G(t) = t - h(t) >= 0``, ``t G = 0``, written as ``Phi(t) = FB(t, G(t)) = 0`` with
    the Fischer-Burmeister function; with ``w > 0`` it is the smooth equation
    ``Phi(t) = t - w log(1 + exp(h / w)) = 0``.  Semismooth Newton on ``Phi`` with an
    Armijo line search on the merit ``psi = |Phi|^2 / 2`` (continuously differentiable;
    the steepest descent ``-H^T Phi`` where the Newton step does not descend).

    ``lengths``/``length_jacobian`` default to the constant-curvature path lengths and
    their exact Jacobian; a model with more physics passes its own path lengths (then
    always evaluated on the whole batch, in order, since they may carry history) and
    may pass the constant-curvature Jacobian as a quasi-Newton matrix.  A sample with a
    non-finite displacement, one not solved in ``max_iterations`` steps, and one whose
    solution is not a physical shape (an arc length of eq. (6) or a path length <= 0)
    is reported in ``reasons`` and has ``solved = False``."""
    act = actuation_of(arm)
    if not act.displacement:
        raise DisplacementError(f"{arm.source}: the arm is tension-driven (no actuation "
                                "block with mode: displacement)")
    q_in = _displacement_rows(arm, displacements)
    M, nt = q_in.shape
    finite = np.all(np.isfinite(q_in), axis=1)
    q = np.where(finite[:, None], q_in, 0.0)  # placeholders: reported, not solved
    separable = lengths is None
    fast = _fast_paths(arm)
    if lengths is None:
        lengths = fast.lengths if fast else (lambda t: path_lengths(arm, t))
    if length_jacobian is None:
        length_jacobian = fast.jacobian if fast else (lambda t: path_length_jacobian(arm, t))
    k, t0, l0 = act.series_stiffness, act.pretension, rest_path_lengths(arm)
    width = act.slack_smoothing
    base = t0 + k * (q - l0)  # h(t) = base + k l(t)

    t = _start(base, k, l0, width)
    if initial is not None:
        given = np.asarray(initial, dtype=float).reshape(M, nt)
        ok = np.all(np.isfinite(given), axis=1)
        t[ok] = given[ok]

    def h_of(tt: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """h (len(rows), nt) at the tensions ``tt`` of ``rows`` (the others as in ``t``)."""
        if separable:
            return base[rows] + k * lengths(tt)
        full = t.copy()
        full[rows] = tt
        return (base + k * lengths(full))[rows]

    def merit(tt: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Phi, psi and the (D1) residual max |t - max(0, h)|."""
        if width > 0:
            phi = tt - _slack(h, width)[0]
            res = np.max(np.abs(phi), axis=1)
        else:
            phi = _fischer_burmeister(tt, tt - h)[0]
            res = np.max(np.abs(tt - np.maximum(h, 0.0)), axis=1)
        with np.errstate(over="ignore", invalid="ignore"):
            psi = 0.5 * np.sum(phi * phi, axis=1)
        return phi, np.where(np.isfinite(psi), psi, np.inf), np.where(np.isfinite(res), res,
                                                                    np.inf)

    every = np.arange(M)
    h = h_of(t[every], every) if separable else h_of(t, every)
    phi, psi, res = merit(t, h)
    # iterate below the tolerance, to where rounding in h = base + k l sets the floor: the
    # last steps are Newton's (quadratic), so this costs about one step
    floor = 64.0 * np.finfo(float).eps * np.max(np.abs(base) + k * np.abs(l0), axis=1)
    target = np.clip(floor, 1e-3 * tolerance, tolerance)
    iterations = np.zeros(M, dtype=int)
    converged = finite & (res <= target)
    gradient_next = np.zeros(M, dtype=bool)  # the Newton step failed: steepest descent once
    stalled = np.zeros(M, dtype=bool)
    strikes = np.zeros(M, dtype=int)
    eye = np.eye(nt)
    for _ in range(max_iterations):
        # path lengths with a history (friction) couple the samples: every one is checked
        # again after each step, since a neighbour's step moves it too
        active = finite & ~stalled & ((res > target) if not separable else ~converged)
        rows = np.flatnonzero(active)
        if rows.size == 0:
            break
        iterations[rows] += 1
        tr, hr, phir = t[rows], h[rows], phi[rows]
        Lt = length_jacobian(tr)
        if width > 0:
            dg = _slack(hr, width)[1]
            H = eye[None] - (dg * k)[:, :, None] * Lt
        else:
            _, da, db = _fischer_burmeister(tr, tr - hr)
            H = (da + db)[:, :, None] * eye[None] - (db * k)[:, :, None] * Lt
        grad = np.einsum("mji,mj->mi", H, phir)  # grad psi = H^T Phi
        step = _newton_steps(H, -phir)
        slope = np.einsum("mi,mi->m", grad, step)
        norm = np.linalg.norm(step, axis=1)
        descent = np.isfinite(slope) & (slope <= -_DESCENT * norm ** 2.1) \
            & ~gradient_next[rows]
        if not separable:
            # a quasi-Newton matrix gives no true gradient to fall back on
            step = np.where(np.isfinite(step), step, 0.0)
            failed = _batch_line_search(t, rows, step, slope, psi,
                                        lambda tt: base + k * lengths(tt), merit,
                                        (h, phi, psi, res))
            # a sample without decrease in STRIKES steps running is left where it is (a
            # switch of its friction direction, say): it would only make every halving
            # of the others' steps a whole-batch shape again
            strikes[rows] = np.where(failed, strikes[rows] + 1, 0)
            stalled |= strikes >= STRIKES
            converged = finite & (res <= target)
            continue
        step = np.where(descent[:, None], step, -grad)
        slope = np.where(descent, slope, -np.sum(grad * grad, axis=1))
        gradient_next[rows] = False
        alpha = np.ones(rows.size)
        pending = np.ones(rows.size, dtype=bool)
        for _ in range(LINE_SEARCH_HALVINGS):
            idx = np.flatnonzero(pending)
            trial = tr[idx] + alpha[idx, None] * step[idx]
            h_new = h_of(trial, rows[idx])
            phi_new, psi_new, res_new = merit(trial, h_new)
            ok = psi_new <= psi[rows[idx]] + _ARMIJO * alpha[idx] * slope[idx]
            acc = rows[idx[ok]]
            t[acc], h[acc], phi[acc], psi[acc], res[acc] = (trial[ok], h_new[ok], phi_new[ok],
                                                            psi_new[ok], res_new[ok])
            pending[idx[ok]] = False
            if not pending.any():
                break
            alpha[pending] *= 0.5
        failed = rows[pending]
        # no decrease along the Newton step: try steepest descent; along that too: stalled
        gradient_next[failed[descent[pending]]] = True
        stalled[failed[~descent[pending]]] = True
        converged |= finite & (res <= target)

    # The answer has t >= 0 (the kinematics refuse less) and a slack tendon at exactly 0.
    # Clipping moves the others by up to k |dl/dt| times what it removes (hundreds of
    # times on a soft arm behind stiff springs), so one Newton step on (D1) with the
    # solution's switch follows it, kept where it lowers the residual.
    rows = np.flatnonzero(finite & np.any(t < 0, axis=1))
    if rows.size:
        tc = np.maximum(t[rows], 0.0)
        t[rows] = tc
        hc = h_of(tc, rows)
        g, dg = _slack(hc, width)
        res_c = np.max(np.abs(tc - g), axis=1)
        J = eye[None] - (dg * k)[:, :, None] * length_jacobian(tc)
        tn = np.maximum(tc - _newton_steps(J, tc - g), 0.0)
        tn = np.where(np.isfinite(tn), tn, tc)
        hn = h_of(tn, rows)
        res_n = np.max(np.abs(tn - _slack(hn, width)[0]), axis=1)
        better = res_n < res_c
        t[rows] = np.where(better[:, None], tn, tc)
        if separable:
            h[rows] = np.where(better[:, None], hn, hc)
            res[rows] = np.where(better, res_n, res_c)
        else:  # the whole batch at the answer, evaluated together
            h[...] = base + k * lengths(t)
            res[...] = np.max(np.abs(t - _slack(h, width)[0]), axis=1)
    converged = finite & (res <= tolerance)

    reasons: dict[int, str] = {}
    for row in np.flatnonzero(~finite):
        col = int(np.flatnonzero(~np.isfinite(q_in[row]))[0])
        reasons[int(row)] = f"displacement {arm.joint_names[col]} is not finite"
    for row in np.flatnonzero(finite & ~converged):
        how = "the line search stalled" if stalled[row] else \
            f"not converged in {max_iterations} steps"
        reasons[int(row)] = f"{how} (|F| = {res[row]:.3g} N)"
    s_arc = kin.arc_lengths(arm, t.reshape(M, arm.n_sections, TENDONS_PER_SECTION))
    with np.errstate(invalid="ignore"):
        path = (h - base) / k  # the path lengths at the answer
        physical = np.all(s_arc > 0, axis=1) & np.all(path > 0, axis=1)
    for row in np.flatnonzero(converged & ~physical):
        if np.any(s_arc[row] <= 0):
            i = int(np.argmin(s_arc[row]))
            what = f"section {i + 1}'s arc length (eq. (6)) {1e3 * s_arc[row, i]:.4g} mm"
        else:
            i = int(np.argmin(path[row]))
            what = f"{arm.joint_names[i]}'s path length {1e3 * path[row, i]:.4g} mm"
        reasons[int(row)] = (f"no physical solution: (D1) holds only with {what} "
                             f"(tensions up to {np.max(t[row]):.4g} N)")
    solved = converged & physical
    t[~finite] = np.nan
    return TensionSolution(tensions=t, solved=solved, residual=np.where(finite, res, np.nan),
                           iterations=iterations, reasons=reasons)


def _batch_line_search(t: np.ndarray, rows: np.ndarray, step: np.ndarray, slope: np.ndarray,
                       psi0: np.ndarray, h_fn: Callable[[np.ndarray], np.ndarray],
                       merit: Callable, state: tuple[np.ndarray, ...]) -> np.ndarray:
    """Backtracking for path lengths that couple the samples (a history): every trial
    evaluates the whole batch, each sample at its own step length, so the state left
    is one consistent evaluation; a sample without decrease after the last halving
    takes that (small) step.  Updates ``t`` and ``state = (h, phi, psi, res)`` in place
    and returns, per row of ``rows``, whether it found no decrease."""
    alpha = np.ones(rows.size)
    tr = t[rows].copy()
    for _ in range(BATCH_HALVINGS):
        t[rows] = tr + alpha[:, None] * step
        h = h_fn(t)
        phi, psi, res = merit(t, h)
        worse = ~(psi[rows] <= psi0[rows] + _ARMIJO * alpha * slope)
        if not worse.any():
            break
        alpha[worse] *= 0.5
    for old, new in zip(state, (h, phi, psi, res), strict=True):
        old[...] = new
    return worse


def _newton_steps(H: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """Solve ``H d = rhs`` per sample; NaN where ``H`` is singular."""
    try:
        return np.linalg.solve(H, rhs[..., None])[..., 0]
    except np.linalg.LinAlgError:
        out = np.full_like(rhs, np.nan)
        for m in range(H.shape[0]):
            with contextlib.suppress(np.linalg.LinAlgError):
                out[m] = np.linalg.solve(H[m], rhs[m])
        return out


def _displacement_rows(arm: ArmParams, displacements: Any) -> np.ndarray:
    """(M, 3n) float displacements, shape checked (not finiteness)."""
    q = np.asarray(displacements)
    if not np.issubdtype(q.dtype, np.number):
        raise DisplacementError(f"displacements must be numbers, got dtype {q.dtype}")
    nt = arm.n_tendons
    if q.ndim == 1:
        q = q.reshape(1, -1)
    if q.ndim != 2 or q.shape[1] != nt:
        raise DisplacementError(f"expected {nt} displacements per sample, got shape {q.shape}")
    return q.astype(float, copy=False)


def solve_tensions(arm: ArmParams, displacements: Any, *,
                   lengths: LengthFn | None = None, length_jacobian: JacobianFn | None = None,
                   initial: np.ndarray | None = None, tolerance: float = NEWTON_TOLERANCE,
                   max_iterations: int = SOLVE_ITERATIONS, strict: bool = True
                   ) -> np.ndarray:
    """Tensions (M, 3n) that satisfy (D1) for displacements (M, 3n) (:func:`solve_d1`).

    A non-finite displacement raises :class:`DisplacementError` naming the sample and
    the tendon, and so does a sample that is not solved; with ``strict=False`` such
    samples are NaN instead (the others are kept)."""
    if strict:
        check_displacements(arm, displacements)
    sol = solve_d1(arm, displacements, lengths=lengths, length_jacobian=length_jacobian,
                   initial=initial, tolerance=tolerance, max_iterations=max_iterations)
    if strict and sol.n_unsolved:
        raise unsolved_error(arm, displacements, sol)
    t = sol.tensions.copy()
    t[~sol.solved] = np.nan
    return t


def unsolved_error(arm: ArmParams, displacements: Any, sol: TensionSolution
                   ) -> DisplacementError:
    """The error for the samples ``sol`` could not solve (the first named, all counted)."""
    q = _displacement_rows(arm, displacements)
    row, why = sol.failures()[0]
    more = f" ({sol.n_unsolved} of {q.shape[0]} samples not solved)" \
        if sol.n_unsolved > 1 else ""
    return DisplacementError(f"{arm.source}: sample {row}: tensions for displacements "
                             f"{q[row].tolist()} m: {why}{more}")


def tension_sensitivity(arm: ArmParams, tensions: np.ndarray,
                        length_jacobian: np.ndarray | None = None) -> np.ndarray:
    """(M, 3n, 3n) ``dt/dq`` at a solution of (D1), by the implicit function theorem:
    ``(I - D k dl/dt) dt = D k dq`` with ``D`` the slack switch (0 for a slack tendon)."""
    act = actuation_of(arm)
    t = np.asarray(tensions, dtype=float).reshape(-1, arm.n_tendons)
    if length_jacobian is not None:
        Lt = length_jacobian
    else:
        fast = _fast_paths(arm)
        Lt = fast.jacobian(t) if fast else path_length_jacobian(arm, t)
    k = act.series_stiffness
    # the switch from the solution: a tendon at zero tension is slack
    h = t if act.slack_smoothing <= 0 else None
    if h is None:
        # invert the softplus: h = w log(exp(t / w) - 1)
        w = act.slack_smoothing
        h = w * np.log(np.expm1(np.maximum(t, 1e-300) / w))
    dg = _slack(h, act.slack_smoothing)[1]
    Dk = dg * k
    Jf = np.eye(arm.n_tendons)[None] - Dk[:, :, None] * Lt
    return np.linalg.solve(Jf, np.einsum("mi,ij->mij", Dk, np.eye(arm.n_tendons)))


def displacements_for(arm: ArmParams, tensions: np.ndarray) -> np.ndarray:
    """(M, 3n) displacements that produce ``tensions`` (M, 3n), the closed-form
    inverse of (D1): ``q = (t - t0) / k + l0 - l(t)``.  A slack tendon (t = 0)
    gets the displacement at which it just becomes taut (any smaller one is slack
    too).  Exact for ``slack_smoothing: 0``."""
    act = actuation_of(arm)
    if not act.displacement:
        raise DisplacementError(f"{arm.source}: the arm is tension-driven")
    t = kin.check_tensions(arm, tensions).reshape(-1, arm.n_tendons)
    return (t - act.pretension) / act.series_stiffness + rest_path_lengths(arm) \
        - path_lengths(arm, t)


def tension_arm(arm: ArmParams) -> ArmParams:
    """The same arm driven by tensions (the mechanics behind the series springs)."""
    return arm.replace(actuation={})


class DisplacementModel:
    """A tension model behind series springs: every method takes displacements.

    ``inner`` is the model of the mechanics (default: the constant-curvature model
    of the same arm); ``tensions(q)`` solves (D1) with the constant-curvature path
    lengths, exactly.  Same methods as the tension models (``tip_pose``,
    ``backbone``, ``markers``, ``jacobian``), so calibration and the tools run it.
    """

    def __init__(self, arm: ArmParams, inner: Any = None, warm_start: dict | None = None,
                 *, strict: bool = True) -> None:
        """``warm_start``: a dict the model reads and updates with its last solution, so
        that fitting (the same displacements at nearby parameters, over and over)
        starts next to the answer; results agree to ``NEWTON_TOLERANCE``.

        ``strict``: a sample (D1) cannot be solved for (a non-finite displacement, no
        physical solution) raises :class:`DisplacementError`; with ``strict=False`` its
        tensions, poses and markers are NaN and ``unsolved_`` lists it as (row, reason)
        (what a fit over a recording wants: the other samples are kept)."""
        if not arm.displacement_driven:
            raise DisplacementError(f"{arm.source}: DisplacementModel needs an actuation "
                                    "block with mode: displacement")
        self.arm = arm
        self.actuation = actuation_of(arm)
        self.inner = inner if inner is not None else ConstantCurvatureModel(arm)
        self._mechanics = tension_arm(arm)
        self._warm = warm_start
        self.strict = strict
        self.unsolved_: list[tuple[int, str]] = []

    def tensions(self, displacements: Any) -> np.ndarray:
        """(M, 3n) tensions of (D1); NaN rows for unsolved samples (``strict=False``)."""
        q = check_displacements(self.arm, displacements) if self.strict \
            else _displacement_rows(self.arm, displacements)
        warm = self._warm
        initial = None
        if warm is not None and warm.get("q") is not None and warm["q"].shape == q.shape \
                and np.array_equal(warm["q"], q, equal_nan=True):
            initial = warm["t"]
        sol = solve_d1(self.arm, q, initial=initial)
        self.unsolved_ = sol.failures()
        if self.strict and sol.n_unsolved:
            raise unsolved_error(self.arm, q, sol)
        t = np.where(sol.solved[:, None], sol.tensions, np.nan)
        if warm is not None:
            warm.update(q=q.copy(), t=t)
        return t

    def _solved(self, displacements: Any) -> tuple[np.ndarray, np.ndarray]:
        """The tensions of the solved samples (at least one row) and the solved mask."""
        t = self.tensions(displacements)
        ok = np.all(np.isfinite(t), axis=1)
        return (t[ok] if ok.any() else np.zeros((1, t.shape[1]))), ok

    @staticmethod
    def _pad(x: np.ndarray, ok: np.ndarray) -> np.ndarray:
        """Per-sample values of the solved samples, NaN for the others."""
        if ok.all():
            return x
        full = np.full((ok.size, *x.shape[1:]), np.nan)
        full[ok] = x[:int(ok.sum())]
        return full

    def tip_pose(self, displacements: Any) -> kin.Pose:
        t, ok = self._solved(displacements)
        pose = kin.forward_kinematics(self._mechanics, t)
        return kin.Pose(position=self._pad(pose.position, ok),
                        rotation=self._pad(pose.rotation, ok))

    def backbone(self, displacements: Any, stations_per_section: int = 20,
                 stations: np.ndarray | None = None) -> kin.Backbone:
        t, ok = self._solved(displacements)
        bb = kin.backbone(self._mechanics, t, stations_per_section=stations_per_section,
                          stations=stations)
        return replace(bb, position=self._pad(bb.position, ok),
                       rotation=self._pad(bb.rotation, ok), arc=self._pad(bb.arc, ok))

    def markers(self, displacements: Any, marker_stations: np.ndarray) -> np.ndarray:
        t, ok = self._solved(displacements)
        return self._pad(marker_positions_from_backbone(
            lambda tt, stations: kin.backbone(self._mechanics, tt, stations=stations), t,
            marker_stations, self.arm), ok)

    def jacobian(self, displacements: Any, orientation: bool = False) -> np.ndarray:
        """Exact tip Jacobian (3|6, 3n) or (M, 3|6, 3n) with respect to displacements:
        the tension Jacobian times ``dt/dq``."""
        single = np.ndim(displacements) == 1
        t, ok = self._solved(displacements)
        Jt = kin.jacobian(self._mechanics, t, orientation=orientation)
        J = self._pad(Jt.reshape(t.shape[0], -1, self.arm.n_tendons)
                      @ tension_sensitivity(self.arm, t), ok)
        return J[0] if single else J
