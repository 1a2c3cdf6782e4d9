"""The paper's model plus the physics it leaves out: the ``effects:`` block.

:class:`AugmentedModel` evaluates the force-based model of eqs. (5)-(16) with the
physical quantities the block's effects set (:class:`~.effects.Terms`; each effect is
defined once in :mod:`.effects`, and this module never asks which one set a quantity).
It keeps the model's structure, so it stays fast enough to be fitted:

* each section is cut into short constant-curvature sub-arcs; a sub-arc's
  curvature is ``m / EI`` with ``m`` the bending moment at its midpoint (the
  ``consistent`` reading of eqs. (9)-(15): tendon moments ``r t`` summed over
  every tendon crossing the section, eqs. (13)-(14) rotating distal ones by
  ``beta``) plus the moment of every distal external load (self-weight, spacer
  masses, a tip wrench).  Loads depend on the shape, so the shape is iterated
  to a fixed point (a contraction for loads below buckling);
* ``EI`` may be scaled per section and taper linearly along it, ``r`` and ``K``
  (eq. (6)) scaled per section; a section's tendon pattern may be turned by an
  offset or wound as a helix, which with a finite ``GJ`` twists the frames by
  ``m_z / GJ``; the coupling exponent blends the ``paper`` and ``consistent``
  distal terms continuously;
* the inputs pass the recording, the sensors and the transmission first
  (:class:`~.effects.Terms`' recording terms, e.g. two columns swapped or the stream
  shifted in time, readings, e.g. ``reported = gain * true + bias`` inverted, and
  transmissions, e.g. a play operator or a servo's gain and zero); friction is a
  capstan factor ``exp(-sigma mu Theta)`` per tendon and sub-arc with ``Theta`` the wrap
  angle from the base and ``sigma`` the tendon's stick-slip state (:mod:`.friction`);
* a pre-bent backbone adds its rest bending vector per undeformed length to every
  sub-arc's (``w = s_j m / EI + du_j L kappa_0``);
* the marker points pass the capture system's terms (a marker off its station, the
  capture frame turned, a scale error) before the arm file's registration.

With nothing set the result equals the constant-curvature model
(``kinematics.backbone``) to rounding.  Batches are read as one time-ordered
sequence (history terms need the order); single tension sets, as the fk node sends
them, continue the history kept in the object.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import kinematics as kin
from .displacement import QuadraticPaths, actuation_of, check_displacements, solve_d1
from .effects import EFFECT_NAMES, STANDARD_GRAVITY, TORSION_RATIO, Terms, terms_of
from .effects.backlash import play_operator
from .friction import PullDirection, StickSlipState, pull_direction
from .measurement import measured_markers, parse_measurement
from .params import TENDONS_PER_SECTION, ArmParams

__all__ = ["DEFAULT_TORSION_RATIO", "EFFECT_NAMES", "STANDARD_GRAVITY", "AugmentedModel",
           "Terms", "parse_effects", "play_operator", "pull_direction"]

# GJ = EI / TORSION_RATIO (nu = 0.3) when no torsional stiffness is given (the
# convention of the reference Cosserat solutions and of the physics: block)
DEFAULT_TORSION_RATIO = 1.0 / TORSION_RATIO  # multiplies EI
LOAD_TOLERANCE = 1e-10  # m, fixed-point change at which the load iteration stops
# friction of a displacement-driven arm (``_solve_stick_slip``): the outer fixed point
# stops once no stick-slip state changes by more (a change of 1e-9 moves a tendon's
# distal tension by mu Theta t 1e-9, below 1e-10 N), or after this many solves
STICK_STATE_TOLERANCE = 1e-9
STICK_ITERATIONS = 50
ANDERSON_MEMORY = 5


def parse_effects(block: Mapping[str, Any], n_sections: int,
                  source: str = "<effects>") -> Terms:
    """Validate an ``effects:`` block and return the physical quantities it sets.
    Every effect is parsed by its one definition (:mod:`.effects`), the same parser
    the simulator's ``physics:`` block uses."""
    return terms_of(block, n_sections, f"{source}: effects")


def _anderson(xs: list[np.ndarray], gs: list[np.ndarray]) -> np.ndarray:
    """Anderson mixing (type II) of a fixed point ``x = g(x)``: the combination of the
    last images ``gs`` whose residuals ``g - x`` cancel best (least squares)."""
    if len(xs) == 1:
        return gs[-1]
    f = np.stack([g - x for x, g in zip(xs, gs, strict=True)], axis=1)
    df = np.diff(f, axis=1)
    dg = np.diff(np.stack(gs, axis=1), axis=1)
    gamma = np.linalg.lstsq(df, f[:, -1], rcond=None)[0]
    return gs[-1] - dg @ gamma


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


@dataclass
class _History:
    """What history terms remember between streamed (single-sample) calls."""

    inputs: dict[int, Any] = field(default_factory=dict)  # by transmission index
    pull: PullDirection | None = None
    stick: StickSlipState | None = None


class AugmentedModel:
    """The constant-curvature model with the arm file's ``effects:`` applied.

    Same methods as :class:`tendon_arm_ros.model.constant_curvature.ConstantCurvatureModel`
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
        # friction of a displacement-driven arm: 'fixed_point' solves (D1) with the
        # capstan factors held and updates the stick-slip states along the sequence until
        # they settle (_solve_stick_slip); 'joint' re-runs the states inside every
        # quasi-Newton step (the original, slow and beyond a few dozen samples short of
        # converging; kept to check the other against)
        self.friction_solve = "fixed_point"
        self._held_sigma: np.ndarray | None = None
        self._held_factor: np.ndarray | None = None  # (T, J, 9) capstan factors
        self._want_lengths = False
        self._wrap_out: np.ndarray | None = None  # (T, J) the last shape's wrap angles
        self.unsolved_: list[tuple[int, str]] = []  # displacement samples (D1) left unsolved

    # ----------------------------------------------------------------- tensions
    def true_tensions(self, reported: np.ndarray, time: np.ndarray | None = None
                      ) -> np.ndarray:
        """Recording, sensors and transmission: what the arm feels, from what was
        reported (T, 9) at ``time`` (T,) s."""
        t = self.values.transmit(self.values.read(reported, time))
        return np.maximum(t, 0.0)

    # ----------------------------------------------------------------- public API
    # ``time`` (T,) s: the samples' recording times, for terms that need them (a time
    # offset between the actuation and the capture); a batch without times is then an
    # error, a single sample streamed live (the fk node) skips such a term
    def tip_pose(self, tensions: np.ndarray, time: np.ndarray | None = None) -> kin.Pose:
        bb = self.backbone(tensions, stations=[1.0], time=time)
        return kin.Pose(position=bb.position[:, -1], rotation=bb.rotation[:, -1])

    def backbone(self, tensions: np.ndarray, stations_per_section: int = 20,
                 stations: np.ndarray | list[float] | None = None,
                 time: np.ndarray | None = None) -> kin.Backbone:
        fr = kin.station_fractions(stations_per_section, stations)
        n = self.arm.n_sections
        t = self._prepare(tensions, time)
        pos, rot, arc = self._shape(t, [fr] * n)
        section = np.concatenate([[-1], np.repeat(np.arange(n), fr.size)])
        fraction = np.concatenate([[0.0], np.tile(fr, n)])
        return kin.Backbone(position=pos, rotation=rot, section=section, fraction=fraction,
                            arc=arc)

    def markers(self, tensions: np.ndarray, marker_stations: np.ndarray,
                time: np.ndarray | None = None, rows: np.ndarray | None = None
                ) -> np.ndarray:
        """``rows``: the markers of these samples only, of a sequence given whole
        (``tensions`` and ``time`` hold all of it).  The terms that read the sequence in
        time order (a play, a delay) see all of it; the shape is solved for the rows
        alone, unless friction needs every sample's shape."""
        ms = np.asarray(marker_stations, dtype=float).reshape(-1, 2)
        n = self.arm.n_sections
        per_section = [np.unique(ms[ms[:, 0] == k + 1, 1]) for k in range(n)]
        if np.any((ms[:, 0] < 1) | (ms[:, 0] > n)) or np.any((ms[:, 1] <= 0) | (ms[:, 1] > 1)):
            raise ValueError(f"marker stations must be (section 1..{n}, fraction in (0, 1])")
        if rows is not None:
            rows = np.asarray(rows, dtype=int).reshape(-1)
        alone = rows is not None and not self.values.friction > 0  # friction: every shape
        t = self._prepare(tensions, time, rows if alone else None)
        pos, rot, _arc = self._shape(t, per_section)
        if rows is not None and not alone:
            pos, rot = pos[rows], rot[rows]
        offsets = np.cumsum([1] + [len(p) for p in per_section])
        idx = [offsets[int(sec) - 1] + int(np.searchsorted(per_section[int(sec) - 1], f))
               for sec, f in ms]
        capture = self.values.capture
        if not self.arm.measurement and not capture:
            return pos[:, idx]
        return measured_markers(parse_measurement(self.arm.measurement, self.arm.source),
                                pos[:, idx], rot[:, idx], ms, n, capture)

    def reset_history(self) -> None:
        self._history = _History()

    # ----------------------------------------------------------------- internals
    def _prepare(self, tensions: np.ndarray, time: np.ndarray | None = None,
                 rows: np.ndarray | None = None) -> np.ndarray:
        """What the arm feels, per sample; ``rows``: of these samples only, after the
        terms that read the whole sequence."""
        if time is not None:
            time = np.asarray(time, dtype=float).reshape(-1)
        if self.arm.displacement_driven:
            self._streaming = np.ndim(tensions) == 1
            return self._displacement_tensions(tensions, time, rows)
        # reported tensions: a biased load cell may read below zero
        t = kin.check_tensions(self.arm, tensions, allow_negative=True).reshape(
            -1, self.arm.n_tendons)
        v = self.values
        streaming = np.ndim(tensions) == 1
        self._streaming = streaming
        t = v.transmit(v.read(t, time, live=streaming),
                       self._history.inputs if streaming else None)
        if rows is not None:
            t = t[rows]
        return np.maximum(t, 0.0) if self.clip_slack else t

    def _displacement_tensions(self, displacements: np.ndarray,
                               time: np.ndarray | None = None,
                               rows: np.ndarray | None = None) -> np.ndarray:
        """Tensions for a displacement-driven arm (``model/displacement.py``, (D1)),
        with the path lengths of this model's own shape (loads, friction, ... included):
        Newton from the constant-curvature solution, with the constant-curvature
        Jacobian of the path lengths as the (quasi-Newton) matrix.  Never raises on a
        sample (``solve_d1``): one it cannot solve keeps its best iterate and is listed
        in ``unsolved_`` as (row, reason)."""

        def solved(sol) -> np.ndarray:
            self.unsolved_ = sol.failures()
            return sol.tensions

        q = check_displacements(self.arm, displacements)
        arm = self._effective_arm()
        v = self.values
        if v.recording:
            q = v.unrecord(q, displacement=True, time=time, live=self._streaming)
        if v.transmissions:
            q = v.transmit(q, self._history.inputs if self._streaming else None,
                           displacement=True,
                           series_stiffness=actuation_of(arm).series_stiffness)
        if rows is not None:
            q = q[rows]
        warm = self._warm
        start = None
        if warm is not None and warm.get("q") is not None and warm["q"].shape == q.shape \
                and np.array_equal(warm["q"], q):
            start = warm["t"]
        if not v.mechanical:
            # no effect changes the mechanics (load-cell effects do not apply to servos)
            t = solved(solve_d1(arm, q, initial=start))
        else:
            # the constant-curvature arm nearest to this model, for the Newton matrix
            cc = arm.replace(variant="consistent",
                             plane_offsets=arm.plane_offsets + self.values.plane_offset)
            t = solved(solve_d1(cc, q)) if start is None else start
            paths = QuadraticPaths(cc)
            ends = [np.array([1.0])] * arm.n_sections
            failed: dict[int, str] = {}
            if v.friction > 0 and v.friction_direction == "tension" \
                    and self.friction_solve == "fixed_point":
                t = self._solve_stick_slip(arm, q, t, paths.jacobian, ends, failed)
            else:
                t = self._solve_paths(arm, q, t, paths.jacobian, ends, failed)
            self.unsolved_ = sorted(failed.items())
        if warm is not None:
            warm.update(q=q.copy(), t=t)
        return t

    def _solve_paths(self, arm: ArmParams, q: np.ndarray, t: np.ndarray, jacobian,
                     ends: list[np.ndarray], failed: dict[int, str],
                     rows: np.ndarray | None = None) -> np.ndarray:
        """(D1) with the path lengths of this model's shape: semismooth Newton from
        ``t`` (``solve_d1``) with the constant-curvature Jacobian of the path lengths as
        the (quasi-Newton) matrix.  A sample it cannot solve keeps its best iterate and
        is named in ``failed`` (its row in the whole batch: ``rows[i]`` for row ``i``
        of ``q``); one solved now is taken out."""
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
        sol = solve_d1(arm, q, lengths=lengths, length_jacobian=jacobian, initial=t,
                       tolerance=1e-9, max_iterations=60)
        index = np.arange(q.shape[0]) if rows is None else rows
        for i in index:
            failed.pop(int(i), None)
        for i, reason in sol.failures():
            failed[int(index[i])] = reason
        return sol.tensions

    def _solve_stick_slip(self, arm: ArmParams, q: np.ndarray, t: np.ndarray, jacobian,
                          ends: list[np.ndarray], failed: dict[int, str]) -> np.ndarray:
        """(D1) of a displacement-driven arm with friction that sticks before it slides,
        on the tensions the model solves for: an outer fixed point.  The capstan factors
        ``exp(-sigma mu wrap)`` are held while (D1) is solved for the batch (its path
        lengths are then one exact pass of the shape); then the stick-slip states
        (:class:`StickSlipState`, the tension-driven arms' law) are updated along the
        sequence from the solved tensions (a stream continues its own state,
        uncommitted) and the wraps from the solved shape.  The iterates are mixed by
        Anderson acceleration (a sticking tendon's state follows its tension closely:
        the plain iteration contracts by only ~0.85 per solve on the v4 arm) until no
        state and no wrap changes by more than ``STICK_STATE_TOLERANCE``; only the
        samples whose factors moved are solved again.  The fixed point is the joint
        solve's."""
        h = self._history
        start = h.stick if self._streaming else None
        mu = self.values.friction
        t = np.array(t, dtype=float, copy=True)
        sigma = self._stick_states(arm, t, start)
        self._held_sigma = sigma
        try:
            wrap = self._wrap_field(t, ends)
        finally:
            self._held_sigma = None
        size = sigma.size
        rows = np.arange(t.shape[0])  # the samples whose factors changed: solved again
        xs: list[np.ndarray] = []
        gs: list[np.ndarray] = []
        for _ in range(STICK_ITERATIONS):
            new_wrap = wrap.copy()
            if rows.size:
                # given its capstan factors a sample's (D1) does not depend on the others
                self._held_factor = np.exp(-mu * sigma[rows, None, :] * wrap[rows, :, None])
                self._held_sigma = sigma[rows]
                try:
                    t[rows] = self._solve_paths(arm, q[rows], t[rows], jacobian, ends,
                                                failed, rows)
                    new_wrap[rows] = self._wrap_field(t[rows], ends)
                finally:
                    self._held_factor = self._held_sigma = None
            new_sigma = self._stick_states(arm, t, start)
            x = np.concatenate([sigma.reshape(-1), wrap.reshape(-1)])
            g = np.concatenate([new_sigma.reshape(-1), new_wrap.reshape(-1)])
            if float(np.max(np.abs(g - x), initial=0.0)) <= STICK_STATE_TOLERANCE:
                break
            xs, gs = [*xs[-(ANDERSON_MEMORY - 1):], x], [*gs[-(ANDERSON_MEMORY - 1):], g]
            nxt = _anderson(xs, gs)
            new_sigma = np.clip(nxt[:size], -1.0, 1.0).reshape(sigma.shape)
            new_wrap = np.maximum(nxt[size:], 0.0).reshape(wrap.shape)
            # a sample whose factors moved by less than a tenth of the tolerance keeps
            # its tensions (solving it again would only stir the solver's rounding)
            small = 0.1 * STICK_STATE_TOLERANCE
            rows = np.flatnonzero(np.any(np.abs(new_sigma - sigma) > small, axis=1)
                                  | np.any(np.abs(new_wrap - wrap) > small, axis=1))
            sigma, wrap = new_sigma, new_wrap
        return t

    def _wrap_field(self, t: np.ndarray, ends: list[np.ndarray]) -> np.ndarray:
        """(T, J) the wrap angle at every sub-arc's middle in the shape of ``t`` (the
        held capstan factors, or the held states with the capstan iterated)."""
        streaming = self._streaming
        self._want_lengths, self._streaming = True, False
        try:
            self._shape(t, ends)
        finally:
            self._want_lengths, self._streaming = False, streaming
        assert self._wrap_out is not None
        return self._wrap_out

    def _stick_states(self, arm: ArmParams, t: np.ndarray,
                      start: StickSlipState | None) -> np.ndarray:
        """(T, 9) stick-slip states along the tensions ``t`` from ``start`` (a stream's
        state, left as it is) or from the beginning of a history."""
        v = self.values
        stick = copy.deepcopy(start) if start is not None else \
            StickSlipState(v.friction, v.friction_dead_band)
        return stick.update(t, self._wraps(arm, t))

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
        stick = h.stick if streaming and h.stick is not None else \
            StickSlipState(v.friction, v.friction_dead_band)
        sigma = stick.update(t, self._wraps(arm, t))
        if streaming:
            h.stick = stick
        return sigma

    def _wraps(self, arm: ArmParams, t: np.ndarray) -> np.ndarray:
        """(T, 9) each tendon's wrap: the bending angles of the sections it crosses in the
        constant-curvature shape of ``t`` (eqs. (5)-(15)), with the rest bend."""
        owner = np.repeat(np.arange(arm.n_sections), TENDONS_PER_SECTION)
        # unchecked: the doctor's smooth problem passes corrected readings below zero
        t3 = t.reshape(t.shape[0], arm.n_sections, TENDONS_PER_SECTION)
        b = kin.bending_vectors(arm, t3, kin.arc_lengths(arm, t3))
        v = self.values
        if v.bent:
            w = b / arm.effective_bending_stiffness[None, :, None] \
                + v.rest_curvature[None] * arm.lengths[None, :, None]
            bend = np.hypot(w[..., 0], w[..., 1])
        else:
            bend = np.hypot(b[..., 0], b[..., 1]) / arm.effective_bending_stiffness  # (T, n)
        return np.cumsum(bend, axis=1)[:, owner]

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
        if v.friction > 0:
            sigma = self._held_sigma if self._held_sigma is not None else \
                self._pull_directions(arm, t, streaming)
        else:
            sigma = None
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
        held = self._held_factor if friction else None
        if held is not None:  # the outer fixed point's factors (_solve_stick_slip)
            factor, friction = held, False
        warm = self._warm
        if held is None and warm is not None and warm.get("shape") == (T, J) and \
                warm.get("key") == (v.loads, friction):
            ext, axial, factor = warm["ext"], warm["axial"], warm["factor"]
        iterations = v.iterations if (v.loads or friction) else 1
        # a pre-bent backbone's rest bend per sub-arc, per undeformed length
        rest = ((du * L[sec_of])[:, None] * v.rest_curvature[sec_of])[None] if v.bent else None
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
            if rest is not None:
                w = w + rest
            if v.torsion:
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
        if held is None and warm is not None and iterations > 1:
            warm.update(shape=(T, J), key=(v.loads, friction), ext=ext, axial=axial,
                        factor=factor)
        if self._want_lengths:
            turn = np.linalg.norm(w, axis=-1)  # (T, J)
            self._wrap_out = np.cumsum(turn, axis=1) - 0.5 * turn
            # path length of every tendon: s - w . d per sub-arc it crosses (the
            # constant-curvature formula of model/displacement.py, sub-arc by sub-arc)
            crossing = (sec_of[:, None] <= owner[None, :]).astype(float)  # (J, 9)
            along = np.einsum("tjc,jqc->tjq", w, dirs) * radii[None, None, :]
            self._lengths_out = seg_len @ crossing - np.einsum("tjq,jq->tq", along, crossing)
            if rest is not None:
                # (D1)'s l0 is the unloaded arm as built: the servos' zero and the
                # pretension refer to the rest shape, so its path change is no stretch
                rest_along = np.einsum("jc,jqc->jq", rest[0], dirs) * radii[None, :]
                self._lengths_out = self._lengths_out + np.sum(rest_along * crossing, axis=0)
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
