"""The simulated arm's drive: nine DC motors (inertia, viscous damping, duty saturation) on
spools; each tendon is a stiff spring between its spool and its termination, whose path
length follows the arm's shape.  Tension emerges from the motor position:
``T = k (x - slack - (L_rest - L(T)))`` with ``x`` the spool take-up and ``L(T)`` the
tendon path length of the shape that tension produces.  The shape is quasi-static: a
:class:`~tendon_arm_ros.sim.shape.ShapeProvider` solves it at ``shape_rate`` (50 Hz by
default: ten times the bandwidth of the tension loop, whose time constant is 80 ms, and
only when the tensions moved by more than 20 mN, so a resting arm costs nothing) and the
1 kHz motor step uses the linearisation ``L(T) ~ L(T0) + G (T - T0)`` around the last
solved shape, so the stiff tendon spring never sees a delayed shape."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..hardware import protocol as p
from .shape import ShapeProvider, ShapeSample


@dataclass(frozen=True)
class PlantParams:
    spool_radius: float = 0.01          # m
    rotor_inertia: float = 1.0e-4       # kg m^2, at the spool (gearbox included)
    viscous_damping: float = 0.05       # N m s / rad
    stall_torque: float = 5.0           # N m at duty 1
    tendon_stiffness: float = 2.0e4     # N/m, spring of the tendon itself
    initial_slack: float = 0.001        # m of slack before each tendon is taut
    substeps: int = 2


class TendonPlant:
    """Nine motors, spools and tendon springs on the arm."""

    def __init__(self, provider: ShapeProvider, params: PlantParams | None = None) -> None:
        self.provider = provider
        self.params = params or PlantParams()
        n = p.N_CHANNELS
        self.angle = np.zeros(n)        # rad, spool angle (positive winds in)
        self.speed = np.zeros(n)        # rad/s
        self.tension = np.zeros(n)      # N, true
        self.stalled = np.zeros(n, bool)
        straight = provider.solve(np.zeros(n))
        self.rest_lengths = straight.tendon_lengths
        self.set_shape(straight)

    def set_shape(self, shape: ShapeSample) -> None:
        """Adopt a new quasi-static shape and its linearisation (a reference swap)."""
        k = self.params.tendon_stiffness
        a = np.eye(p.N_CHANNELS) - k * shape.length_gradient
        offset = k * (shape.tendon_lengths - shape.length_gradient @ shape.tensions
                      - self.rest_lengths - self.params.initial_slack)
        self._linear = (a, np.linalg.inv(a), offset)
        self.shape = shape

    @property
    def take_up(self) -> np.ndarray:
        return self.angle * self.params.spool_radius

    def tension_at(self, take_up: np.ndarray) -> np.ndarray:
        """Equilibrium tension of spring + linearised shape, slack tendons at 0 N.

        ``T = k (x - slack - L_rest + L0 + G (T - T0))``, i.e. ``(I - k G) T = rhs``.
        """
        a, a_inv, offset = self._linear
        rhs = offset + self.params.tendon_stiffness * take_up
        t = a_inv @ rhs
        if np.all(t >= 0):
            return t
        taut = t >= 0
        for _ in range(4):  # active set: slack tendons carry nothing
            t = np.zeros(p.N_CHANNELS)
            if taut.any():
                t[taut] = np.linalg.solve(a[np.ix_(taut, taut)], rhs[taut])
            slack = t < 0
            if not slack.any():
                break
            taut &= ~slack
        return np.maximum(t, 0.0)

    def step(self, duty: np.ndarray, dt: float) -> None:
        pp = self.params
        h = dt / pp.substeps
        duty = np.clip(duty, -1.0, 1.0)  # the H-bridge saturates
        for _ in range(pp.substeps):
            self.tension = self.tension_at(self.take_up)
            torque = pp.stall_torque * duty - pp.viscous_damping * self.speed \
                - pp.spool_radius * self.tension
            self.speed = np.where(self.stalled, 0.0, self.speed + h * torque / pp.rotor_inertia)
            self.angle = self.angle + h * self.speed  # semi-implicit Euler
        self.tension = self.tension_at(self.take_up)
