"""Static Cosserat rod of the multi-section tendon arm (after Rucker & Webster
2011, "Statics and dynamics of continuum robots with general tendon routing and
external loading", IEEE T-RO 27(6)), integrated on SE(3).

Formulation.  Arc length ``s`` is the *undeformed* length from the base.  The
backbone has frame ``R`` and position ``p`` with ``R' = R û`` and ``p' = R v``
(body strains ``u``, ``v``; the straight arm's tangent is ``-z`` in the body, so
``v* = (0, 0, -1)``).  Instead of Rucker & Webster's explicit strain ODE we cut
the *whole* arm (backbone plus tendons) at ``s``: tendon tension and
tendon-spacer contact (and friction) are then internal, so the total wrench the
distal part exerts on the proximal part obeys the plain cantilever equations
(R&W eqs. (5)-(6) with only the external loads):

    N' = -f_e                    N(L) = tip force
    M' = -p' x N - l_e           M(L) = tip moment

``N(s)`` is therefore known in closed form (tip force plus the weight distal of
``s``); ``M`` is integrated.  At every point the backbone's own wrench is the total
minus what the tendons carry across the cut, tendon ``i`` pulling with
``tau_i t_i`` at ``p + R r_i`` (R&W eq. (9)):

    n = N - sum tau_i t_i,      m = M - sum (R r_i) x tau_i t_i,
    t_i = q_i / |q_i|,          q_i = v + u x r_i + r_i'   (body),

and the constitutive laws give the strains: ``v = v* + n_b / (GA, GA, EA)`` and
``u = c (m_b / (EI, EI, GJ))`` with ``c = |v|`` for the ``compressed`` moment law
(moment proportional to the curvature per *deformed* length, which the paper's
``consistent`` variant assumes) or ``c = 1`` for the textbook law.  That local
system is solved by fixed-point passes (it is only weakly coupled, through the
shear and the helix terms).  With straight routing and no external forces
``N = M = 0``: every section has constant strain, the tendon loads are pure
couples, and the rod is exactly the ``consistent`` constant-curvature model.

Integration is Runge-Kutta-Munthe-Kaas of order 4 on SE(3) x R^k (fixed step,
vectorised over a batch of problems); it is exact whenever the strain is
constant along a step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model.params import TENDONS_PER_SECTION, ArmParams
from .params import DEFAULT_TORSION_RATIO, PhysicsParams

TENDON_ANGLES = np.arange(TENDONS_PER_SECTION) * (2.0 * np.pi / TENDONS_PER_SECTION)
E_TANGENT = np.array([0.0, 0.0, -1.0])  # body tangent of the straight arm
_SERIES = 1e-8  # |w|^2 below which the exp-map coefficients use their series
HELIX_SIGN = -1.0  # right-handed about the tangent (-z body): the +z angle decreases
PLANE_OFFSET_SIGN = -1.0  # physics plane_offset turns the pattern like beta: angle - offset


@dataclass(frozen=True)
class RodSetup:
    """Everything the integrator needs, precomputed from an arm and its physics."""

    n: int
    lengths: np.ndarray  # (n,) undeformed
    steps: np.ndarray  # (n,) integration steps per section
    section_start: np.ndarray  # (n,) undeformed arc at the start of each section
    ei_start: np.ndarray  # (n,)
    ei_end: np.ndarray  # (n,)
    gj_ratio: np.ndarray | None  # (n,) GJ = EI / ratio, or None for rigid torsion
    gj_fixed: np.ndarray | None  # (n,) explicit GJ
    ea: np.ndarray  # (n,)
    ga: float
    compressed: bool
    tendon_radius: np.ndarray  # (9,)
    tendon_angle0: np.ndarray  # (9,) material-frame angle at the base
    tendon_section: np.ndarray  # (9,) 0-based section where each tendon terminates
    helix_rate: np.ndarray  # (n,) rad/m
    helix_offset: np.ndarray  # (n,) accumulated helix angle at each section start
    frame_offset: np.ndarray  # (n,) cumulative joint offsets: section frame = R Rz(-offset)
    stage_s: np.ndarray  # (steps_total, 3) arc at stage points s0, s0 + h/2, s0 + h
    stage_section: np.ndarray  # (steps_total,)
    stage_force: np.ndarray  # (steps_total, 3, 3) N at the three stage points
    tip_force: np.ndarray
    tip_moment: np.ndarray
    friction: float
    torsion: bool
    passes: int  # fixed-point passes of the local strain solve
    has_external_force: bool

    @property
    def total_steps(self) -> int:
        return int(self.steps.sum())

    def external_moment_about_base(self, positions: np.ndarray) -> np.ndarray:
        """Base moment of the applied loads for shapes sampled at the stations
        (B, S, 3): what ``M(0)`` must equal at equilibrium (quadrature, Simpson on
        the step grid for the distributed weight)."""
        B = positions.shape[0]
        out = np.broadcast_to(self.tip_moment, (B, 3)) + np.cross(positions[:, -1],
                                                                  self.tip_force)
        out = out + _weight_moment(self, positions)
        return out


def _weight_moment(setup: RodSetup, positions: np.ndarray) -> np.ndarray:
    """Moment about the base of the distributed and spacer weights, for shapes
    sampled at the stations (composite Simpson per section where the step count is
    even, trapezoid otherwise).  The stage force table encodes the loads: the
    distributed load is ``-dN/ds`` within a section, point loads are jumps of N."""
    from scipy.integrate import simpson, trapezoid

    B = positions.shape[0]
    out = np.zeros((B, 3))
    k0 = 0
    for i in range(setup.n):
        k1 = k0 + int(setup.steps[i])
        h = setup.lengths[i] / setup.steps[i]
        forces = setup.stage_force[k0:k1]  # (K, 3 stage points, 3)
        f_dist = (forces[0, 0] - forces[0, 2]) / h  # constant along the section
        p_sec = positions[:, k0:k1 + 1]  # (B, K + 1, 3), start point included
        integrand = np.cross(p_sec, f_dist)
        rule = simpson if (k1 - k0) % 2 == 0 else trapezoid
        out += rule(integrand, dx=h, axis=1)
        nxt = np.empty((k1 - k0, 3))
        nxt[:-1] = setup.stage_force[k0 + 1:k1, 0]
        nxt[-1] = (setup.stage_force[k1, 0] if k1 < setup.total_steps else setup.tip_force)
        jump = forces[:, 2] - nxt  # point forces at the step ends
        out += np.einsum("bki->bi", np.cross(positions[:, k0 + 1:k1 + 1], jump[None]))
        k0 = k1
    return out


def build_setup(arm: ArmParams, physics: PhysicsParams) -> RodSetup:
    n = arm.n_sections
    if physics.n_sections != n:
        raise ValueError(f"physics block is for {physics.n_sections} sections, the arm has {n}")
    L = arm.lengths.astype(float)
    base_steps = physics.solver.steps_per_section
    counts = (physics.spacers_per_section if physics.spacers_per_section is not None
              else np.zeros(n, dtype=int))
    spacer_mass = physics.spacer_mass if physics.spacer_mass is not None else np.zeros(n)
    steps = np.array([base_steps if c <= 0 else int(c * np.ceil(base_steps / c))
                      for c in counts], dtype=int)
    start = np.concatenate([[0.0], np.cumsum(L)[:-1]])
    EI = arm.effective_bending_stiffness.astype(float)
    prof = physics.ei_profile if physics.ei_profile is not None else np.ones((n, 2))
    ea_factor = 3.0 if physics.axial_reading == "3K" else 1.0
    EA = ea_factor * arm.axial_stiffness * L
    radius = (arm.tendon_radii + (physics.tendon_radius_error
                                  if physics.tendon_radius_error is not None else 0.0))
    if np.any(radius <= 0):
        raise ValueError("tendon_radius_error makes a tendon radius <= 0")
    plane = arm.plane_offsets + (PLANE_OFFSET_SIGN * physics.plane_offset
                                 if physics.plane_offset is not None else 0.0)
    frame_offset = np.cumsum(arm.joint_offsets)
    angle0 = (TENDON_ANGLES[None, :] + plane[:, None] - frame_offset[:, None]).reshape(-1)
    tendon_section = np.repeat(np.arange(n), TENDONS_PER_SECTION)
    helix = physics.helix_rate if physics.helix_rate is not None else np.zeros(n)
    helix_offset = np.concatenate([[0.0], np.cumsum(helix * L)[:-1]])

    # the total force N(s) = tip force + gravity * (mass distal of s)
    rho = physics.linear_density if physics.linear_density is not None else np.zeros(n)
    g = physics.gravity if physics.has_gravity else np.zeros(3)
    stage_s, stage_sec, distal_mass = [], [], []
    mass_after = np.concatenate([np.cumsum((rho * L + counts * spacer_mass)[::-1])[::-1][1:],
                                 [0.0]])
    for i in range(n):
        h = L[i] / steps[i]
        for k in range(steps[i]):
            s0 = k * h
            rows = []
            for sl, include_end in ((s0, False), (s0 + 0.5 * h, False), (s0 + h, True)):
                m = mass_after[i] + rho[i] * (L[i] - sl)
                if counts[i] > 0:
                    spacing = L[i] / counts[i]
                    pos = spacing * np.arange(1, counts[i] + 1)
                    tol = 1e-9 * L[i]
                    distal = pos > sl + tol if not include_end else pos > sl - tol
                    m += spacer_mass[i] * np.count_nonzero(distal)
                rows.append(m)
            distal_mass.append(rows)
            stage_s.append([start[i] + s0, start[i] + s0 + 0.5 * h, start[i] + s0 + h])
            stage_sec.append(i)
    distal_mass = np.array(distal_mass)  # (K, 3)
    stage_force = physics.tip_force[None, None, :] + distal_mass[..., None] * g[None, None, :]

    torsion = bool(physics.torsion)
    gj_fixed = physics.torsional_stiffness if torsion else None
    gj_ratio = (np.full(n, DEFAULT_TORSION_RATIO) if torsion and gj_fixed is None else None)
    passes = 2 if (torsion or physics.has_helix) else 1
    return RodSetup(
        n=n, lengths=L, steps=steps, section_start=start,
        ei_start=EI * prof[:, 0], ei_end=EI * prof[:, 1],
        gj_ratio=gj_ratio, gj_fixed=gj_fixed, ea=EA, ga=float(physics.shear_stiffness),
        compressed=physics.moment_law == "compressed",
        tendon_radius=radius.reshape(-1), tendon_angle0=angle0, tendon_section=tendon_section,
        helix_rate=helix, helix_offset=helix_offset, frame_offset=frame_offset,
        stage_s=np.array(stage_s), stage_section=np.array(stage_sec), stage_force=stage_force,
        tip_force=physics.tip_force.astype(float), tip_moment=physics.tip_moment.astype(float),
        friction=float(physics.friction), torsion=torsion, passes=passes,
        has_external_force=physics.has_external_force,
    )


@dataclass
class RodSolution:
    """States at the stations (the base point and every step end), batch-first."""

    arc: np.ndarray  # (S,) undeformed arc
    section: np.ndarray  # (S,) 0-based section, -1 for the base point
    position: np.ndarray  # (B, S, 3)
    rotation: np.ndarray  # (B, S, 3, 3) material frames
    moment: np.ndarray  # (B, S, 3) total internal moment M
    wrap: np.ndarray  # (B, S) accumulated bending angle (capstan wrap)
    tendon_length: np.ndarray  # (B, 9)
    deformed_arc: np.ndarray  # (B, S)


def _hat_matrix(w: np.ndarray) -> np.ndarray:
    W = np.zeros((*w.shape[:-1], 3, 3))
    W[..., 0, 1] = -w[..., 2]
    W[..., 0, 2] = w[..., 1]
    W[..., 1, 0] = w[..., 2]
    W[..., 1, 2] = -w[..., 0]
    W[..., 2, 0] = -w[..., 1]
    W[..., 2, 1] = w[..., 0]
    return W


def _exp_coefficients(w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``sin x / x``, ``(1 - cos x) / x^2``, ``(x - sin x) / x^3`` of ``x = |w|``."""
    x2 = np.einsum("...i,...i->...", w, w)
    small = x2 < _SERIES
    x2s = np.where(small, 1.0, x2)
    x = np.sqrt(x2s)
    s, c = np.sin(x), np.cos(x)
    a = np.where(small, 1.0 - x2 / 6.0 + x2 * x2 / 120.0, s / x)
    b = np.where(small, 0.5 - x2 / 24.0 + x2 * x2 / 720.0, (1.0 - c) / x2s)
    cc = np.where(small, 1.0 / 6.0 - x2 / 120.0 + x2 * x2 / 5040.0, (x - s) / (x2s * x))
    return a, b, cc


def _exp_rotation(w: np.ndarray) -> np.ndarray:
    a, b, _ = _exp_coefficients(w)
    W = _hat_matrix(w)
    return np.eye(3) + a[..., None, None] * W + b[..., None, None] * (W @ W)


def _exp_translation(w: np.ndarray, nu: np.ndarray) -> np.ndarray:
    _, b, c = _exp_coefficients(w)
    wxn = np.cross(w, nu)
    return nu + b[..., None] * wxn + c[..., None] * np.cross(w, wxn)


class _Stage:
    """Tendon geometry and stiffness at one arc station (shared by the batch)."""

    __slots__ = ("active", "force", "gj", "inv_bt", "inv_se", "r", "rp", "t0")

    def __init__(self, setup: RodSetup, section: int, s: float, force: np.ndarray) -> None:
        local = s - setup.section_start[section]
        frac = local / setup.lengths[section]
        ei = setup.ei_start[section] + (setup.ei_end[section] - setup.ei_start[section]) * frac
        if setup.torsion:
            gj = (setup.gj_fixed[section] if setup.gj_fixed is not None
                  else ei / setup.gj_ratio[section])
            inv_gj = 1.0 / gj
        else:
            inv_gj = 0.0  # rigid torsion: the twist strain is zero whatever the moment
        self.inv_bt = np.array([1.0 / ei, 1.0 / ei, inv_gj])
        self.inv_se = np.array([1.0 / setup.ga, 1.0 / setup.ga, 1.0 / setup.ea[section]])
        self.active = (setup.tendon_section >= section).astype(float)
        rate = setup.helix_rate[section]
        psi = setup.tendon_angle0 + HELIX_SIGN * (setup.helix_offset[section] + rate * local)
        rad = setup.tendon_radius
        c, sn = np.cos(psi), np.sin(psi)
        zero = np.zeros_like(psi)
        self.r = np.stack([rad * c, rad * sn, zero], axis=-1)  # (9, 3)
        self.rp = HELIX_SIGN * rate * np.stack([-rad * sn, rad * c, zero], axis=-1)
        q = E_TANGENT[None, :] + self.rp
        self.t0 = q / np.linalg.norm(q, axis=-1, keepdims=True)
        self.force = force
        self.gj = inv_gj


def _strains(setup: RodSetup, st: _Stage, R: np.ndarray, M: np.ndarray, tau: np.ndarray):
    """Body strains u, v (B, 3) and tendon path rates |q_i| (B, 9) at one station."""
    NB = np.einsum("bji,j->bi", R, st.force)
    MB = np.einsum("bji,bj->bi", R, M)
    t = st.t0
    rxt = np.cross(st.r, t)
    Ft = tau @ t
    Mt = tau @ rxt
    for k in range(setup.passes):
        v = E_TANGENT + (NB - Ft) * st.inv_se
        u = (MB - Mt) * st.inv_bt
        if setup.compressed:
            u = u * np.sqrt(np.einsum("bi,bi->b", v, v))[:, None]
        if k + 1 < setup.passes or True:
            q = v[:, None, :] + np.cross(u[:, None, :], st.r[None]) + st.rp[None]
            qn = np.sqrt(np.einsum("bki,bki->bk", q, q))
            if k + 1 < setup.passes:
                t = q / qn[..., None]
                Ft = np.einsum("bk,bki->bi", tau, t)
                Mt = np.einsum("bk,bki->bi", tau, np.cross(st.r[None], t))
    return u, v, qn


def _bracket(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """se(3) commutator of twists (omega, nu) stored as (..., 6)."""
    wa, na = a[..., :3], a[..., 3:]
    wb, nb = b[..., :3], b[..., 3:]
    return np.concatenate([np.cross(wa, wb), np.cross(wa, nb) - np.cross(wb, na)], axis=-1)


def _dexpinv(theta: np.ndarray, xi: np.ndarray) -> np.ndarray:
    """Inverse of the left-trivialised exp derivative, to the order RK4 needs."""
    c1 = _bracket(theta, xi)
    return xi + 0.5 * c1 + (1.0 / 12.0) * _bracket(theta, c1)


def integrate(setup: RodSetup, tensions: np.ndarray, base_moment: np.ndarray,
              friction_direction: np.ndarray | None = None) -> RodSolution:
    """Integrate the rod from the base for a batch: tensions (B, 9) N at the base,
    base_moment (B, 3) the total internal moment M(0) (the shooting unknown)."""
    B = tensions.shape[0]
    S = 1 + setup.total_steps
    pos = np.zeros((B, S, 3))
    rot = np.empty((B, S, 3, 3))
    mom = np.empty((B, S, 3))
    wrap = np.zeros((B, S))
    darc = np.zeros((B, S))
    arc = np.concatenate([[0.0], setup.stage_s[:, 2]])
    section = np.concatenate([[-1], setup.stage_section])
    R = np.broadcast_to(np.eye(3), (B, 3, 3)).copy()
    p = np.zeros((B, 3))
    M = np.array(base_moment, dtype=float).reshape(B, 3)
    theta = np.zeros(B)
    ell = np.zeros((B, tensions.shape[1]))
    arclen = np.zeros(B)
    rot[:, 0], mom[:, 0] = R, M
    use_friction = setup.friction > 0.0
    if use_friction:
        sign = (np.ones_like(tensions) if friction_direction is None
                else -np.asarray(friction_direction, dtype=float).reshape(tensions.shape))
        # pulled in (+1): tension drops distally, exp(-mu wrap); paid out (-1): rises
        mu_sign = setup.friction * sign

    def tau_at(active: np.ndarray, th: np.ndarray) -> np.ndarray:
        t = tensions * active
        if use_friction:
            t = t * np.exp(mu_sign * th[:, None])
        return t

    k_global = 0
    for i in range(setup.n):
        h = setup.lengths[i] / setup.steps[i]
        for _ in range(int(setup.steps[i])):
            s_pts = setup.stage_s[k_global]
            F = setup.stage_force[k_global]
            st0 = _Stage(setup, i, s_pts[0], F[0])
            st1 = _Stage(setup, i, s_pts[1], F[1])
            st2 = _Stage(setup, i, s_pts[2], F[2])

            def deriv(st, Rs, Ms, ths):
                u, v, qn = _strains(setup, st, Rs, Ms, tau_at(st.active, ths))
                dM = -np.cross(np.einsum("bij,bj->bi", Rs, v), st.force)
                dth = np.sqrt(u[:, 0] ** 2 + u[:, 1] ** 2)
                dl = qn * st.active
                nv = np.sqrt(np.einsum("bi,bi->b", v, v))
                return np.concatenate([u, v], axis=-1), dM, dth, dl, nv

            xi1, dM1, dt1, dl1, nv1 = deriv(st0, R, M, theta)
            k1 = h * xi1
            th2 = 0.5 * k1
            R2 = R @ _exp_rotation(th2[:, :3])
            xi2, dM2, dt2, dl2, nv2 = deriv(st1, R2, M + 0.5 * h * dM1, theta + 0.5 * h * dt1)
            k2 = h * _dexpinv(th2, xi2)
            th3 = 0.5 * k2
            R3 = R @ _exp_rotation(th3[:, :3])
            xi3, dM3, dt3, dl3, nv3 = deriv(st1, R3, M + 0.5 * h * dM2, theta + 0.5 * h * dt2)
            k3 = h * _dexpinv(th3, xi3)
            R4 = R @ _exp_rotation(k3[:, :3])
            xi4, dM4, dt4, dl4, nv4 = deriv(st2, R4, M + h * dM3, theta + h * dt3)
            k4 = h * _dexpinv(k3, xi4)
            big = (k1 + 2.0 * k2 + 2.0 * k3 + k4) / 6.0
            p = p + np.einsum("bij,bj->bi", R, _exp_translation(big[:, :3], big[:, 3:]))
            R = R @ _exp_rotation(big[:, :3])
            M = M + h / 6.0 * (dM1 + 2.0 * dM2 + 2.0 * dM3 + dM4)
            theta = theta + h / 6.0 * (dt1 + 2.0 * dt2 + 2.0 * dt3 + dt4)
            ell = ell + h / 6.0 * (dl1 + 2.0 * dl2 + 2.0 * dl3 + dl4)
            arclen = arclen + h / 6.0 * (nv1 + 2.0 * nv2 + 2.0 * nv3 + nv4)
            k_global += 1
            pos[:, k_global], rot[:, k_global], mom[:, k_global] = p, R, M
            wrap[:, k_global], darc[:, k_global] = theta, arclen
    return RodSolution(arc=arc, section=section, position=pos, rotation=rot, moment=mom,
                       wrap=wrap, tendon_length=ell, deformed_arc=darc)
