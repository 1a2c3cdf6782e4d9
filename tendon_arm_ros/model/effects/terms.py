"""The arm's physical quantities that effects write to, and the models read.

Every effect (:mod:`tendon_arm_ros.model.effects`) contributes to one :class:`Terms`;
the doctor's augmented model (:mod:`tendon_arm_ros.model.augmented`) and the Cosserat
rod (:mod:`tendon_arm_ros.physics`) evaluate the arm with these quantities and never ask
which effect set them.  With nothing contributed, the quantities are the paper's arm:
no loads, the arm file's stiffness and routing, rigid torsion, no friction, ideal
sensors and transmission.

What the recording, the sensors and the transmission do to the recorded inputs is a
chain of :class:`InputTerm` objects: ``recording`` undoes what the recording did to its
columns and their times (two columns swapped, the actuation stream shifted against the
capture), ``readings`` turn reported tensions into the tensions the arm feels (load
cells), ``transmissions`` act between the recorded input and the arm (a dead band, a
servo's gain and zero), in the tension or the displacement domain.  What the capture
system does to the markers is a chain of :class:`MarkerTerm` objects (``capture``),
applied to the model's marker points before the arm file's registration.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

STANDARD_GRAVITY = 9.80665  # m/s^2
TORSION_RATIO = 1.3  # GJ = EI / (1 + Poisson 0.3) when no torsional stiffness is given
FRICTION_DIRECTIONS = ("tension", "length")


class InputTerm:
    """One step of the chain from what was recorded to what the arm feels.

    ``apply`` maps a block of samples (T, 9) in time order; ``previous`` is the state
    this term left after the samples before the block (None at the start of a
    history), and ``apply`` returns the new state beside its output.  ``displacement``:
    the inputs are servo displacements behind series springs of ``series_stiffness``
    (N/m per tendon) instead of tensions.  ``time`` (T,) s: the samples' recording
    times (None: not known, e.g. single samples streamed live).  ``report`` is the
    inverse of a stateless term (what is recorded for the true value), for the
    simulators.
    """

    stateful = False
    #: it reads the samples' times (a time shift): streamed single samples skip it
    needs_time = False

    def apply(self, x: np.ndarray, previous: Any = None, *, displacement: bool = False,
              series_stiffness: np.ndarray | None = None,
              time: np.ndarray | None = None) -> tuple[np.ndarray, Any]:
        raise NotImplementedError

    def report(self, true: np.ndarray, *, displacement: bool = False,
               time: np.ndarray | None = None) -> np.ndarray:
        raise NotImplementedError(f"{type(self).__name__} cannot be inverted")


class MarkerTerm:
    """One step from the model's marker points to what the capture system reports.

    ``apply(positions (M, K, 3), frames (M, K, 3, 3) | None, stations (K, 2),
    n_sections)`` returns the moved points (M, K, 3); ``positions`` are in
    ``tendon_arm_base`` (the arm file's registration comes after every term), ``frames``
    the backbone's section frames at the stations (columns: x, y and the tangent -z),
    given when ``needs_frames``."""

    needs_frames = False

    def apply(self, positions: np.ndarray, frames: np.ndarray | None, stations: np.ndarray,
              n_sections: int) -> np.ndarray:
        raise NotImplementedError


@dataclass
class Terms:
    """Physical quantities of the arm (per section ``n``, per tendon ``3n``)."""

    n: int
    #: the effects that contributed (for reports and history; the models do not branch on it)
    active: frozenset[str] = frozenset()
    #: what the recording did to its inputs, undone first in either domain (a column
    #: swap, a time shift between the actuation and the capture)
    recording: list[InputTerm] = field(default_factory=list)
    #: reported tensions -> what the arm feels, in order (load cells)
    readings: list[InputTerm] = field(default_factory=list)
    #: between the recorded input and the arm, after the readings: history (a dead band,
    #: a servo's play) and a servo's transmission (gain, zero offset)
    transmissions: list[InputTerm] = field(default_factory=list)
    #: what the capture system does to the model's marker points, in order, before the
    #: arm file's registration (a marker off its station, the frame turned, a scale)
    capture: list[MarkerTerm] = field(default_factory=list)
    #: some contribution changes the mechanics (not only the inputs)
    mechanical: bool = False
    # -- loads
    gravity: np.ndarray | None = None  # (3,) m/s^2, base frame
    linear_density: np.ndarray | None = None  # (n,) kg/m of undeformed backbone
    spacer_mass: np.ndarray | None = None  # (n,) kg per spacer
    spacers_per_section: np.ndarray | None = None  # (n,) int, at fractions k/n
    tip_force: np.ndarray | None = None  # (3,) N, base frame
    tip_moment: np.ndarray | None = None  # (3,) N m, base frame
    # -- friction between tendons and spacers (capstan)
    friction: float = 0.0
    friction_direction: str = "tension"  # 'tension' (rises = pulled in) or 'length'
    friction_dead_band: float = 0.0  # N (m with 'length'): a smaller change is no reversal
    # -- routing
    plane_offset: np.ndarray | None = None  # (n,) rad: each section's pattern turned
    helix_rate: np.ndarray | None = None  # (n,) rad/m: the pattern wound as a helix
    radius_scale: np.ndarray | None = None  # (n,) multiplies each section's tendon radii
    # -- material
    torsion: bool = False  # finite torsional stiffness (else rigid)
    torsional_stiffness: np.ndarray | None = None  # (n,) GJ N m^2; None -> EI / 1.3
    ei_gradient: np.ndarray | None = None  # (n,): EI(u) = B (1 + g (1/2 - u))
    #: (n, 2) 1/m: the unloaded backbone's bending vector per undeformed length in each
    #: section's frame (a section with [k, 0] bends toward its +x); constant along it
    rest_curvature: np.ndarray | None = None
    stiffness_scale: np.ndarray | None = None  # (n,) multiplies B
    axial_scale: np.ndarray | None = None  # (n,) multiplies K (eq. (6))
    # -- the constant-curvature model's coupling rule: 0 paper, 1 consistent, None: the arm's
    coupling: float | None = None
    # -- numerics of the augmented model
    sub_arcs: int | None = None  # None: 8 with loads or friction (iterated), else 16
    iterations: int = 40

    def __post_init__(self) -> None:
        n = self.n
        defaults = {
            "gravity": np.zeros(3), "linear_density": np.zeros(n), "spacer_mass": np.zeros(n),
            "spacers_per_section": np.zeros(n, dtype=int), "tip_force": np.zeros(3),
            "tip_moment": np.zeros(3), "helix_rate": np.zeros(n), "plane_offset": np.zeros(n),
            "ei_gradient": np.zeros(n), "stiffness_scale": np.ones(n),
            "radius_scale": np.ones(n), "axial_scale": np.ones(n),
            "rest_curvature": np.zeros((n, 2)),
        }
        for key, value in defaults.items():
            if getattr(self, key) is None:
                setattr(self, key, value)

    @property
    def weight(self) -> bool:
        """Gravity acts on some mass."""
        return bool(np.any(self.gravity != 0) and (np.any(self.linear_density > 0)
                                                   or np.any(self.spacer_mass > 0)))

    @property
    def loads(self) -> bool:
        """External loads act: the internal moment then depends on the shape."""
        return self.weight or bool(np.any(self.tip_force != 0) or np.any(self.tip_moment != 0))

    @property
    def distributed(self) -> bool:
        """True when curvature varies along a section (sub-arcs are needed)."""
        return bool(self.loads or np.any(self.helix_rate != 0) or np.any(self.ei_gradient != 0)
                    or self.friction > 0)

    @property
    def bent(self) -> bool:
        """The unloaded backbone is not straight."""
        return bool(np.any(self.rest_curvature != 0))

    def unrecord(self, x: np.ndarray, *, displacement: bool = False,
                 time: np.ndarray | None = None, live: bool = False) -> np.ndarray:
        """The inputs as they reached the arm, from the recorded ones (the recording's
        terms, in order); ``time`` (T,) s the samples' recording times.  ``live``: single
        samples streamed without times (the fk node), which skip the terms that need the
        recording's time axis (a time offset between two recorded streams; live, the
        inputs and the shape they make are the same instant)."""
        for term in self.recording:
            if live and time is None and term.needs_time:
                continue
            x, _ = term.apply(x, displacement=displacement, time=time)
        return x

    def read(self, reported: np.ndarray, time: np.ndarray | None = None, *,
             live: bool = False) -> np.ndarray:
        """The tensions the arm feels for recorded ones (the recording's terms, then the
        readings, in order; ``live`` as in :meth:`unrecord`)."""
        t = self.unrecord(reported, time=time, live=live) if self.recording else reported
        for term in self.readings:
            t, _ = term.apply(t)
        return t

    def report(self, true: np.ndarray, time: np.ndarray | None = None, *,
               displacement: bool = False) -> np.ndarray:
        """What is recorded for the true inputs: in the tension domain the readings
        inverted (what the sensors report), in the displacement domain the stateless
        transmissions inverted (a servo's gain and zero; a play has no inverse), then the
        recording's terms inverted (``time`` (T,) s: the recording's times)."""
        t = true
        if displacement:
            for term in reversed(self.transmissions):
                if term.stateful:
                    raise NotImplementedError(f"{type(term).__name__} keeps a history: "
                                              "its input cannot be read off its output")
                t = term.report(t, displacement=True)
        else:
            for term in reversed(self.readings):
                t = term.report(t)
        for term in reversed(self.recording):
            t = term.report(t, displacement=displacement, time=time)
        return t

    def transmit(self, x: np.ndarray, states: dict[int, Any] | None = None, *,
                 displacement: bool = False,
                 series_stiffness: np.ndarray | None = None) -> np.ndarray:
        """The transmissions in order.  ``states``: a stream's states by term index,
        continued and updated (None: ``x`` is a whole history)."""
        for k, term in enumerate(self.transmissions):
            previous = None if states is None else states.get(k)
            x, state = term.apply(x, previous, displacement=displacement,
                                  series_stiffness=series_stiffness)
            if states is not None:
                states[k] = state
        return x
