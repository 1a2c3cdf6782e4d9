"""The paper's model plus the physics it leaves out: the ``effects:`` block.

:class:`AugmentedModel` evaluates the force-based model of eqs. (5)-(16) with
any of the mismatch doctor's effects switched on (see ``docs/doctor.md``).  It
keeps the model's structure, so it stays fast enough to be fitted:

* each section is cut into short constant-curvature sub-arcs; a sub-arc's
  curvature is ``m / EI`` with ``m`` the bending moment at its midpoint (the
  ``consistent`` reading of eqs. (9)-(15): tendon moments ``r t`` summed over
  every tendon crossing the section, eqs. (13)-(14) rotating distal ones by
  ``beta``) plus the moment of every distal external load (self-weight, spacer
  masses, a tip wrench).  Loads depend on the shape, so the shape is iterated
  to a fixed point (a contraction for loads below buckling);
* ``stiffness``/``nonconstant_curvature`` change ``EI`` (scale, linear taper);
  ``routing_radius`` scales ``r``; ``axial_compliance`` scales ``K`` in eq. (6);
  ``plane_offset`` rotates a section's whole tendon pattern; ``torsion`` winds
  the pattern as a helix and twists the frames by ``m_z / GJ``; ``coupling``
  blends the ``paper`` and ``consistent`` distal terms continuously;
* sensor and history effects act on the tensions before the mechanics:
  ``load_cell_bias``/``load_cell_gain`` invert ``reported = gain * true + bias``,
  ``backlash`` is a play operator (dead band) on each tension, ``friction`` a
  capstan factor ``exp(-sigma mu Theta)`` per tendon and section with ``Theta``
  the wrap angle from the base and ``sigma = +1`` while the tendon is being
  pulled in, ``-1`` while it is paid out (held through pauses).

With every effect off the result equals the constant-curvature model
(``kinematics.backbone``) to rounding.  Batches are read as one time-ordered
sequence (history effects need the order); single tension sets, as the fk
node sends them, continue the history kept in the object.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import kinematics as kin
from .effect_specs import (
    EFFECT_NAMES,
    SPECS,
    STANDARD_GRAVITY,
    TORSION_RATIO,
    EffectSpec,
    Key,
    as_vector,
)
from .friction import PullDirection, StickSlipState, pull_direction
from .measurement import measured_markers, parse_measurement
from .params import TENDONS_PER_SECTION, ArmParams, ArmParamsError

__all__ = ["DEFAULT_TORSION_RATIO", "EFFECT_NAMES", "STANDARD_GRAVITY", "AugmentedModel",
           "EffectValues", "parse_effects", "play_operator", "pull_direction"]

NUMERICS_KEY = "numerics"
# GJ = EI / TORSION_RATIO (nu = 0.3) when no torsional stiffness is given (the
# convention of the reference Cosserat solutions and of the physics: block)
DEFAULT_TORSION_RATIO = 1.0 / TORSION_RATIO  # multiplies EI
LOAD_TOLERANCE = 1e-10  # m, fixed-point change at which the load iteration stops
_NUMERICS = EffectSpec("numerics", (Key("sub_arcs", 1, "1", "sub-arcs per section"),
                                    Key("iterations", 1, "1", "fixed-point iterations")),
                       lambda get, body, n, where: {}, simulated=False)


@dataclass(frozen=True)
class EffectValues:
    """Numeric form of an ``effects:`` block; the defaults switch every effect off."""

    n: int
    gravity: np.ndarray = None  # (3,) m/s^2
    linear_density: np.ndarray = None  # (n,) kg/m
    spacer_mass: np.ndarray = None  # (n,) kg
    spacers_per_section: np.ndarray = None  # (n,) int
    tip_force: np.ndarray = None  # (3,) N, base frame
    tip_moment: np.ndarray = None  # (3,) N m, base frame
    friction: float = 0.0
    friction_direction: str = "tension"  # 'tension' (rises = pulled in) or 'length'
    friction_dead_band: float = 0.0  # N (or m with 'length'): a smaller change is no reversal
    helix_rate: np.ndarray = None  # (n,) rad/m
    torsional_stiffness: np.ndarray | None = None  # (n,) GJ N m^2; None -> EI / 1.3
    plane_offset: np.ndarray = None  # (n,) rad
    ei_gradient: np.ndarray = None  # (n,): EI(u) = B (1 + g (1/2 - u))
    stiffness_scale: np.ndarray = None  # (n,)
    bias: np.ndarray = None  # (3n,) N
    gain: np.ndarray = None  # (3n,)
    radius_scale: np.ndarray = None  # (n,)
    coupling: float | None = None  # 0 paper, 1 consistent; None: the arm's variant
    axial_scale: np.ndarray = None  # (n,) multiplies K
    backlash: np.ndarray = None  # (3n,) N
    sub_arcs: int | None = None  # None: 8 with loads or friction (iterated), else 16
    iterations: int = 40
    active: frozenset = field(default_factory=frozenset)

    def __post_init__(self) -> None:
        n, nt = self.n, TENDONS_PER_SECTION * self.n
        defaults = {
            "gravity": np.zeros(3), "linear_density": np.zeros(n), "spacer_mass": np.zeros(n),
            "spacers_per_section": np.zeros(n, dtype=int), "tip_force": np.zeros(3),
            "tip_moment": np.zeros(3), "helix_rate": np.zeros(n), "plane_offset": np.zeros(n),
            "ei_gradient": np.zeros(n), "stiffness_scale": np.ones(n), "bias": np.zeros(nt),
            "gain": np.ones(nt), "radius_scale": np.ones(n), "axial_scale": np.ones(n),
            "backlash": np.zeros(nt),
        }
        for key, value in defaults.items():
            if getattr(self, key) is None:
                object.__setattr__(self, key, value)

    @property
    def loads(self) -> bool:
        weight = bool(np.any(self.gravity != 0) and (np.any(self.linear_density > 0)
                                                     or np.any(self.spacer_mass > 0)))
        return weight or bool(np.any(self.tip_force != 0) or np.any(self.tip_moment != 0))

    @property
    def distributed(self) -> bool:
        """True when curvature varies along a section (sub-arcs are needed)."""
        return bool(self.loads or np.any(self.helix_rate != 0) or np.any(self.ei_gradient != 0)
                    or self.friction > 0)


def parse_effects(block: Mapping[str, Any], n_sections: int,
                  source: str = "<effects>") -> EffectValues:
    """Validate an ``effects:`` block and return its numbers.  Errors name the key.
    Every effect is parsed by its one specification (:mod:`.effect_specs`), the same
    parser the simulator's ``physics:`` block uses."""
    if not isinstance(block, Mapping):
        raise ArmParamsError(f"{source}: effects: must be a mapping, got {block!r}")
    values: dict[str, Any] = {}
    for name, body in block.items():
        where = f"{source}: effects.{name}"
        if name == NUMERICS_KEY:
            _NUMERICS.parse(body, n_sections, where)
            body = body or {}
            values["sub_arcs"] = int(as_vector(body["sub_arcs"], 1, f"{where}.sub_arcs",
                                               positive=True)[0]) if "sub_arcs" in body else None
            values["iterations"] = int(as_vector(body.get("iterations", 40), 1,
                                                 f"{where}.iterations", positive=True)[0])
            continue
        if name not in SPECS:
            raise ArmParamsError(f"{where}: unknown effect (known: {', '.join(EFFECT_NAMES)})")
        values.update({_FIELD[name].get(k, k): v
                       for k, v in SPECS[name].parse(body, n_sections, where).items()})
    active = frozenset(k for k in block if k != NUMERICS_KEY)
    return EffectValues(n=n_sections, active=active, **values)


# spec key -> EffectValues field, where the field name differs from the key
_FIELD: dict[str, dict[str, str]] = {
    "gravity": {"vector": "gravity"},
    "tip_load": {"force": "tip_force", "moment": "tip_moment"},
    "friction": {"coefficient": "friction", "direction": "friction_direction",
                 "dead_band": "friction_dead_band"},
    "plane_offset": {"offset": "plane_offset"},
    "stiffness": {"scale": "stiffness_scale"},
    "routing_radius": {"scale": "radius_scale"},
    "coupling": {"exponent": "coupling"},
    "axial_compliance": {"scale": "axial_scale"},
    "backlash": {"width": "backlash"},
    "torsion": {}, "nonconstant_curvature": {}, "load_cell_bias": {}, "load_cell_gain": {},
}


def _helix_phase(turn: np.ndarray, sec_of: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Angle the tendon pattern has wound through, from the arm's base to material
    fraction ``u`` of the sub-arc's section: right-handed about the backbone
    tangent, which points along -z of the body frame, hence the minus sign."""
    before = np.concatenate([[0.0], np.cumsum(turn)[:-1]])
    return -(before[sec_of] + turn[sec_of] * u)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a x b`` over the last axis (broadcast), without np.cross's axis handling."""
    ax, ay, az = a[..., 0], a[..., 1], a[..., 2]
    bx, by, bz = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx], axis=-1)


def _rz(angle: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    out = np.zeros((*np.shape(angle), 3, 3))
    out[..., 0, 0], out[..., 0, 1], out[..., 1, 0], out[..., 1, 1] = c, -s, s, c
    out[..., 2, 2] = 1.0
    return out


def play_operator(x: np.ndarray, width: np.ndarray) -> np.ndarray:
    """Backlash: the output follows the input only once it leaves a dead band of
    ``width`` centred on the output; it starts at the first input."""
    half = 0.5 * np.asarray(width, dtype=float)
    out = np.empty_like(x)
    y = x[0].copy()
    for k in range(x.shape[0]):
        y = np.clip(y, x[k] - half, x[k] + half)
        out[k] = y
    return out


@dataclass
class _History:
    """What history effects remember between streamed (single-sample) calls."""

    backlash_state: np.ndarray | None = None
    pull: PullDirection | None = None
    stick: StickSlipState | None = None


class AugmentedModel:
    """The constant-curvature model with the arm file's ``effects:`` applied.

    Same methods as :class:`tendon_arm_ros.model.base.ConstantCurvatureModel`
    (``tip_pose``, ``backbone``, ``markers``), so the fk node can run it.
    """

    def __init__(self, arm: ArmParams, effects: Mapping[str, Any] | None = None,
                 warm_start: dict | None = None,
                 load_tolerance: float = LOAD_TOLERANCE) -> None:
        """``warm_start``: a dict the model reads and updates with its last fixed point
        (loads, friction), so that fitting, which evaluates nearby parameters over and
        over, converges in a few iterations; results agree to ``LOAD_TOLERANCE``."""
        block = arm.effects if effects is None else effects
        self.values = parse_effects(block, arm.n_sections, arm.source)
        self.arm = arm if effects is None else arm.replace(effects=dict(effects))
        self._history = _History()
        self._streaming = False
        self._warm = warm_start
        # m: the fixed point stops once no station moves by more (a planner that needs
        # 0.2 mm may stop at 0.1 um instead of the default 1e-10 m)
        self.load_tolerance = float(load_tolerance)
        # a tendon whose corrected reading is below zero is slack (False: the smooth,
        # unclipped model, for the doctor's interval of a load-cell bias, see there)
        self.clip_slack = True
        self.unsolved_: list[tuple[int, str]] = []  # displacement samples (D1) left unsolved

    # ----------------------------------------------------------------- tensions
    def true_tensions(self, reported: np.ndarray) -> np.ndarray:
        """Load cells and backlash: what the arm feels, from what was reported (T, 9)."""
        v = self.values
        t = (reported - v.bias) / v.gain
        if np.any(v.backlash > 0):
            t = play_operator(t, v.backlash)
        return np.maximum(t, 0.0)

    # ----------------------------------------------------------------- public API
    def tip_pose(self, tensions: np.ndarray) -> kin.Pose:
        bb = self.backbone(tensions, stations=[1.0])
        return kin.Pose(position=bb.position[:, -1], rotation=bb.rotation[:, -1])

    def backbone(self, tensions: np.ndarray, stations_per_section: int = 20,
                 stations: np.ndarray | list[float] | None = None) -> kin.Backbone:
        fr = kin.station_fractions(stations_per_section, stations)
        n = self.arm.n_sections
        t = self._prepare(tensions)
        pos, rot, arc = self._shape(t, [fr] * n)
        section = np.concatenate([[-1], np.repeat(np.arange(n), fr.size)])
        fraction = np.concatenate([[0.0], np.tile(fr, n)])
        return kin.Backbone(position=pos, rotation=rot, section=section, fraction=fraction,
                            arc=arc)

    def markers(self, tensions: np.ndarray, marker_stations: np.ndarray) -> np.ndarray:
        ms = np.asarray(marker_stations, dtype=float).reshape(-1, 2)
        n = self.arm.n_sections
        per_section = [np.unique(ms[ms[:, 0] == k + 1, 1]) for k in range(n)]
        if np.any((ms[:, 0] < 1) | (ms[:, 0] > n)) or np.any((ms[:, 1] <= 0) | (ms[:, 1] > 1)):
            raise ValueError(f"marker stations must be (section 1..{n}, fraction in (0, 1])")
        t = self._prepare(tensions)
        pos, rot, _arc = self._shape(t, per_section)
        offsets = np.cumsum([1] + [len(p) for p in per_section])
        idx = [offsets[int(sec) - 1] + int(np.searchsorted(per_section[int(sec) - 1], f))
               for sec, f in ms]
        if not self.arm.measurement:
            return pos[:, idx]
        return measured_markers(parse_measurement(self.arm.measurement, self.arm.source),
                                pos[:, idx], rot[:, idx], ms, n)

    def reset_history(self) -> None:
        self._history = _History()

    # ----------------------------------------------------------------- internals
    def _prepare(self, tensions: np.ndarray) -> np.ndarray:
        if self.arm.displacement_driven:
            self._streaming = np.ndim(tensions) == 1
            return self._displacement_tensions(tensions)
        # reported tensions: a biased load cell may read below zero
        t = kin.check_tensions(self.arm, tensions, allow_negative=True).reshape(
            -1, self.arm.n_tendons)
        v = self.values
        streaming = np.ndim(tensions) == 1
        self._streaming = streaming
        t = (t - v.bias) / v.gain
        if np.any(v.backlash > 0):
            if streaming and self._history.backlash_state is not None:
                t = play_operator(np.vstack([self._history.backlash_state, t]), v.backlash)[1:]
            else:
                t = play_operator(t, v.backlash)
            if streaming:
                self._history.backlash_state = t[-1].copy()
        return np.maximum(t, 0.0) if self.clip_slack else t

    def _displacement_tensions(self, displacements: np.ndarray) -> np.ndarray:
        """Tensions for a displacement-driven arm (``model/displacement.py``, (D1)),
        with the path lengths of this model's own shape (loads, friction, ... included):
        Newton from the constant-curvature solution, with the constant-curvature
        Jacobian of the path lengths as the (quasi-Newton) matrix.  Never raises on a
        sample (``solve_d1``): one it cannot solve keeps its best iterate and is listed
        in ``unsolved_`` as (row, reason)."""
        from .displacement import (
            QuadraticPaths,
            actuation_of,
            check_displacements,
            solve_d1,
        )

        def solved(sol) -> np.ndarray:
            self.unsolved_ = sol.failures()
            return sol.tensions

        q = check_displacements(self.arm, displacements)
        arm = self._effective_arm()
        v = self.values
        if np.any(v.backlash > 0):
            # the dead band in tension (N) is, behind a series spring k, a play of width
            # band / k on the servo's displacement: the arm does not follow a reversal
            # until the servo has moved the spring through the band
            width = v.backlash / actuation_of(arm).series_stiffness
            h = self._history
            if self._streaming and h.backlash_state is not None:
                q = play_operator(np.vstack([h.backlash_state, q]), width)[1:]
            else:
                q = play_operator(q, width)
            if self._streaming:
                h.backlash_state = q[-1].copy()
        warm = self._warm
        start = None
        if warm is not None and warm.get("q") is not None and warm["q"].shape == q.shape \
                and np.array_equal(warm["q"], q):
            start = warm["t"]
        if not self.values.active - {"load_cell_bias", "load_cell_gain", "backlash"}:
            # no effect changes the mechanics (load-cell effects do not apply to servos)
            t = solved(solve_d1(arm, q, initial=start))
        else:
            # the constant-curvature arm nearest to this model, for the Newton matrix
            cc = arm.replace(variant="consistent",
                             plane_offsets=arm.plane_offsets + self.values.plane_offset)
            t = solved(solve_d1(cc, q)) if start is None else start
            paths = QuadraticPaths(cc)
            ends = [np.array([1.0])] * arm.n_sections
            streaming = self._streaming

            def lengths(tt: np.ndarray) -> np.ndarray:
                # trial shapes must not advance the friction history of a stream
                self._want_lengths, self._streaming = True, False
                try:
                    self._shape(tt, ends)
                finally:
                    self._want_lengths, self._streaming = False, streaming
                return self._lengths_out

            # tight: fits difference this model numerically, and a loose solve would
            # turn their derivatives into noise
            t = solved(solve_d1(arm, q, lengths=lengths, length_jacobian=paths.jacobian,
                                initial=t, tolerance=1e-9, max_iterations=60))
        if warm is not None:
            warm.update(q=q.copy(), t=t)
        return t

    def _effective_arm(self) -> ArmParams:
        v = self.values
        return self.arm.replace(
            bending_stiffness=self.arm.bending_stiffness * v.stiffness_scale,
            segment_stiffness=tuple(b * s for b, s in zip(self.arm.segment_stiffness,
                                                          v.stiffness_scale, strict=True)),
            tendon_radii=self.arm.tendon_radii * v.radius_scale[:, None],
            axial_stiffness=self.arm.axial_stiffness * v.axial_scale,
        )

    def _pull_directions(self, arm: ArmParams, t: np.ndarray, streaming: bool) -> np.ndarray:
        """(T, 9) friction states from the history.  ``direction: tension``: a tendon
        sticks before it slides (:class:`StickSlipState`; +1 sliding in while its tension
        rises, -1 out while it falls, in between for the first ``2 mu Theta T`` after a
        reversal), ``Theta`` its wrap in the constant-curvature shape of ``t``;
        ``direction: length``: +1 / -1 as its path shortens / lengthens (a
        displacement-driven arm's tension is not known)."""
        h = self._history
        v = self.values
        if v.friction_direction == "length":
            signal = -kin.tendon_lengths(arm, t, variant="consistent")  # shortening = rising
            pull = h.pull if streaming and h.pull is not None else \
                PullDirection(v.friction_dead_band)
            sigma = pull.update(signal)
            if streaming:
                h.pull = pull
            return sigma
        owner = np.repeat(np.arange(arm.n_sections), TENDONS_PER_SECTION)
        # the bending angle per section (eqs. (5)-(15)); unchecked: the doctor's smooth
        # problem passes corrected readings below zero
        t3 = t.reshape(t.shape[0], arm.n_sections, TENDONS_PER_SECTION)
        b = kin.bending_vectors(arm, t3, kin.arc_lengths(arm, t3))
        bend = np.hypot(b[..., 0], b[..., 1]) / arm.effective_bending_stiffness  # (T, n)
        wraps = np.cumsum(bend, axis=1)[:, owner]
        stick = h.stick if streaming and h.stick is not None else \
            StickSlipState(v.friction, v.friction_dead_band)
        sigma = stick.update(t, wraps)
        if streaming:
            h.stick = stick
        return sigma

    def _shape(self, t: np.ndarray, fractions: list[np.ndarray]):
        """Positions, rotations (T, S, ...) and arc length at the requested stations."""
        v = self.values
        arm = self._effective_arm()
        n, T = arm.n_sections, t.shape[0]
        t3 = t.reshape(T, n, TENDONS_PER_SECTION)
        s = kin.arc_lengths(arm, t3)  # eq. (6) with 3K, (T, n)
        streaming = self._streaming
        # per-section tension of every tendon (T, k, 9): zero where it does not cross
        owner = np.repeat(np.arange(n), TENDONS_PER_SECTION)
        crosses = (np.arange(n)[:, None] <= owner[None, :]).astype(float)
        tk = t[:, None, :] * crosses[None]
        grid = self._grid(arm, fractions)
        sigma = self._pull_directions(arm, t, streaming) if v.friction > 0 else None
        pos, rot, _phi = self._integrate(arm, tk, s, grid, sigma)
        out_idx = [0]
        arc = [np.zeros(T)]
        start = 0
        arc0 = np.zeros(T)
        for k in range(n):
            bounds = grid[k]
            for f in fractions[k]:
                out_idx.append(1 + start + int(np.searchsorted(bounds, f, side="left")) - 1)
                arc.append(arc0 + s[:, k] * f)
            start += bounds.size - 1
            arc0 = arc0 + s[:, k]
        return pos[:, out_idx], rot[:, out_idx], np.stack(arc, axis=1)

    def _grid(self, arm: ArmParams, fractions: list[np.ndarray]) -> list[np.ndarray]:
        """Sub-arc boundaries per section (fractions of the section, 0 and 1 included)."""
        v = self.values
        grid = []
        for k in range(arm.n_sections):
            pts = [np.array([0.0, 1.0]), np.cumsum(arm.segment_fractions[k]),
                   np.asarray(fractions[k], dtype=float)]
            if v.distributed:
                sub = v.sub_arcs or (8 if (v.loads or v.friction > 0) else 16)
                pts.append(np.linspace(0.0, 1.0, sub + 1))
            if v.spacers_per_section[k] > 0 and v.spacer_mass[k] > 0 and v.loads:
                pts.append(np.arange(1, v.spacers_per_section[k] + 1) / v.spacers_per_section[k])
            b = np.unique(np.concatenate(pts))
            keep = np.concatenate([[True], np.diff(b) > 1e-12])
            grid.append(b[keep])
        return grid

    def _integrate(self, arm: ArmParams, tk: np.ndarray, s: np.ndarray,
                   grid: list[np.ndarray], sigma: np.ndarray | None = None):
        """Chain the sub-arcs; returns positions and rotations at every grid point
        (T, 1 + sum of sub-arcs, ...) and the bending angle per section (T, n)."""
        v = self.values
        n, T = arm.n_sections, tk.shape[0]
        angles0 = kin.TENDON_ANGLES[None, :] - arm.plane_offsets[:, None]  # own frame (n, 3)
        own_angle = angles0.reshape(-1)  # (9,)
        radii = arm.tendon_radii.reshape(-1)
        owner = np.repeat(np.arange(n), TENDONS_PER_SECTION)
        L = arm.lengths
        # coupling weight of tendon (owner i) in section k: paper (s_i/s_k), consistent 1
        c = (1.0 if arm.variant == "consistent" else 0.0) if v.coupling is None else v.coupling
        # per sub-arc data
        sec_of, u_mid, du = [], [], []
        for k in range(n):
            b = grid[k]
            sec_of.append(np.full(b.size - 1, k))
            u_mid.append(0.5 * (b[:-1] + b[1:]))
            du.append(np.diff(b))
        sec_of = np.concatenate(sec_of)
        u_mid = np.concatenate(u_mid)
        du = np.concatenate(du)
        J = sec_of.size
        # EI at each sub-arc midpoint: the arm's segments, times the taper
        # EI of each sub-arc: the arm's segment, times the taper (1 + g (1/2 - u)),
        # averaged as compliance (exact for the taper's linear EI)
        ei = np.empty(J)
        u0, u1 = u_mid - 0.5 * du, u_mid + 0.5 * du
        for j in range(J):
            k = sec_of[j]
            edges = np.cumsum(arm.segment_fractions[k])
            seg = min(int(np.searchsorted(edges, u_mid[j])), len(edges) - 1)
            g = v.ei_gradient[k]
            e0, e1 = 1.0 + g * (0.5 - u0[j]), 1.0 + g * (0.5 - u1[j])
            taper = 1.0 if g == 0 else (e0 - e1) / np.log(e0 / e1)
            ei[j] = arm.segment_stiffness[k][seg] * taper
        gj = (v.torsional_stiffness[sec_of] if v.torsional_stiffness is not None
              else DEFAULT_TORSION_RATIO * ei)
        # tendon angle in the frame of section k at material fraction u: own angle,
        # minus the joint offsets and full helical turns of the sections in between,
        # plus the pattern rotation of section k, wound back along the helix to u
        helix_turn = v.helix_rate * L  # (n,)
        base_angle = np.empty((n, owner.size))
        for k in range(n):
            between = np.zeros(owner.size)
            for m in range(k + 1, n):
                between = between + np.where(owner >= m, arm.joint_offsets[m], 0.0)
            base_angle[k] = own_angle - between - v.plane_offset[owner]
        ang = base_angle[sec_of] + _helix_phase(helix_turn, sec_of, u_mid)[:, None]
        dirs = np.stack([np.cos(ang), np.sin(ang)], axis=-1)  # (J, 9, 2)
        lever = dirs * radii[None, :, None]  # (J, 9, 2): moment arm of each tendon
        rh = radii[None, :] * v.helix_rate[sec_of][:, None]  # (J, 9)
        helix_lever = radii[None, :] * rh / np.sqrt(1.0 + rh ** 2)  # torque per newton
        tj = tk[:, sec_of, :]  # (T, J, 9)
        weight = (s[:, owner][:, None, :] / s[:, sec_of][:, :, None]) ** (1.0 - c)  # (T, J, 9)
        friction = sigma is not None and v.friction > 0
        compliance = (1.0 / (3.0 * arm.axial_stiffness))[sec_of]  # eq. (6) with 3K
        ext = np.zeros((T, J, 3))  # body-frame external moment at sub-arc midpoints
        axial = np.zeros((T, J))  # pull of the distal loads along the tangent
        factor = np.ones_like(tj)  # capstan factor of each tendon at each sub-arc
        warm = self._warm
        if warm is not None and warm.get("shape") == (T, J) and \
                warm.get("key") == (v.loads, friction):
            ext, axial, factor = warm["ext"], warm["axial"], warm["factor"]
        iterations = v.iterations if (v.loads or friction) else 1
        previous = None
        for _ in range(iterations):
            t_here = tj * factor
            # eq. (6) per sub-arc: compressed by the tendons crossing it, pulled by the loads
            seg_len = du[None, :] * (L[sec_of][None, :] + (axial - t_here.sum(axis=2))
                                     * compliance[None, :])
            # sum over tendons of r t d, as one batched product per sub-arc
            m_tendon = np.swapaxes(np.swapaxes(t_here * weight, 0, 1) @ lever, 0, 1)
            bend = m_tendon + np.stack([-ext[..., 1], ext[..., 0]], axis=-1)
            w = seg_len[..., None] * bend / ei[None, :, None]
            if "torsion" in v.active:
                # a helical tendon pulls along its helix, not along the backbone: its
                # tension has a circumferential share r h / sqrt(1 + (r h)^2) at the
                # radius r, a torque r^2 h t / sqrt(1 + (r h)^2) about the tangent on
                # every cross-section it crosses (the rod's p x t term; left out, the
                # model missed the rod by 0.9 mm at worst on a helically routed arm)
                m_twist = np.sum(t_here * weight * helix_lever[None], axis=2)  # (T, J)
                twist = seg_len * (ext[..., 2] + m_twist) / gj[None, :]
            else:
                twist = np.zeros_like(seg_len)  # torsionally rigid unless asked
            pos, rot, mid_pos, mid_rot = self._chain(arm, sec_of, seg_len, w, twist, v.loads)
            if iterations == 1:
                break
            # the fixed point converges geometrically; stop once it no longer moves
            if previous is not None and np.max(np.abs(pos - previous)) < self.load_tolerance:
                break
            previous = pos
            if v.loads:
                ext, axial = self._external_moments(arm, sec_of, du, grid, pos, mid_pos,
                                                    mid_rot)
            if friction:
                # capstan: tension at a sub-arc's middle after the wrap from the base
                turn = np.linalg.norm(w, axis=-1)  # (T, J)
                wrap = np.cumsum(turn, axis=1) - 0.5 * turn
                factor = np.exp(-v.friction * sigma[:, None, :] * wrap[:, :, None])
        if warm is not None and iterations > 1:
            warm.update(shape=(T, J), key=(v.loads, friction), ext=ext, axial=axial,
                        factor=factor)
        if getattr(self, "_want_lengths", False):
            # path length of every tendon: s - w . d per sub-arc it crosses (the
            # constant-curvature formula of model/displacement.py, sub-arc by sub-arc)
            crossing = (sec_of[:, None] <= owner[None, :]).astype(float)  # (J, 9)
            along = np.einsum("tjc,jqc->tjq", w, dirs) * radii[None, None, :]
            self._lengths_out = seg_len @ crossing - np.einsum("tjq,jq->tq", along, crossing)
        phi = np.zeros((T, n))
        np.add.at(phi.T, sec_of, np.linalg.norm(w, axis=-1).T)
        return pos, rot, phi

    def _chain(self, arm, sec_of, seg_len, w, twist, midpoints: bool):
        """Compose the sub-arcs from the base: frames at every grid point and, when
        asked, at every sub-arc midpoint (where the load moments are evaluated)."""
        T, J = seg_len.shape
        # sub-arc-major layout: contiguous (T, ...) blocks per sub-arc
        if midpoints:  # whole and half sub-arcs in one call
            both_p, both_R = kin.arc_transform(
                np.concatenate([seg_len.T, 0.5 * seg_len.T]),
                np.concatenate([np.swapaxes(w, 0, 1), 0.5 * np.swapaxes(w, 0, 1)]))
            dp, hp, dR, hR = both_p[:J], both_p[J:], both_R[:J], both_R[J:]
        else:
            dp, dR = kin.arc_transform(seg_len.T, np.swapaxes(w, 0, 1))  # (J, T, 3), (J, T, 3, 3)
        if np.any(twist != 0):
            dR = dR @ _rz(twist.T)
            if midpoints:
                hR = hR @ _rz(0.5 * twist.T)
        pos = np.zeros((J + 1, T, 3))
        rot = np.empty((J + 1, T, 3, 3))
        start_rot = np.empty((J, T, 3, 3))  # frame at each sub-arc's start (after joints)
        R = np.broadcast_to(np.eye(3), (T, 3, 3)).copy()
        rot[0] = R
        p = np.zeros((T, 3))
        current = -1
        for j in range(J):
            if sec_of[j] != current:
                current = sec_of[j]
                if arm.joint_offsets[current] != 0.0:
                    R = R @ _rz(-arm.joint_offsets[current])
            start_rot[j] = R
            p = p + (R @ dp[j, :, :, None])[..., 0]
            R = R @ dR[j]
            pos[j + 1], rot[j + 1] = p, R
        mid_pos = mid_rot = None
        if midpoints:  # the half arcs hang off the starts: one batched product
            mid_pos = np.swapaxes(pos[:-1] + (start_rot @ hp[..., None])[..., 0], 0, 1)
            mid_rot = np.swapaxes(start_rot @ hR, 0, 1)
        return np.swapaxes(pos, 0, 1), np.swapaxes(rot, 0, 1), mid_pos, mid_rot

    def _external_moments(self, arm, sec_of, du, grid, pos, mid_pos, mid_rot):
        """Body-frame moment (T, J, 3) at every sub-arc midpoint from the distal loads."""
        v = self.values
        T, J = mid_pos.shape[:2]
        g = v.gravity
        # lumped weights: each sub-arc's mass, split into the halves before and after
        # its midpoint (the distal half acts at the three-quarter point)
        mass = v.linear_density[sec_of] * arm.lengths[sec_of] * du  # (J,)
        quarter = 0.5 * (mid_pos + pos[:, 1:])  # (T, J, 3) distal half's centre
        proximal_quarter = 0.5 * (pos[:, :-1] + mid_pos)
        forces_full = mass[:, None] * g[None, :]  # (J, 3)
        # loads beyond sub-arc j: full masses of sub-arcs > j, half of j, spacers, tip
        F_half = 0.5 * forces_full
        # sum over distal sub-arcs of F and p x F via reverse cumulative sums
        distal_pF = _cross(quarter, F_half[None])
        pF = _cross(proximal_quarter, F_half[None]) + distal_pF
        # the weights do not depend on the shape: their distal sums are the same per row
        sumF = np.flip(np.cumsum(np.flip(forces_full, 0), 0), 0) - F_half
        sumF = np.repeat(sumF[None], T, axis=0)
        cumpF = np.flip(np.cumsum(np.flip(pF, 1), 1), 1)
        sumpF = cumpF - pF + distal_pF
        # spacer masses sit at grid points k/n_sp of each section
        if np.any(v.spacer_mass > 0):
            offsets = np.concatenate([[0], np.cumsum([b.size - 1 for b in grid])])
            for k in range(arm.n_sections):
                nsp = int(v.spacers_per_section[k])
                if v.spacer_mass[k] <= 0 or nsp == 0:
                    continue
                Fs = v.spacer_mass[k] * g
                for q in range(1, nsp + 1):
                    idx = offsets[k] + int(np.argmin(np.abs(grid[k] - q / nsp)))  # end of arc
                    ps = pos[:, idx]
                    distal = np.arange(J) < idx  # sub-arcs whose midpoint is proximal
                    sumF[:, distal] += Fs
                    sumpF[:, distal] += _cross(ps, Fs)[:, None, :]
        tip = pos[:, -1]
        sumF = sumF + v.tip_force
        sumpF = sumpF + _cross(tip, v.tip_force)[:, None, :] + v.tip_moment
        m_world = sumpF - _cross(mid_pos, sumF)
        axial = -np.sum(sumF * mid_rot[..., :, 2], axis=-1)  # pull along -z_body
        return (m_world[..., None, :] @ mid_rot)[..., 0, :], axial  # R^T m
