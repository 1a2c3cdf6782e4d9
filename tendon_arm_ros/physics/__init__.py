"""Higher-fidelity simulation: static Cosserat rod of the tendon arm with gravity,
loads, routing errors, torsion, stiffness profiles and friction (pure numpy/scipy)."""

from .params import PhysicsParams, PhysicsParamsError, SolverOptions
from .sequence import (
    friction_directions,
    reported_tensions,
    simulate_sequence,
    simulate_sequences,
    tendon_wraps,
)
from .solver import CollapseError, Shape, SolverState, solve, solve_many

__all__ = [
    "CollapseError",
    "PhysicsParams",
    "PhysicsParamsError",
    "Shape",
    "SolverOptions",
    "SolverState",
    "friction_directions",
    "reported_tensions",
    "simulate_sequence",
    "simulate_sequences",
    "solve",
    "solve_many",
    "tendon_wraps",
]
