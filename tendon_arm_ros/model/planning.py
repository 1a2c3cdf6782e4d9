"""Path planning with an augmented model: the IK that closes the doctor's loop.

The mismatch doctor exports an arm file with an ``effects:`` block (gravity, a tip
load, plane offsets, stiffness profiles, load-cell corrections, friction, ...), which
:class:`~tendon_arm_ros.model.augmented.AugmentedModel` evaluates.  Planning on it
directly would cost an augmented FK (a sub-arc integration with a load fixed point)
for every IK iteration and every column of a numerical Jacobian.  Instead the planner
solves the *augmented* problem with the *nominal* solver by the offset (virtual
target) iteration:

    t_k      = argmin |p_nom(t) - (p* - d_k)|          (bounded IK, exact Jacobian)
    d_{k+1}  = p_aug(c(t_k)) - p_nom(t_k)

where ``c(t)`` is the tension the driver must command so that the arm *feels* ``t``
(the inverse of the load-cell model: ``c = gain * t + bias``), and ``p_aug`` is
evaluated on the whole planned path at once, so friction takes its direction from the
planned tension history (loading vs unloading) rather than from an average.  A fixed
point satisfies ``p_aug(c(t)) = p*`` exactly: the *residual* is the augmented model's,
measured, never assumed.  The Jacobian used in each step is the nominal model's
exact one; the iteration converges when the augmentation's tension sensitivity is
small against it (gravity sag, friction, sensor corrections on this arm: 2-5
rounds), and a waypoint that does not converge is reported with its augmented
residual, like an unreachable one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import kinematics as kin
from .augmented import AugmentedModel
from .ik import (
    CONVERGED,
    INVALID_INPUT,
    UNREACHABLE,
    IKSolver,
    WaypointStatuses,
    solve_box_qp,
)
from .params import ArmParams

# Accept an augmented plan when the augmented model's tip is this close (m): the model's
# own accuracy against an arm is millimetres, and the offset iteration gets here in 2-4
# rounds (the nominal solver keeps its own, tighter tolerance).
AUGMENTED_TOLERANCE = 2e-4
# A bounded step that moves no tension by more than this (N) leaves a waypoint where it
# is: at its closest reachable tip (far below the load cells' resolution)
SETTLED_STEP_N = 1e-3
# passes of the batched active set on the tension bounds (a Newton step of the arm's
# 9-tendon QP settles in 2-4; a waypoint that needs more goes to the general method)
BATCH_ACTIVE_SET_PASSES = 8


@dataclass(frozen=True)
class PlannedPath(WaypointStatuses):
    """A path planned on an arm model; tensions in newtons, positions in metres."""

    targets: np.ndarray          # (N, 3) requested tip positions
    tensions: np.ndarray         # (N, 9) what the tendons must feel
    commanded: np.ndarray        # (N, 9) what the driver commands (the load-cell reading)
    predicted_tips: np.ndarray   # (N, 3) tip of the planning model at ``commanded``
    residuals_m: np.ndarray      # (N,) |predicted - target|
    statuses: list[str]          # converged | unreachable | invalid_input per waypoint
    rounds: int                  # offset iterations used (0: nominal model)
    messages: list[str]


def _load_cell_values(model) -> tuple[np.ndarray, np.ndarray]:
    """The load cells' affine reading ``reported = gain * felt + bias`` of ``model``'s
    effects (the readings of its terms, e.g. a load-cell bias and gain), per tendon."""
    n = model.arm.n_tendons
    readings = getattr(getattr(model, "values", None), "readings", None) or []

    def report(t: np.ndarray) -> np.ndarray:
        for term in reversed(readings):
            t = term.report(t)
        return t

    bias = np.asarray(report(np.zeros((1, n))), dtype=float).reshape(n)
    gain = np.asarray(report(np.ones((1, n))), dtype=float).reshape(n) - bias
    return bias.copy(), gain.copy()


def nominal_arm(model) -> ArmParams:
    """The constant-curvature arm nearest the model: its stiffness, routing-radius and
    axial scales folded into the parameters (what the nominal Jacobian can carry)."""
    effective = getattr(model, "effective_arm", None) or getattr(model, "_effective_arm", None)
    arm = effective() if callable(effective) else model.arm
    return arm.replace(effects={}) if getattr(arm, "effects", None) else arm


#: m, where the planner's model stops its load/friction fixed point: 200x below the
#: 0.2 mm the planner needs (the fixed point contracts fast, so the tips it reports are
#: within about 0.01 um of a fully converged evaluation on the benchmark helix)
PLANNING_LOAD_TOLERANCE = 1e-6


class ModelPlanner:
    """Bounded path IK on any arm model (the nominal one or the doctor's augmented one).

    ``tension_min``/``tension_max`` bound the *commanded* tensions (the driver's
    limits); with a load-cell correction the bound on what the tendons feel follows.
    """

    def __init__(self, model, *, tension_min: float | None = None,
                 tension_max: float | None = None,
                 arc_length_min_fraction: float | None = None,
                 tolerance: float = AUGMENTED_TOLERANCE, max_rounds: int = 6,
                 solver_tolerance: float | None = None, **solver_options) -> None:
        self.model = model
        self.augmented = bool(getattr(model.arm, "effects", None))
        # the rounds evaluate the whole path at tensions that change little from round to
        # round: the planner's copy of the model starts its load/friction fixed point
        # from the last one and stops at PLANNING_LOAD_TOLERANCE, far below the planning
        # tolerance (the residuals it reports are this model's own)
        self._predictor = model
        if isinstance(model, AugmentedModel) and getattr(model, "_warm", None) is None:
            self._predictor = AugmentedModel(model.arm, warm_start={},
                                             load_tolerance=PLANNING_LOAD_TOLERANCE)
        lim = model.arm.limits
        cmd_min = float(lim.tension_min if tension_min is None else tension_min)
        cmd_max = float(lim.tension_max if tension_max is None else tension_max)
        self.bias, self.gain = _load_cell_values(model) if self.augmented else (
            np.zeros(model.arm.n_tendons), np.ones(model.arm.n_tendons))
        felt_min = max(0.0, float(np.max((cmd_min - self.bias) / self.gain)))
        felt_max = float(np.min((cmd_max - self.bias) / self.gain))
        if not felt_max > felt_min:
            raise ValueError(f"the load-cell correction leaves no tension range inside "
                             f"[{cmd_min:g}, {cmd_max:g}] N commanded")
        self.command_limits = (cmd_min, cmd_max)
        self.nominal = nominal_arm(model) if self.augmented else model.arm
        self.solver = IKSolver(self.nominal, tension_min=felt_min, tension_max=felt_max,
                               arc_length_min_fraction=arc_length_min_fraction,
                               **({} if solver_tolerance is None else
                                  {"tolerance": solver_tolerance}), **solver_options)
        self.tolerance = float(tolerance)
        self.max_rounds = int(max_rounds)
        if self.tolerance <= 0 or self.max_rounds < 1:
            raise ValueError("tolerance must be > 0 and max_rounds >= 1")

    # ------------------------------------------------------------------ helpers
    def command_for(self, tensions: np.ndarray) -> np.ndarray:
        """The load-cell reading at which the tendons feel ``tensions`` (inverse model)."""
        return self.gain * np.asarray(tensions, dtype=float) + self.bias

    def felt(self, commanded: np.ndarray) -> np.ndarray:
        """What the tendons feel at a load-cell reading (the load-cell model)."""
        return np.maximum((np.asarray(commanded, dtype=float) - self.bias) / self.gain, 0.0)

    def predict(self, commanded: np.ndarray, initial: np.ndarray | None = None) -> np.ndarray:
        """Tip positions (N, 3) of the planning model along commanded tensions (N, 9),
        in order; ``initial`` (9,) is the state before the path (friction direction of
        the first waypoint)."""
        c = np.atleast_2d(np.asarray(commanded, dtype=float))
        if initial is not None:
            c = np.vstack([np.asarray(initial, dtype=float).reshape(1, -1), c])
        reset = getattr(self._predictor, "reset_history", None)
        if callable(reset):
            reset()
        tips = np.asarray(self._predictor.tip_pose(c).position).reshape(-1, 3)
        return tips[1:] if initial is not None else tips

    def _newton_steps(self, t: np.ndarray, J: np.ndarray, error: np.ndarray) -> np.ndarray:
        """One bounded Levenberg-Marquardt step ``min |J d - error|^2 + mu |d|^2`` per
        waypoint over the solver's tension and arc-length constraints (the IK's QP).

        ``t`` (m, 9), ``J`` (m, 3, 9), ``error`` (m, 3).  The steps are solved in one
        batch by a primal-dual active set on the tension bounds: a tendon the step takes
        past a bound is put on it, one whose bound pulls instead of pushes is let go, for
        a few passes.  A result is kept where it satisfies the QP's optimality conditions
        (feasible, every bound that holds a tendon pushes), which makes it *the* solution
        of that strictly convex QP; the rest go to the general active-set method."""
        solver = self.solver
        m, nt = t.shape
        Jt = np.swapaxes(J, 1, 2)
        JtJ = Jt @ J
        mu = 1e-4 * np.max(np.diagonal(JtJ, axis1=1, axis2=2), axis=1) + 1e-18
        H = JtJ + mu[:, None, None] * np.eye(nt)
        g = -(Jt @ error[..., None])[..., 0]
        h = np.maximum(solver._h_rows(t), 0.0)  # (m, rows): slack of G t <= h
        low, high = solver.tension_min - t, solver.tension_max - t  # steps onto the bounds
        at_low = np.zeros((m, nt), dtype=bool)
        at_high = np.zeros((m, nt), dtype=bool)
        eye = np.eye(nt, dtype=bool)

        def solve_held() -> tuple[np.ndarray, np.ndarray]:
            """The step with the held tendons on their bounds, and the bounds' reactions
            ``H d + g`` (zero on the free tendons)."""
            held = at_low | at_high
            d_held = np.where(at_low, low, np.where(at_high, high, 0.0))
            rhs = np.where(held, d_held, -g - (H @ d_held[..., None])[..., 0])
            Hr = np.where(held[:, :, None] | held[:, None, :], 0.0, H)
            Hr = np.where(held[:, :, None] & eye, 1.0, Hr)
            d = np.linalg.solve(Hr, rhs[..., None])[..., 0]
            return d, (H @ d[..., None])[..., 0] + g

        for _ in range(BATCH_ACTIVE_SET_PASSES):
            d, force = solve_held()
            held = at_low | at_high
            past_low = ~held & (d < low - 1e-12)
            past_high = ~held & (d > high + 1e-12)
            if past_low.any() or past_high.any():
                at_low |= past_low
                at_high |= past_high
                continue
            pulls = (at_low & (force < 0.0)) | (at_high & (force > 0.0))
            if not pulls.any():
                break
            at_low &= ~pulls
            at_high &= ~pulls
        d, force = solve_held()
        # optimality, relative to the size of the row's gradient terms
        scale = 1e-9 * np.maximum(np.max(np.abs(g), axis=1),
                                  np.max(np.abs((H @ d[..., None])[..., 0]), axis=1))[:, None]
        held = at_low | at_high
        optimal = (np.all(d @ solver._G.T <= h + 1e-9, axis=1)
                   & ~np.any(at_low & (force < -scale), axis=1)
                   & ~np.any(at_high & (force > scale), axis=1)
                   & ~np.any(~held & (np.abs(force) > scale), axis=1))
        for k in np.flatnonzero(~optimal):
            # start from the constraints active at t (most tendons sit on a bound)
            d[k], _ = solve_box_qp(H[k], g[k], solver._G, h[k],
                                   list(np.flatnonzero(h[k] <= 1e-9)))
        return np.clip(t + d, solver.tension_min, solver.tension_max)

    # ------------------------------------------------------------------ planning
    def plan(self, waypoints, warm_start=None, initial_command=None) -> PlannedPath:
        """Plan ``waypoints`` (N, 3) in order.  ``warm_start``: felt tensions (9,) to start
        the first waypoint from; ``initial_command``: the commanded tensions before the
        path (defaults to the command of ``warm_start``)."""
        W = np.asarray(waypoints, dtype=float)
        if W.ndim != 2 or W.shape[1] != 3 or W.shape[0] == 0:
            raise ValueError(f"waypoints must be an (N, 3) array, got shape {W.shape}")
        first = self.solver.solve_path(W, warm_start=warm_start)
        t = first.tensions.copy()
        statuses = list(first.statuses)
        messages = [r.message for r in first.results]
        valid = np.array([s != INVALID_INPUT for s in statuses])
        if initial_command is None and warm_start is not None:
            initial_command = self.command_for(warm_start)
        if not self.augmented:
            tips = first.tip_positions
            return PlannedPath(W, t, self.command_for(t), tips,
                               np.linalg.norm(tips - W, axis=1), statuses, 0, messages)
        rounds = 0
        predicted = np.full_like(W, np.nan)
        # a waypoint whose bounded step no longer moves its tensions sits at its closest
        # reachable tip (an unreachable target, or the bounds): it is left alone unless
        # its miss changes (the friction direction of a neighbour flipped)
        settled_miss = np.full(len(W), np.nan)
        for rounds in range(1, self.max_rounds + 1):
            safe = np.where(valid[:, None], t, self.solver.tension_min)
            predicted = self.predict(self.command_for(safe), initial_command)
            miss = np.linalg.norm(predicted - W, axis=1)
            settled = np.abs(miss - settled_miss) <= self.tolerance  # NaN: not settled
            active = valid & (miss > self.tolerance) & ~settled
            if not np.any(active) or rounds == self.max_rounds:
                break
            # a step that reverses a tendon's motion flips its friction direction and moves
            # the next waypoint: such changes travel one waypoint per round, so a path with
            # friction takes a few more rounds than one with loads alone
            idx = np.where(active)[0]
            J = kin.jacobian(self.nominal, t[idx])  # (m, 3, 9), exact (complex step)
            step = self._newton_steps(t[idx], J, W[idx] - predicted[idx])
            still = np.max(np.abs(step - t[idx]), axis=1) <= SETTLED_STEP_N
            settled_miss[idx[still]] = miss[idx[still]]
            t[idx] = step
        residual = np.where(valid, np.linalg.norm(predicted - W, axis=1), math.inf)
        for k in range(len(W)):
            if not valid[k]:
                continue
            if residual[k] <= max(self.tolerance, self.solver.tolerance):
                statuses[k], messages[k] = CONVERGED, ""
            else:
                statuses[k] = UNREACHABLE
                messages[k] = (f"closest tip of the augmented model is "
                               f"{residual[k] * 1000:.1f} mm from the target within commanded "
                               f"tensions [{self.command_limits[0]:g}, "
                               f"{self.command_limits[1]:g}] N")
        return PlannedPath(W, t, self.command_for(t), predicted, residual, statuses, rounds,
                           messages)

