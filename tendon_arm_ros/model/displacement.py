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
tendon crosses.  Because the shape depends on the tensions, (D1) is solved for
all nine tensions together, per sample, by Newton's method on
``F(t) = t - max(0, h(t))`` with the exact Jacobian
``I - diag(h > 0) k dl/dt`` (``dl/dt`` by complex step, exact to rounding):
a slack tendon contributes the identity row (its tension is pinned at zero and
does not depend on the others).  With ``slack_smoothing: w > 0`` the kink is
replaced by ``w log(1 + exp(h / w))`` and the Jacobian by its sigmoid.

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

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import kinematics as kin
from .constant_curvature import ConstantCurvatureModel
from .measurement import marker_positions_from_backbone
from .params import TENDONS_PER_SECTION, ArmParams, ArmParamsError, check_keys

MODES = ("tension", "displacement")
_KEYS = {"mode", "series_stiffness", "pretension", "slack_smoothing"}
_COMPLEX_STEP = 1e-30
NEWTON_TOLERANCE = 1e-9  # N, largest tension change at which Newton stops
NEWTON_ITERATIONS = 60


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
    q = np.asarray(displacements)
    if not np.issubdtype(q.dtype, np.number):
        raise DisplacementError(f"displacements must be numbers, got dtype {q.dtype}")
    nt = arm.n_tendons
    if q.ndim == 1:
        q = q.reshape(1, -1)
    if q.ndim != 2 or q.shape[1] != nt:
        raise DisplacementError(f"expected {nt} displacements per sample, got shape {q.shape}")
    q = q.astype(float, copy=False)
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
    """Path lengths and their exact Jacobian in closed form for the ``consistent``
    variant, where they are quadratic in the tensions: in section k the moment is
    ``m_k = sum_j t_j d_kj`` (every tendon crossing k, at its offset ``d_kj`` in the
    frame of k, eqs. (13)-(14)), so ``phi_k cos(theta_k - a_q) r_q = s_k (d_kq . m_k) / B_k``
    and ``l_q = sum_k C_kq (L_k - S_k . t) (1 - A_kq . t)`` with ``A_kq = d_kq d_k^T / B_k``
    (symmetric: the compliance of a conservative arm).  A few einsums per call."""

    def __init__(self, arm: ArmParams) -> None:
        crosses, offsets = _routing(arm)
        self.C = crosses  # (n, 3n)
        self.S = crosses / (3.0 * arm.axial_stiffness)[:, None]  # eq. (6) with 3K
        self.L = arm.lengths.copy()
        self.A = np.einsum("kqc,kjc->kqj", offsets, offsets) \
            / arm.effective_bending_stiffness[:, None, None]

    def _parts(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        s = self.L - t @ self.S.T  # (M, n)
        a = np.einsum("mj,kqj->mkq", t, self.A)  # (M, n, 3n)
        return s, a

    def lengths(self, t: np.ndarray) -> np.ndarray:
        s, a = self._parts(t)
        return np.einsum("mk,mkq,kq->mq", s, 1.0 - a, self.C)

    def jacobian(self, t: np.ndarray) -> np.ndarray:
        s, a = self._parts(t)
        return (-np.einsum("kq,kj,mkq->mqj", self.C, self.S, 1.0 - a)
                - np.einsum("kq,mk,kqj->mqj", self.C, s, self.A))


def _fast_paths(arm: ArmParams) -> QuadraticPaths | None:
    return QuadraticPaths(arm) if arm.variant == "consistent" else None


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


def solve_tensions(arm: ArmParams, displacements: Any, *,
                   lengths: LengthFn | None = None, length_jacobian: JacobianFn | None = None,
                   initial: np.ndarray | None = None, tolerance: float = NEWTON_TOLERANCE,
                   max_iterations: int = NEWTON_ITERATIONS, strict: bool = True
                   ) -> np.ndarray:
    """Tensions (M, 3n) that satisfy (D1) for displacements (M, 3n) (module docstring).

    ``lengths``/``length_jacobian`` default to the constant-curvature path lengths and
    their exact Jacobian; a model with more physics passes its own path lengths (and
    may pass the constant-curvature Jacobian as a quasi-Newton matrix).  Steps are
    halved where they would not lower ``|F|`` (kinks of the slack switch).  A sample
    that does not converge raises :class:`DisplacementError`, or with ``strict=False``
    keeps its last iterate (a fit then sees a large residual, not a crash)."""
    act = actuation_of(arm)
    if not act.displacement:
        raise DisplacementError(f"{arm.source}: the arm is tension-driven (no actuation "
                                "block with mode: displacement)")
    q = check_displacements(arm, displacements)
    fast = _fast_paths(arm)
    if lengths is None:
        lengths = fast.lengths if fast else (lambda t: path_lengths(arm, t))
    if length_jacobian is None:
        length_jacobian = fast.jacobian if fast else (lambda t: path_length_jacobian(arm, t))
    k, t0, l0 = act.series_stiffness, act.pretension, rest_path_lengths(arm)
    width = act.slack_smoothing
    M, nt = q.shape
    base = t0 + k * (q - l0)  # h(t) = base + k l(t)

    def residual(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        h = base + k * lengths(t)
        g, dg = _slack(h, width)
        return t - g, dg

    if initial is None:
        # the straight arm's path lengths: a start that is never far (bending gives
        # back at most r phi per section)
        t = _slack(base + k * l0, width)[0]
    else:
        t = np.maximum(np.asarray(initial, dtype=float).reshape(M, nt), 0.0)
    F, dg = residual(t)
    eye = np.eye(nt)
    for _ in range(max_iterations):
        Jf = eye[None] - (dg * k)[:, :, None] * length_jacobian(t)
        step = np.linalg.solve(Jf, F[..., None])[..., 0]
        alpha = np.ones(M)
        norm0 = np.linalg.norm(F, axis=1)
        for _ in range(12):
            t_new = np.maximum(t - alpha[:, None] * step, 0.0)
            F_new, dg_new = residual(t_new)
            worse = np.linalg.norm(F_new, axis=1) > norm0 * (1.0 - 1e-4 * alpha) + 1e-12
            if not worse.any():
                break
            alpha = np.where(worse, 0.5 * alpha, alpha)
        change = np.max(np.abs(t_new - t), axis=1)
        t, F, dg = t_new, F_new, dg_new
        if np.all((change < tolerance) | (np.max(np.abs(F), axis=1) < tolerance)):
            return t
    worst = int(np.argmax(np.max(np.abs(F), axis=1)))
    if strict and np.max(np.abs(F[worst])) > 1e3 * tolerance:
        raise DisplacementError(
            f"{arm.source}: tensions for displacements {q[worst].tolist()} did not converge "
            f"in {max_iterations} Newton steps (|F| = {np.max(np.abs(F[worst])):.3g} N)")
    return t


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

    def __init__(self, arm: ArmParams, inner: Any = None, warm_start: dict | None = None
                 ) -> None:
        """``warm_start``: a dict the model reads and updates with its last solution, so
        that fitting (the same displacements at nearby parameters, over and over)
        starts Newton next to the answer; results agree to ``NEWTON_TOLERANCE``."""
        if not arm.displacement_driven:
            raise DisplacementError(f"{arm.source}: DisplacementModel needs an actuation "
                                    "block with mode: displacement")
        self.arm = arm
        self.actuation = actuation_of(arm)
        self.inner = inner if inner is not None else ConstantCurvatureModel(arm)
        self._mechanics = tension_arm(arm)
        self._warm = warm_start

    def tensions(self, displacements: Any) -> np.ndarray:
        q = check_displacements(self.arm, displacements)
        warm = self._warm
        initial = None
        if warm is not None and warm.get("q") is not None and warm["q"].shape == q.shape \
                and np.array_equal(warm["q"], q):
            initial = warm["t"]
        t = solve_tensions(self.arm, q, initial=initial)
        if warm is not None:
            warm.update(q=q.copy(), t=t)
        return t

    def tip_pose(self, displacements: Any) -> kin.Pose:
        return kin.forward_kinematics(self._mechanics, self.tensions(displacements))

    def backbone(self, displacements: Any, stations_per_section: int = 20,
                 stations: np.ndarray | None = None) -> kin.Backbone:
        return kin.backbone(self._mechanics, self.tensions(displacements),
                            stations_per_section=stations_per_section, stations=stations)

    def markers(self, displacements: Any, marker_stations: np.ndarray) -> np.ndarray:
        t = self.tensions(displacements)
        return marker_positions_from_backbone(
            lambda tt, stations: kin.backbone(self._mechanics, tt, stations=stations), t,
            marker_stations, self.arm)

    def jacobian(self, displacements: Any, orientation: bool = False) -> np.ndarray:
        """Exact tip Jacobian (3|6, 3n) or (M, 3|6, 3n) with respect to displacements:
        the tension Jacobian times ``dt/dq``."""
        single = np.ndim(displacements) == 1
        t = self.tensions(displacements)
        Jt = kin.jacobian(self._mechanics, t, orientation=orientation)
        J = Jt.reshape(t.shape[0], -1, self.arm.n_tendons) @ tension_sensitivity(self.arm, t)
        return J[0] if single else J
