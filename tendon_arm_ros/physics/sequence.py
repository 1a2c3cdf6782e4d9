"""Tension sequences with tendon-spacer friction, and what load cells report.

Friction makes history matter.  Each tendon loses (or gains) tension along its
path like a rope on a capstan, ``tau(s) = tau_base exp(-d mu wrap(s))``, where
``wrap(s)`` is the bending angle accumulated from the base and ``d = +1`` while
the tendon slides in (friction opposes the motion toward the motor: less tension
reaches the distal sections), ``d = -1`` while it slides out, and in between while it
sticks: the state of :class:`tendon_arm_ros.model.friction.StickSlipState`, read from
the commanded tension and the tendon's wrap in the previous shape (a reversal takes
``2 mu wrap T`` of tension change to slide the other way).  The first sample counts as
pulled in (the tendons were tensioned from slack).
"""

from __future__ import annotations

import numpy as np

from ..interfaces import TENDONS_PER_SECTION
from ..model.friction import StickSlipState, pull_direction
from ..model.kinematics import check_tensions
from ..model.params import ArmParams
from .params import PhysicsParams
from .solver import Shape, solve, solve_many


def friction_directions(tension_sequence: np.ndarray, dead_band: float = 0.0) -> np.ndarray:
    """+1 (pulled in) or -1 (paid out) per sample and tendon, (T, 9), by the rule of
    :mod:`tendon_arm_ros.model.friction` (a change up to ``dead_band`` N keeps it)."""
    t = np.asarray(tension_sequence, dtype=float)
    if t.ndim != 2:
        raise ValueError(f"tension_sequence must be (T, 9), got shape {t.shape}")
    return pull_direction(t, dead_band)


def tendon_wraps(shape: Shape | None, n_sections: int) -> np.ndarray:
    """Each tendon's wrap (rad): the bending angle accumulated from the base to its
    termination in ``shape`` (zeros without one)."""
    if shape is None:
        return np.zeros(TENDONS_PER_SECTION * n_sections)
    ends = [int(np.flatnonzero(shape.section == i)[-1]) for i in range(n_sections)]
    return np.repeat(shape.wrap_angle[ends], TENDONS_PER_SECTION)


def felt_tensions(tension_sequence: np.ndarray, physics: PhysicsParams) -> np.ndarray:
    """The tensions the rod feels along a sequence: through the transmission's history
    terms (a dead band) when the block has any, else as given."""
    if not physics.terms.transmissions:
        return tension_sequence
    return physics.terms.transmit(np.asarray(tension_sequence, dtype=float))


def simulate_sequence(arm: ArmParams, tension_sequence: np.ndarray,
                      physics: PhysicsParams | None = None) -> list[Shape]:
    """Quasi-static shapes along a tension sequence (T, 9), each solve warm-started
    from the previous one, friction directions from the tension history."""
    if physics is None:
        physics = PhysicsParams.from_arm(arm)
    t = felt_tensions(check_tensions(arm, tension_sequence).reshape(-1, arm.n_tendons), physics)
    friction = StickSlipState(physics.terms.friction, physics.terms.friction_dead_band)
    shapes: list[Shape] = []
    previous: Shape | None = None
    for k in range(t.shape[0]):
        direction = friction.update(t[k], tendon_wraps(previous, arm.n_sections))
        previous = solve(arm, t[k], initial=previous, physics=physics,
                         friction_direction=direction)
        shapes.append(previous)
    return shapes


def simulate_sequences(arm: ArmParams, sequences: np.ndarray,
                       physics: PhysicsParams | None = None) -> list[list[Shape]]:
    """Many recordings with the same physics at once: sequences (R, T, 9) -> R lists of
    T shapes.  Sample k of every recording is solved in one vectorised batch
    (``solve_many``), each warm-started from its own previous sample."""
    seqs = np.asarray(sequences, dtype=float)
    if seqs.ndim != 3 or seqs.shape[2] != arm.n_tendons:
        raise ValueError(f"sequences must be (R, T, {arm.n_tendons}), got shape {seqs.shape}")
    R, T = seqs.shape[:2]
    check_tensions(arm, seqs.reshape(-1, arm.n_tendons))
    if physics is None:
        physics = PhysicsParams.from_arm(arm)
    seqs = np.stack([felt_tensions(s, physics) for s in seqs])
    terms = physics.terms
    friction = [StickSlipState(terms.friction, terms.friction_dead_band) for _ in range(R)]
    out: list[list[Shape]] = [[] for _ in range(R)]
    previous: list[Shape | None] = [None] * R
    for k in range(T):
        directions = np.stack([friction[r].update(seqs[r, k],
                                                  tendon_wraps(previous[r], arm.n_sections))
                               for r in range(R)])
        previous = solve_many(arm, seqs[:, k], initial=previous, physics=physics,
                              friction_direction=directions)
        for r in range(R):
            out[r].append(previous[r])
    return out


def reported_tensions(arm: ArmParams, true_tensions: np.ndarray,
                      physics: PhysicsParams | None = None,
                      time: np.ndarray | None = None) -> np.ndarray:
    """What is recorded for the true tensions (..., 9): the block's readings inverted,
    e.g. ``gain * t + bias`` per channel, then what the recording does to its columns
    (two swapped; a time offset shifts the stream along ``time`` (T,) s, which it then
    needs).  The mechanics always use the true tensions."""
    physics = PhysicsParams.from_arm(arm) if physics is None else physics
    t = np.asarray(true_tensions, dtype=float)
    if t.shape[-1:] != (arm.n_tendons,):
        raise ValueError(f"true_tensions must end in {arm.n_tendons} channels, got {t.shape}")
    reported = physics.terms.report(t, time)
    return reported.copy() if reported is t else reported
