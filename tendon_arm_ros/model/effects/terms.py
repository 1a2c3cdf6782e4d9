"""The arm's physical quantities that effects write to, and the models read.

Every effect (:mod:`tendon_arm_ros.model.effects`) contributes to one :class:`Terms`;
the doctor's augmented model (:mod:`tendon_arm_ros.model.augmented`) and the Cosserat
rod (:mod:`tendon_arm_ros.physics`) evaluate the arm with these quantities and never ask
which effect set them.  With nothing contributed, the quantities are the paper's arm:
no loads, the arm file's stiffness and routing, rigid torsion, no friction, ideal
sensors and transmission.

What the sensors and the transmission do to the recorded inputs is a chain of
:class:`InputTerm` objects: ``readings`` turn reported tensions into the tensions the
arm feels (load cells), ``transmissions`` act on the inputs' history (a dead band), in
the tension or the displacement domain.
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
    (N/m per tendon) instead of tensions.  ``report`` is the inverse of a reading
    (what a sensor reports for the true value), for the simulators.
    """

    stateful = False

    def apply(self, x: np.ndarray, previous: Any = None, *, displacement: bool = False,
              series_stiffness: np.ndarray | None = None) -> tuple[np.ndarray, Any]:
        raise NotImplementedError

    def report(self, true: np.ndarray) -> np.ndarray:
        raise NotImplementedError(f"{type(self).__name__} is not a reading")


@dataclass
class Terms:
    """Physical quantities of the arm (per section ``n``, per tendon ``3n``)."""

    n: int
    #: the effects that contributed (for reports and history; the models do not branch on it)
    active: frozenset[str] = frozenset()
    #: reported tensions -> what the arm feels, in order (load cells)
    readings: list[InputTerm] = field(default_factory=list)
    #: history of the inputs (a dead band), after the readings
    transmissions: list[InputTerm] = field(default_factory=list)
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

    def read(self, reported: np.ndarray) -> np.ndarray:
        """The tensions the arm feels for reported ones (the readings, in order)."""
        t = reported
        for term in self.readings:
            t, _ = term.apply(t)
        return t

    def report(self, true: np.ndarray) -> np.ndarray:
        """What the sensors report for the true tensions (the readings inverted)."""
        t = true
        for term in reversed(self.readings):
            t = term.report(t)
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
