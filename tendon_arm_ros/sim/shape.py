"""The arm's quasi-static shape for the simulated device: a :class:`ShapeProvider` solves
the shape nine tensions produce (path lengths and their gradient, markers, tip), either
with the paper's constant-curvature model or with the Cosserat simulator of
:mod:`tendon_arm_ros.physics`."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from .. import physics
from ..hardware import protocol as p
from ..hardware.controller import take_up_compliance
from ..model import kinematics as kin
from ..model.friction import StickSlipState
from ..model.params import ArmParams

DEFAULT_MARKER_STATIONS = np.array([[s, f] for s in (1, 2, 3) for f in (0.5, 1.0)])


@dataclass(frozen=True)
class ShapeSample:
    """One quasi-static solve: the shape that ``tensions`` produce."""

    tensions: np.ndarray          # (9,) N, true tensions the shape was solved for
    tendon_lengths: np.ndarray    # (9,) m, path lengths in this shape
    length_gradient: np.ndarray   # (9, 9) dL_i/dT_j, m/N (<= 0 on the diagonal)
    markers: np.ndarray           # (K, 3) m
    tip_position: np.ndarray      # (3,)
    tip_quaternion: np.ndarray    # (4,) xyzw
    converged: bool = True


class ShapeProvider(Protocol):
    arm: ArmParams

    def solve(self, tensions: np.ndarray) -> ShapeSample: ...

    def reported_tensions(self, true_tensions: np.ndarray) -> np.ndarray: ...


class ModelShapeProvider:
    """The paper's constant-curvature model (model/kinematics.py)."""

    def __init__(self, arm: ArmParams, marker_stations: np.ndarray = DEFAULT_MARKER_STATIONS):
        self.arm = arm
        self.marker_stations = np.asarray(marker_stations, dtype=float).reshape(-1, 2)

    def _lengths(self, t: np.ndarray) -> np.ndarray:
        return kin.tendon_lengths(self.arm, t)

    def length_gradient(self, tensions: np.ndarray) -> np.ndarray:
        # take_up_compliance = -dL/dT + diag(1/k); with k -> inf it is -dL/dT
        return -take_up_compliance(self._lengths, tensions, np.full(p.N_CHANNELS, np.inf))

    def solve(self, tensions: np.ndarray) -> ShapeSample:
        t = np.maximum(np.asarray(tensions, dtype=float), 0.0)
        step = 0.5  # N, forward difference (tensions are never negative)
        lengths = self._lengths(np.vstack([t, t + step * np.eye(p.N_CHANNELS)]))
        gradient = (lengths[1:] - lengths[0]).T / step  # column j: dL/dT_j
        # one backbone evaluation gives the markers and the tip frame
        fractions = np.unique(np.r_[self.marker_stations[:, 1], 1.0])
        bb = kin.backbone(self.arm, t, stations=fractions)
        n_frac = fractions.size
        idx = [1 + (int(sec) - 1) * n_frac + int(np.searchsorted(fractions, fr))
               for sec, fr in self.marker_stations]
        tip = kin.Pose(bb.position[:, -1], bb.rotation[:, -1])
        return ShapeSample(t, lengths[0], gradient, bb.position[0, idx], tip.position[0],
                           tip.quaternion()[0])

    def reported_tensions(self, true_tensions: np.ndarray) -> np.ndarray:
        return np.asarray(true_tensions, dtype=float)


class PhysicsShapeProvider(ModelShapeProvider):
    """The higher-fidelity simulator of ``tendon_arm_ros.physics`` (Cosserat statics).

    Path lengths, markers and the tip come from ``physics.solve``; the gradient used
    for the 1 ms linearisation comes from the constant-curvature model (cheap, and
    only the step between two shape solves depends on it).
    """

    def __init__(self, arm: ArmParams, marker_stations: np.ndarray = DEFAULT_MARKER_STATIONS):
        super().__init__(arm, marker_stations)
        self._last: physics.Shape | None = None
        self._last_sample: ShapeSample | None = None
        block = physics.PhysicsParams.from_arm(arm)
        timed = [type(t).__name__ for t in block.terms.recording if t.needs_time]
        if timed:
            # a live device has no recording whose streams could be shifted: a time offset
            # belongs to a recording (physics.reported_tensions(..., time=...))
            raise ValueError(f"{arm.source}: physics: the simulated device streams live "
                             f"samples, so it cannot shift them in time ({', '.join(timed)}); "
                             "apply a time_offset to a recording instead")
        # the plant's tendons stick in their spacers before they slide (a live tension
        # loop wobbles by a few 0.01 N while it holds; that must not flip the capstan)
        self._friction = StickSlipState(block.friction)
        self.unconverged_solves = 0

    @property
    def friction_direction(self) -> np.ndarray | None:
        """Per tendon the friction state at the last solve: +1 sliding in (pulled),
        -1 sliding out (paid out), in between sticking; None before the first solve."""
        return self._friction.state

    def solve(self, tensions: np.ndarray) -> ShapeSample:
        t = np.maximum(np.asarray(tensions, dtype=float), 0.0)
        shape = physics.solve(self.arm, t, initial=self._last,
                              friction_direction=self._friction.update(
                                  t, physics.tendon_wraps(self._last, self.arm.n_sections)))
        if not shape.converged and self._last_sample is not None:
            # a solve that failed is the simulator's failure, not the arm's motion: the
            # plant keeps its last shape (linearised from there) and says so
            self.unconverged_solves += 1
            last = self._last_sample
            return ShapeSample(last.tensions, last.tendon_lengths, last.length_gradient,
                               last.markers, last.tip_position, last.tip_quaternion, False)
        quat = kin.rotation_to_quaternion(shape.tip_rotation)
        sample = ShapeSample(t, np.asarray(shape.tendon_lengths, dtype=float),
                             self.length_gradient(t),
                             np.asarray(shape.markers(self.marker_stations)),
                             np.asarray(shape.tip_position, dtype=float), quat,
                             bool(shape.converged))
        if shape.converged:
            self._last, self._last_sample = shape, sample
        return sample

    def reported_tensions(self, true_tensions: np.ndarray) -> np.ndarray:
        return np.asarray(physics.reported_tensions(self.arm, true_tensions), dtype=float)


def shape_provider(arm: ArmParams, physics: bool,
                   marker_stations: np.ndarray = DEFAULT_MARKER_STATIONS) -> ShapeProvider:
    """The physics simulator when asked for, else the paper's model."""
    if physics:
        return PhysicsShapeProvider(arm, marker_stations)
    return ModelShapeProvider(arm, marker_stations)
