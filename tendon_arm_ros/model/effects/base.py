"""What an effect is: one definition of a piece of physics the paper's model leaves out.

An :class:`Effect` holds everything about one effect in one place:

* its **keys** (name, length, unit, meaning) and parser: the arm file's ``effects:``
  block (the doctor's augmented model) and ``physics:`` block (the Cosserat rod) read
  the same keys with the same meaning;
* its **terms**: :meth:`Effect.contribute` writes the effect's numbers into the arm's
  physical quantities (:class:`~.terms.Terms`: loads, stiffness scales, routing,
  friction, what the load cells and the transmission do to the inputs), which both the
  augmented model and the rod evaluate, so neither ever names an effect (the way
  PyElastica's forcings add to a rod's external forces);
* its **fit**: parameters with units, hard bounds, plausible ranges and typical sizes,
  their ``effects:`` block (:meth:`Effect.to_block`), starting values, and how the
  report reads them;
* its **proof**: how the prover conceals it at a random size (:meth:`Effect.conceal`),
  and whether the simulated prover's plan draws it (:attr:`Effect.planned`).

A discrete effect (two tendons swapped) has no parameters: it lists its alternatives
(:meth:`Effect.alternatives`), each a whole block entry the doctor evaluates.

The registry (:mod:`tendon_arm_ros.model.effects`) lists the effects in a fixed order.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from ..params import TENDONS_PER_SECTION, ArmParams, ArmParamsError, checked_number, joint_names
from .terms import Terms

Block = dict[str, Any]
#: reads one key of a block body: ``get(key, default=None, **checks)`` (see :meth:`Effect.parse`)
Getter = Callable[..., np.ndarray]


@dataclass(frozen=True)
class Key:
    """One key of an effect's block: its length ('n' per section, 'nt' per tendon, or a
    number; another text, e.g. 'n x 2', only describes a key its effect reads itself),
    unit and meaning (docs and error messages)."""

    name: str
    length: str | int
    unit: str
    meaning: str


@dataclass(frozen=True)
class Parameter:
    """One fitted number: hard ``bounds`` for the optimiser, ``plausible`` range for a
    real arm (a fit outside it is rejected), ``scale`` its typical size."""

    name: str
    unit: str
    initial: float
    bounds: tuple[float, float]
    plausible: tuple[float, float]
    scale: float
    prior_sd: float | None = None  # weak Gaussian prior around ``initial`` (unseen directions)


@dataclass
class Truth:
    """The sealed answer of one prover trial: the effects block the truth is simulated
    with (the rod's ``physics:`` and the doctor's ``effects:`` vocabulary), changes to
    the nominal arm the doctor gets, and the true value of every fitted parameter the
    doctor should recover."""

    effects: list[str]
    block: dict[str, Any] = field(default_factory=dict)
    arm_changes: dict[str, Any] = field(default_factory=dict)
    recover: dict[str, float] = field(default_factory=dict)


class Effect:
    """Base of every effect; see the module docstring.  Subclasses set the class
    attributes and override the methods their physics needs (the defaults do nothing)."""

    name: ClassVar[str] = ""
    #: short description of the block (docs, the vocabulary)
    short: ClassVar[str] = ""
    keys: ClassVar[tuple[Key, ...]] = ()
    #: what the effect is, in the doctor's words
    summary: ClassVar[str] = ""
    #: the residual it leaves when the model omits it
    signature: ClassVar[str] = ""
    #: the paper's assumption it breaks
    assumption: ClassVar[str] = ""
    #: effects it can be confused with -> the experiment that tells them apart
    separates: ClassVar[Mapping[str, str]] = {}
    #: how a finding names its fitted size, e.g. "linear density {linear_density} kg/m"
    headline: ClassVar[str] = ""
    #: the Cosserat rod has this effect (else the prover makes it around the rod)
    simulated: ClassVar[bool] = True
    #: why the rod does not have it (when not ``simulated``)
    not_simulated: ClassVar[str] = ""
    #: its terms need the samples in time order (friction, backlash)
    history: ClassVar[bool] = False
    #: it changes the arm's mechanics (False: it acts only on the inputs, as a sensor or
    #: the transmission does)
    mechanical: ClassVar[bool] = True
    #: its terms are readings (what a sensor reports): simulators apply them to the
    #: reported values, never to the mechanics
    reading: ClassVar[bool] = False
    #: the arms it applies to: 'tension' (load cells) and/or 'displacement' (servos)
    drives: ClassVar[frozenset[str]] = frozenset({"tension", "displacement"})
    #: it rescales a value the arm file states (B, a radius, a gain): a fit of it within
    #: the file's tolerance is the file's own uncertainty, not missing physics
    rescales_arm_file: ClassVar[bool] = False
    #: which of the arm file's uncertain values ('B' or 'r') its parameters replace in
    #: the doctor's nuisance calibration
    replaces_nuisance: ClassVar[str | None] = None
    #: its correction can make a reading below zero (a slack tendon): the doctor fits it
    #: through the smooth problem too, and reads its interval off the smooth slope
    makes_slack: ClassVar[bool] = False
    #: it is a load whose shape the model iterates to a fixed point (the arm's weight, a
    #: tip load): the slowest effects to evaluate
    load: ClassVar[bool] = False
    #: the prover's two-effect draws take effects from two different groups
    prover_group: ClassVar[str | None] = None
    #: order within the group (the prover's draws are reproducible from a seed)
    prover_rank: ClassVar[int] = 0
    #: the simulated prover's plan (``plan_trials``) draws it: False for effects of real
    #: arms the tension-driven simulated trials cannot hold (a servo's zero) or the
    #: doctor does not fit yet; ``conceal`` works either way (``prove --real``)
    planned: ClassVar[bool] = True
    #: its terms need the recording's time axis (a time shift): batches without
    #: ``time`` are an error, single samples streamed live skip the term
    needs_time: ClassVar[bool] = False

    # -------------------------------------------------------------------- the block
    def read(self, get: Getter, body: Mapping[str, Any], n: int, where: str) -> dict[str, Any]:
        """The numbers of one block entry (``get`` reads and checks one key)."""
        return {k.name: get(k.name) for k in self.keys}

    def parse(self, body: Mapping[str, Any] | None, n_sections: int,
              where: str) -> dict[str, Any]:
        """Validate one block entry (``where`` names it in errors) and return its numbers
        under the key names (defaults filled in)."""
        if body is None:
            body = {}
        if not isinstance(body, Mapping):
            raise ArmParamsError(f"{where}: must be a mapping, got {body!r}")
        names = {k.name for k in self.keys}
        unknown = sorted(str(k) for k in set(body) - names)
        if unknown:
            raise ArmParamsError(f"{where}: unknown key {unknown[0]!r} "
                                 f"(allowed: {', '.join(sorted(names))})")
        n = int(n_sections)
        sizes = {"n": n, "nt": TENDONS_PER_SECTION * n}

        def get(key: str, default: Any = None, **checks: Any) -> np.ndarray:
            spec = next(k for k in self.keys if k.name == key)
            length = sizes.get(spec.length, spec.length)
            if key not in body:
                if default is None:
                    raise ArmParamsError(f"{where}: missing key {key!r}")
                return np.asarray(default, dtype=float)
            return as_vector(body[key], int(length), f"{where}.{key}", **checks)

        return self.read(get, body, n, where)

    def contribute(self, values: Mapping[str, Any], terms: Terms) -> None:
        """Write this effect's numbers into the arm's physical quantities."""

    def changes_mechanics(self, values: Mapping[str, Any]) -> bool:
        """Whether these values change the arm's mechanics (default :attr:`mechanical`;
        an effect whose null values leave the mechanics alone says so, so that a
        displacement-driven arm then solves (D1) exactly as without it)."""
        return self.mechanical

    def body(self, values: Mapping[str, Any]) -> Block:
        """The block entry of parsed ``values`` (plain lists; parses back to them)."""
        return {k: _plain(v) for k, v in values.items()}

    # -------------------------------------------------------------------- the fit
    def parameters(self, arm: ArmParams) -> list[Parameter]:
        return []

    def parameter_names(self, arm: ArmParams) -> list[str]:
        return [p.name for p in self.parameters(arm)]

    def to_block(self, arm: ArmParams, x: np.ndarray) -> Block:
        """The ``effects:`` block entry of fitted parameters ``x``."""
        raise NotImplementedError(self.name)

    def starts(self, arm: ArmParams, x0: np.ndarray,
               direction: np.ndarray | None) -> list[np.ndarray] | None:
        """Starting points for a fit from the null values ``x0``, given the world
        direction of the residual it is to explain (None: no clear direction); None:
        start from ``x0``."""
        return None

    def adapt_block(self, entry: Block, *, tension_noise_dead_band: float) -> Block:
        """The entry as fitted to a recording whose tension readings carry noise (a
        change up to ``tension_noise_dead_band`` N is noise)."""
        return entry

    def readable(self, parameters: dict[str, float], intervals: dict[str, list[float]],
                 corr: np.ndarray | None, z: float
                 ) -> tuple[dict[str, float], dict[str, list[float]]]:
        """The fitted values and their intervals as the report shows them (``corr``: the
        parameters' correlation; ``z``: the intervals' normal quantile)."""
        return parameters, intervals

    def describe_fields(self, arm: ArmParams, entry: Block) -> dict[str, str]:
        """Extra fields for :attr:`headline` beyond the entry's keys."""
        return {}

    def alternatives(self, arm: ArmParams) -> list[Block] | None:
        """A discrete effect's alternatives (each a complete block entry, nothing to fit:
        the doctor evaluates every one and keeps the best); None for an effect with
        continuous parameters."""
        return None

    def describe(self, arm: ArmParams, x: np.ndarray) -> str:
        """A short human summary of fitted parameters ``x`` (:attr:`headline` filled in),
        e.g. 'linear density [0.05, ...] kg/m'."""
        return self.describe_entry(arm, self.to_block(arm, np.asarray(x, dtype=float)))

    def describe_entry(self, arm: ArmParams, entry: Block) -> str:
        """:meth:`describe` for a block entry (a discrete effect's alternative)."""
        fields = {k: _short(v) for k, v in entry.items()}
        fields.update(self.describe_fields(arm, entry))
        try:
            return self.headline.format(**fields)
        except (KeyError, IndexError):
            return ", ".join(f"{k} {v}" for k, v in fields.items())

    # -------------------------------------------------------------------- the proof
    def conceal(self, arm: ArmParams, rng: np.random.Generator, truth: Truth) -> None:
        """Add this effect at a random size to ``truth`` (its block entry and the true
        values of the doctor's parameters)."""
        raise NotImplementedError(f"the prover cannot conceal {self.name!r}")


def _short(v: Any) -> str:
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_short(u) for u in v) + "]"
    if isinstance(v, str):
        return v
    return f"{float(v):.3g}"


def _plain(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    return v


def as_vector(value: Any, length: int, where: str, *, positive: bool = False,
              nonnegative: bool = False, scalar_ok: bool = True) -> np.ndarray:
    """``length`` finite numbers (a scalar is repeated when ``scalar_ok``); errors name
    ``where``, the index and the value."""
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if isinstance(value, int | float | np.number | str) and not isinstance(value, bool) \
            and (scalar_ok or length == 1):
        value = [value] * length
    if not isinstance(value, list | tuple):
        raise ArmParamsError(f"{where}: expected a list of {length} numbers, got {value!r}")
    if len(value) != length:
        raise ArmParamsError(f"{where}: expected {length} values, got {len(value)}: "
                             f"{list(value)!r}")
    out = np.empty(length)
    for k, v in enumerate(value):
        at = where if length == 1 else f"{where}[{k}]"
        out[k] = checked_number(v, at, positive=positive, nonnegative=nonnegative)
    return out


def vector(x: np.ndarray) -> list[float]:
    return [float(v) for v in x]


def per_section(arm: ArmParams, stem: str, unit: str, initial: float,
                bounds: tuple[float, float], plausible: tuple[float, float],
                scale: float, sections: Sequence[int] | None = None) -> list[Parameter]:
    """One parameter per section, ``{stem}_1`` … (or only ``sections``, 0-based)."""
    secs = range(arm.n_sections) if sections is None else sections
    return [Parameter(f"{stem}_{i + 1}", unit, initial, bounds, plausible, scale) for i in secs]


def per_tendon(arm: ArmParams, stem: str, unit: str, initial: float,
               bounds: tuple[float, float], plausible: tuple[float, float],
               scale: float, prior_sd: float | None = None) -> list[Parameter]:
    """One parameter per tendon, ``{stem}_1_1`` … ``{stem}_3_3``."""
    return [Parameter(f"{stem}_{name[len('tendon_'):]}", unit, initial, bounds, plausible, scale,
                      prior_sd) for name in joint_names(arm.n_sections)]


def loguniform(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(np.exp(rng.uniform(np.log(lo), np.log(hi))))


def random_signs(rng: np.random.Generator, n: int) -> np.ndarray:
    return rng.choice([-1.0, 1.0], size=n)


def some_sections(rng: np.random.Generator, n: int) -> np.ndarray:
    """A random non-empty subset of the sections, as a mask."""
    mask = np.zeros(n, dtype=bool)
    mask[rng.choice(n, size=rng.integers(1, n + 1), replace=False)] = True
    return mask


def tendon_suffixes(arm: ArmParams) -> list[str]:
    """``1_1`` … ``3_3``: the tendon part of per-tendon parameter names."""
    return [j[len("tendon_"):] for j in arm.joint_names]
