"""Tension sequences with tendon-spacer friction, and what load cells report.

Friction makes history matter.  Each tendon loses (or gains) tension along its
path like a rope on a capstan, ``tau(s) = tau_base exp(-d mu wrap(s))``, where
``wrap(s)`` is the bending angle accumulated from the base and ``d = +1`` while
the tendon is being pulled in (friction opposes the motion toward the motor:
less tension reaches the distal sections), ``d = -1`` while it is paid out.
The direction of each tendon is read from its commanded tension: increased
since the previous sample -> pulled in, decreased -> paid out, unchanged ->
the previous direction.  The first sample counts as pulled in (the tendons
were tensioned from slack).
"""

from __future__ import annotations

import numpy as np

from ..model.friction import pull_direction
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


def felt_tensions(tension_sequence: np.ndarray, physics: PhysicsParams) -> np.ndarray:
    """The tensions the rod feels along a sequence: through the ``backlash`` dead band
    when the block has one (a play operator per tendon), else as given."""
    if physics.backlash is None or not np.any(physics.backlash > 0):
        return tension_sequence
    from ..model.augmented import play_operator

    return play_operator(np.asarray(tension_sequence, dtype=float), physics.backlash)


def simulate_sequence(arm: ArmParams, tension_sequence: np.ndarray,
                      physics: PhysicsParams | None = None) -> list[Shape]:
    """Quasi-static shapes along a tension sequence (T, 9), each solve warm-started
    from the previous one, friction directions from the tension history."""
    if physics is None:
        physics = PhysicsParams.from_arm(arm)
    t = felt_tensions(check_tensions(arm, tension_sequence).reshape(-1, arm.n_tendons), physics)
    directions = friction_directions(t, physics.friction_dead_band)
    shapes: list[Shape] = []
    previous: Shape | None = None
    for k in range(t.shape[0]):
        previous = solve(arm, t[k], initial=previous, physics=physics,
                         friction_direction=directions[k])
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
    directions = np.stack([friction_directions(s, physics.friction_dead_band) for s in seqs])
    out: list[list[Shape]] = [[] for _ in range(R)]
    previous: list[Shape | None] = [None] * R
    for k in range(T):
        previous = solve_many(arm, seqs[:, k], initial=previous, physics=physics,
                              friction_direction=directions[:, k])
        for r in range(R):
            out[r].append(previous[r])
    return out


def reported_tensions(arm: ArmParams, true_tensions: np.ndarray,
                      physics: PhysicsParams | None = None) -> np.ndarray:
    """What the load cells report for the true tensions (..., 9): ``gain * t + bias``
    per channel (the mechanics always use the true tensions)."""
    physics = PhysicsParams.from_arm(arm) if physics is None else physics
    t = np.asarray(true_tensions, dtype=float)
    if t.shape[-1:] != (arm.n_tendons,):
        raise ValueError(f"true_tensions must end in {arm.n_tendons} channels, got {t.shape}")
    gain = physics.load_cell_gain if physics.load_cell_gain is not None else 1.0
    bias = physics.load_cell_bias if physics.load_cell_bias is not None else 0.0
    return t * gain + bias
