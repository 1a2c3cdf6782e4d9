"""Static Cosserat rod of the multi-section tendon arm (after Rucker & Webster
2011, "Statics and dynamics of continuum robots with general tendon routing and
external loading", IEEE T-RO 27(6)), integrated with a Lie-group method.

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
``u = u* + c (m_b / (EI, EI, GJ))`` with ``c = |v|`` for the ``compressed`` moment law
(moment proportional to the curvature per *deformed* length, which the paper's
``consistent`` variant assumes) or ``c = 1`` for the textbook law, and ``u*`` the
precurvature of a pre-bent backbone per *undeformed* length (the rest bend: an axial
squeeze leaves a pre-bent section's bending angle as it is, only moments change it;
the augmented model adds the same ``du L kappa_0`` to every sub-arc).  That local
system is solved by fixed-point passes (it is only weakly coupled, through the
shear and the helix terms).  With straight routing and no external forces
``N = M = 0``: every section has constant strain, the tendon loads are pure
couples, and the rod is exactly the ``consistent`` constant-curvature model.

Integration is Runge-Kutta-Munthe-Kaas of order 4 on SO(3) x R^k (Rodrigues'
exponential with the dexp^-1 correction for the frame, classical RK4 for position,
moment and the integrated quantities), fixed step, vectorised over a batch of
problems.  Frames are exact whenever the strain is constant along a step, and
positions then carry only the RK4 quadrature error of p' = R v (about 1e-12 m).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model.params import TENDONS_PER_SECTION, ArmParams
from .params import DEFAULT_TORSION_RATIO, PhysicsParams

TENDON_ANGLES = np.arange(TENDONS_PER_SECTION) * (2.0 * np.pi / TENDONS_PER_SECTION)
E_TANGENT = np.array([0.0, 0.0, -1.0])  # body tangent of the straight arm
HELIX_SIGN = -1.0  # right-handed about the tangent (-z body): the +z angle decreases
PLANE_OFFSET_SIGN = -1.0  # physics plane_offset turns the pattern like beta: angle - offset


@dataclass(frozen=True)
class RodSetup:
    """Everything the integrator needs, precomputed from an arm and its physics."""

    n: int
    lengths: np.ndarray  # (n,) undeformed
    steps: np.ndarray  # (n,) integration steps per section
    section_start: np.ndarray  # (n,) undeformed arc at the start of each section
    ei_start: np.ndarray  # (n,) EI multiplier at the start of each section (ei_profile)
    ei_end: np.ndarray  # (n,) ... and at its end
    segment_edges: tuple[np.ndarray, ...]  # per section: cumulative segment fractions [0..1]
    segment_ei: tuple[np.ndarray, ...]  # per section: EI of each segment (the arm's B)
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
    has_helix_routing: bool
    model_arm: ArmParams  # the arm as the consistent constant-curvature model (first guesses)
    rest_curvature: np.ndarray | None = None  # (n, 3) precurvature u* in the material frame
    capture: tuple = ()  # the capture system's marker terms (Shape.markers applies them)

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


def _aligned_steps(base: int, spacers: int, edges: np.ndarray, limit: int = 20) -> int:
    """The smallest step count >= base that puts every spacer and every segment
    boundary (the paper's multi-segment sections) on a step boundary, so the
    integrator never steps across a jump in load or stiffness; ``base`` if none
    up to ``limit * base`` does."""
    for steps in range(base, limit * base + 1):
        if spacers > 0 and steps % spacers:
            continue
        marks = edges * steps
        if np.all(np.abs(marks - np.round(marks)) < 1e-9 * steps):
            return steps
    return base


def build_setup(arm: ArmParams, physics: PhysicsParams) -> RodSetup:
    n = arm.n_sections
    if physics.n_sections != n:
        raise ValueError(f"physics block is for {physics.n_sections} sections, the arm has {n}")
    terms = physics.terms  # what the effects set (model/effects/terms.py)
    L = arm.lengths.astype(float)
    base_steps = physics.solver.steps_per_section
    counts = terms.spacers_per_section
    spacer_mass = terms.spacer_mass
    edges = tuple(np.concatenate([[0.0], np.cumsum(f)]) for f in arm.segment_fractions)
    steps = np.array([_aligned_steps(base_steps, int(counts[i]), edges[i]) for i in range(n)],
                     dtype=int)
    start = np.concatenate([[0.0], np.cumsum(L)[:-1]])
    prof = physics.ei_multipliers()
    ea_factor = 3.0 if physics.axial_reading == "3K" else 1.0
    EA = ea_factor * arm.axial_stiffness * L * terms.axial_scale
    radii = arm.tendon_radii * terms.radius_scale[:, None]
    radius = (radii + (physics.tendon_radius_error
                       if physics.tendon_radius_error is not None else 0.0))
    if np.any(radius <= 0):
        raise ValueError("tendon_radius_error makes a tendon radius <= 0")
    # the arm block's plane_offset and the physics block's turn the pattern the same way
    plane = PLANE_OFFSET_SIGN * (arm.plane_offsets + terms.plane_offset)
    frame_offset = np.cumsum(arm.joint_offsets)
    angle0 = (TENDON_ANGLES[None, :] + plane[:, None] - frame_offset[:, None]).reshape(-1)
    tendon_section = np.repeat(np.arange(n), TENDONS_PER_SECTION)
    helix = terms.helix_rate
    helix_offset = np.concatenate([[0.0], np.cumsum(helix * L)[:-1]])

    # the total force N(s) = tip force + gravity * (mass distal of s)
    rho = terms.linear_density
    g = terms.gravity if terms.weight else np.zeros(3)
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
    stage_force = terms.tip_force[None, None, :] + distal_mass[..., None] * g[None, None, :]

    torsion = bool(terms.torsion)
    gj_fixed = terms.torsional_stiffness if torsion else None
    gj_ratio = (np.full(n, DEFAULT_TORSION_RATIO) if torsion and gj_fixed is None else None)
    passes = 2 if (torsion or physics.has_helix) else 1
    rest = None
    if terms.bent:
        # the rest bending vector (kx, ky) of a section's frame is the body curvature
        # (ky, -kx, 0) there (the model's arc: rotation vector (w_y, -w_x, 0)); the section
        # frame is the material frame turned by Rz(-offset), so u* = Rz(-offset) (ky, -kx)
        k = terms.rest_curvature
        c, sn = np.cos(frame_offset), np.sin(frame_offset)
        rest = np.stack([c * k[:, 1] - sn * k[:, 0], -sn * k[:, 1] - c * k[:, 0],
                         np.zeros(n)], axis=1)
    return RodSetup(
        n=n, lengths=L, steps=steps, section_start=start,
        ei_start=prof[:, 0].astype(float), ei_end=prof[:, 1].astype(float),
        segment_edges=edges,
        segment_ei=tuple(np.asarray(b, dtype=float) for b in arm.segment_stiffness),
        gj_ratio=gj_ratio, gj_fixed=gj_fixed, ea=EA, ga=float(physics.shear_stiffness),
        compressed=physics.moment_law == "compressed",
        tendon_radius=radius.reshape(-1), tendon_angle0=angle0, tendon_section=tendon_section,
        helix_rate=helix, helix_offset=helix_offset, frame_offset=frame_offset,
        stage_s=np.array(stage_s), stage_section=np.array(stage_sec), stage_force=stage_force,
        tip_force=terms.tip_force.astype(float), tip_moment=terms.tip_moment.astype(float),
        friction=float(terms.friction), torsion=torsion, passes=passes,
        has_external_force=physics.has_external_force,
        has_helix_routing=physics.has_helix,
        model_arm=arm.with_variant("consistent"),
        rest_curvature=rest, capture=tuple(terms.capture),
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
    twist: np.ndarray  # (B, S) accumulated torsion angle, integral of u_3


# Levi-Civita as a (9, 3) matrix: cross(a, b) = (a outer b).reshape(9) @ _EPS9
_EPS9 = np.zeros((9, 3))
for _i, _j, _k, _sgn in ((0, 1, 2, 1), (1, 2, 0, 1), (2, 0, 1, 1),
                         (0, 2, 1, -1), (2, 1, 0, -1), (1, 0, 2, -1)):
    _EPS9[3 * _j + _k, _i] = _sgn
# hat(w).reshape(9) = w @ _HAT9
_HAT9 = np.zeros((3, 9))
for _r, _c, _w, _sgn in ((0, 1, 2, -1), (0, 2, 1, 1), (1, 0, 2, 1), (1, 2, 0, -1),
                         (2, 0, 1, -1), (2, 1, 0, 1)):
    _HAT9[_w, 3 * _r + _c] = _sgn
_I9 = np.eye(3).reshape(9)
_ONES3 = np.ones(3)
_TINY = 1e-300  # keeps sin(x)/x finite at x = 0 without a branch (sin(tiny) = tiny)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b over the last axis (np.cross is several times slower on small arrays)."""
    outer = a[..., :, None] * b[..., None, :]
    return outer.reshape(*outer.shape[:-2], 9) @ _EPS9


def _hat(w: np.ndarray) -> np.ndarray:
    return (w @ _HAT9).reshape(*w.shape[:-1], 3, 3)


def _exp_rotation(w: np.ndarray) -> np.ndarray:
    """Rodrigues: exp(hat(w)) = cos x I + (sin x / x) W + ((1 - cos x) / x^2) w w^T.
    (1 - cos x) / x^2 loses relative accuracy for tiny x, but it multiplies w w^T,
    which is then tinier still: the rotation stays exact to rounding."""
    x2 = (w * w) @ _ONES3
    x = np.sqrt(x2) + _TINY
    c = np.cos(x)
    a = np.sin(x) / x
    b = (1.0 - c) / (x2 + _TINY)
    R9 = (w @ _HAT9) * a[:, None]
    R9 += (w[:, :, None] * (w * b[:, None])[:, None, :]).reshape(-1, 9)
    R9 += c[:, None] * _I9
    return R9.reshape(-1, 3, 3)


def _dexpinv(theta: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Inverse derivative of the left-trivialised exponential on so(3), truncated
    where RK4 needs it: u + [theta, u] / 2 + [theta, [theta, u]] / 12."""
    c1 = _cross(theta, u)
    return u + 0.5 * c1 + (1.0 / 12.0) * _cross(theta, c1)


@dataclass(frozen=True)
class _Tables:
    """Per step k and stage point j (start, middle, end) data shared by the batch."""

    force: np.ndarray  # (K, 3, 3) N
    hat_force_t: np.ndarray  # (K, 3, 3, 3) hat(N)^T: N x w = w @ hat(N)^T
    inv_bt: np.ndarray  # (K, 3, 3) 1/(EI, EI, GJ), 0 for rigid torsion
    inv_se: np.ndarray  # (n, 3) 1/(GA, GA, EA)
    active: np.ndarray  # (n, 9) tendons crossing each section
    r: np.ndarray  # (K, 3, 9, 3) tendon offsets in the body frame
    rp: np.ndarray  # (K, 3, 9, 3) their derivative (helix)
    t0: np.ndarray  # (K, 3, 9, 3) tendon directions with u = 0, v = v*
    rxt0: np.ndarray  # (K, 3, 9, 3) r x t0
    u_to_q: np.ndarray  # (K, 3, 3, 27) u -> (u x r_i) for the nine tendons, flattened
    wrench0: np.ndarray  # (K, 3, 9, 6) tau -> (sum tau t0, sum r x tau t0)
    wrench: np.ndarray  # (K, 3, 27, 6) (tau_i t_i) flattened -> (sum, sum r_i x)


def _tables(setup: RodSetup) -> _Tables:
    K = setup.total_steps
    sec = setup.stage_section
    s_local = setup.stage_s - setup.section_start[sec][:, None]  # (K, 3)
    frac = s_local / setup.lengths[sec][:, None]
    mult = (setup.ei_start[sec][:, None]
            + (setup.ei_end[sec] - setup.ei_start[sec])[:, None] * frac)
    base_ei = np.empty_like(frac)
    for kk in range(K):
        i = sec[kk]
        edges, ei_seg = setup.segment_edges[i], setup.segment_ei[i]
        # one-sided at a boundary: a step's start takes the segment after it, its end
        # the segment before it
        for j, nudge in ((0, 1e-9), (1, 0.0), (2, -1e-9)):
            m = int(np.searchsorted(edges, frac[kk, j] + nudge, side="right")) - 1
            base_ei[kk, j] = ei_seg[min(max(m, 0), ei_seg.size - 1)]
    ei = base_ei * mult
    if setup.torsion:
        gj = (setup.gj_fixed[sec][:, None] * np.ones_like(ei) if setup.gj_fixed is not None
              else ei / setup.gj_ratio[sec][:, None])
        inv_gj = 1.0 / gj
    else:
        inv_gj = np.zeros_like(ei)  # rigid torsion: no twist whatever the moment
    inv_bt = np.stack([1.0 / ei, 1.0 / ei, inv_gj], axis=-1)
    inv_se = np.stack([np.full(setup.n, 1.0 / setup.ga), np.full(setup.n, 1.0 / setup.ga),
                       1.0 / setup.ea], axis=-1)
    active = (setup.tendon_section[None, :] >= np.arange(setup.n)[:, None]).astype(float)
    rate = setup.helix_rate[sec][:, None]  # (K, 1)
    turn = HELIX_SIGN * (setup.helix_offset[sec][:, None] + rate * s_local)  # (K, 3)
    psi = setup.tendon_angle0[None, None, :] + turn[..., None]  # (K, 3, 9)
    rad = setup.tendon_radius
    c, sn = np.cos(psi), np.sin(psi)
    zero = np.zeros_like(psi)
    r = np.stack([rad * c, rad * sn, zero], axis=-1)
    rp = (HELIX_SIGN * rate)[..., None, None] * np.stack([-rad * sn, rad * c, zero], axis=-1)
    q = E_TANGENT + rp
    t0 = q / np.linalg.norm(q, axis=-1, keepdims=True)
    rxt0 = _cross(r, t0)
    # u x r_i = -hat(r_i) u  ->  row-vector form u @ (-hat(r_i))^T
    u_to_q = np.transpose(-_hat(r), (0, 1, 4, 2, 3)).reshape(K, 3, 3, 3 * r.shape[2])
    force = setup.stage_force
    hat_force_t = np.swapaxes(_hat(force), -1, -2)
    nt = r.shape[2]
    wrench0 = np.concatenate([t0, rxt0], axis=-1)
    # row 3 i + a of (tau_i t_i): force part identity, moment part hat(r_i)[:, a]
    wrench = np.zeros((K, 3, nt, 3, 6))
    wrench[..., :3] = np.eye(3)
    wrench[..., 3:] = np.swapaxes(_hat(r), -1, -2)
    return _Tables(force=force, hat_force_t=hat_force_t, inv_bt=inv_bt, inv_se=inv_se,
                   active=active, r=r, rp=rp, t0=t0, rxt0=rxt0, u_to_q=u_to_q,
                   wrench0=wrench0, wrench=wrench.reshape(K, 3, 3 * nt, 6))


_TABLE_CACHE: dict[int, tuple[RodSetup, _Tables]] = {}


def _cached_tables(setup: RodSetup) -> _Tables:
    hit = _TABLE_CACHE.get(id(setup))
    if hit is not None and hit[0] is setup:
        return hit[1]
    tables = _tables(setup)
    if len(_TABLE_CACHE) > 32:
        _TABLE_CACHE.clear()
    _TABLE_CACHE[id(setup)] = (setup, tables)
    return tables


# vector state layout: p (3), M (3), wrap (1), integral of u (3), integral of v (3), [l (9)]
_P, _M, _W, _IU, _IV, _L = slice(0, 3), slice(3, 6), 6, slice(7, 10), slice(10, 13), 13


@dataclass(frozen=True)
class _SectionContext:
    tb: _Tables
    tau_sec: np.ndarray
    Ft: np.ndarray | None
    Mt: np.ndarray | None
    inv_se: np.ndarray
    active: np.ndarray
    force: np.ndarray
    hat_force_t: np.ndarray
    simple: bool
    use_friction: bool
    mu_sign: np.ndarray | None
    compressed: bool
    two_pass: bool
    full_lengths: bool
    nt: int
    zero_column: np.ndarray
    rest: np.ndarray | None = None  # (3,) precurvature of the section, material frame


def _derivative(c: _SectionContext, j: int, Rs: np.ndarray, ys_: np.ndarray,
                kk: int) -> tuple[np.ndarray, np.ndarray]:
    """Body curvature u (B, 3) and the vector-state derivative at stage point j of step kk."""
    tb, inv_se, nt = c.tb, c.inv_se, c.nt
    Ms = ys_[:, _M]
    if c.simple:
        tau, Ft, Mt = c.tau_sec, c.Ft, c.Mt
    else:
        tau = (c.tau_sec * np.exp(c.mu_sign * ys_[:, _W, None]) if c.use_friction
               else c.tau_sec)
        FM = tau @ tb.wrench0[kk, j]
        Ft, Mt = FM[:, :3], FM[:, 3:]
    NB = c.force[kk, j] @ Rs
    MB = (Ms[:, None, :] @ Rs)[:, 0]
    v = E_TANGENT + (NB - Ft) * inv_se
    u = (MB - Mt) * tb.inv_bt[kk, j]
    if c.compressed:
        u = u * np.sqrt((v * v) @ _ONES3)[:, None]
    if c.rest is not None:
        u = u + c.rest
    if c.two_pass or c.full_lengths:
        q = (v[:, None, :] + (u @ tb.u_to_q[kk, j]).reshape(-1, nt, 3)
             + tb.rp[kk, j])
        qn = np.sqrt(np.einsum("bki,bki->bk", q, q))
        if c.two_pass:
            pull = (tau / qn)[:, :, None] * q  # tau_i t_i
            FM = pull.reshape(pull.shape[0], -1) @ tb.wrench[kk, j]
            Ft, Mt = FM[:, :3], FM[:, 3:]
            v = E_TANGENT + (NB - Ft) * inv_se
            u = (MB - Mt) * tb.inv_bt[kk, j]
            if c.compressed:
                u = u * np.sqrt(np.einsum("bi,bi->b", v, v))[:, None]
            if c.rest is not None:
                u = u + c.rest
            q = (v[:, None, :] + (u @ tb.u_to_q[kk, j]).reshape(-1, nt, 3)
                 + tb.rp[kk, j])
            qn = np.sqrt(np.einsum("bki,bki->bk", q, q))
    Rv = (Rs @ v[:, :, None])[:, :, 0]
    dM = Rv @ c.hat_force_t[kk, j]  # -p' x N = N x p'
    # the wrap angle (capstan) only matters with friction; it stays 0 otherwise
    wrap = (np.sqrt(u[:, 0] ** 2 + u[:, 1] ** 2)[:, None] if c.use_friction
            else c.zero_column)
    parts = [Rv, dM, wrap, u, v]
    if c.full_lengths:
        parts.append(qn * c.active)
    dy = np.concatenate(parts, axis=1)
    return u, dy


def integrate(setup: RodSetup, tensions: np.ndarray, base_moment: np.ndarray,
              friction_direction: np.ndarray | None = None,
              load_scale: float = 1.0) -> RodSolution:
    """Integrate the rod from the base for a batch: tensions (B, 9) N at the base,
    base_moment (B, 3) the total internal moment M(0) (the shooting unknown).
    ``load_scale`` multiplies the external forces (continuation)."""
    tb = _cached_tables(setup)
    B, nt = tensions.shape
    S = 1 + setup.total_steps
    full_lengths = setup.passes > 1  # tendon paths leave the body's z direction
    width = 13 + (nt if full_lengths else 0)
    ys = np.zeros((B, S, width))
    rot = np.empty((B, S, 3, 3))
    R = np.broadcast_to(np.eye(3), (B, 3, 3)).copy()
    y = np.zeros((B, width))
    y[:, _M] = base_moment
    rot[:, 0] = R
    ys[:, 0] = y
    use_friction = setup.friction > 0.0
    mu_sign = None
    if use_friction:
        # pulled in (+1): the tension drops distally, exp(-mu wrap); paid out: it rises
        direction = (np.ones_like(tensions) if friction_direction is None
                     else np.asarray(friction_direction, dtype=float).reshape(tensions.shape))
        mu_sign = -setup.friction * direction
    simple = not use_friction and not setup.has_helix_routing
    force_all = tb.force * load_scale
    hat_all = tb.hat_force_t * load_scale
    compressed = setup.compressed
    two_pass = setup.passes > 1

    k = 0
    for i in range(setup.n):
        h = setup.lengths[i] / setup.steps[i]
        inv_se = tb.inv_se[i]
        tau_sec = tensions * tb.active[i]
        Ft_c = Mt_c = None
        if simple:  # straight routing, no friction: tendon loads constant in the section
            Ft_c = tau_sec @ tb.t0[k, 0]
            Mt_c = tau_sec @ tb.rxt0[k, 0]

        ctx = _SectionContext(tb=tb, tau_sec=tau_sec, Ft=Ft_c, Mt=Mt_c, inv_se=inv_se,
                              active=tb.active[i], force=force_all, hat_force_t=hat_all,
                              simple=simple, use_friction=use_friction,
                              mu_sign=mu_sign if use_friction else None,
                              compressed=compressed, two_pass=two_pass,
                              full_lengths=full_lengths, nt=nt,
                              zero_column=np.zeros((B, 1)),
                              rest=None if setup.rest_curvature is None
                              else setup.rest_curvature[i])

        def deriv(j: int, Rs: np.ndarray, ys_: np.ndarray, kk: int,
                  ctx: _SectionContext = ctx) -> tuple[np.ndarray, np.ndarray]:
            return _derivative(ctx, j, Rs, ys_, kk)

        for _ in range(int(setup.steps[i])):
            u1, d1 = deriv(0, R, y, k)
            k1 = h * u1
            w2 = 0.5 * k1
            u2, d2 = deriv(1, R @ _exp_rotation(w2), y + (0.5 * h) * d1, k)
            k2 = h * _dexpinv(w2, u2)
            w3 = 0.5 * k2
            u3, d3 = deriv(1, R @ _exp_rotation(w3), y + (0.5 * h) * d2, k)
            k3 = h * _dexpinv(w3, u3)
            u4, d4 = deriv(2, R @ _exp_rotation(k3), y + h * d3, k)
            k4 = h * _dexpinv(k3, u4)
            R = R @ _exp_rotation((k1 + 2.0 * (k2 + k3) + k4) * (1.0 / 6.0))
            y = y + (h / 6.0) * (d1 + 2.0 * (d2 + d3) + d4)
            k += 1
            rot[:, k] = R
            ys[:, k] = y
    arc = np.concatenate([[0.0], setup.stage_s[:, 2]])
    section = np.concatenate([[-1], setup.stage_section])
    ends = np.cumsum(setup.steps)
    if full_lengths:
        lengths = np.stack([ys[:, ends[setup.tendon_section[m]], _L + m] for m in range(nt)],
                           axis=1)
    else:
        # |q_i| = -(v3 + u1 r_i2 - u2 r_i1) to O(shear^2): integrate once, read per tendon
        end_state = ys[:, ends[setup.tendon_section]]  # (B, 9, width)
        r = tb.r[0, 0]  # body offsets, constant without a helix
        lengths = (-end_state[..., 12] - end_state[..., 7] * r[:, 1]
                   + end_state[..., 8] * r[:, 0])
    darc = -ys[:, :, 12]
    return RodSolution(arc=arc, section=section, position=ys[:, :, _P].copy(), rotation=rot,
                       moment=ys[:, :, _M].copy(), wrap=ys[:, :, _W].copy(),
                       tendon_length=lengths, deformed_arc=darc, twist=ys[:, :, 9].copy())
