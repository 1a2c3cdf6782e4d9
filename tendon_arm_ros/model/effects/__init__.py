"""The effects the paper's model leaves out, one module each, and their registry.

Each module defines one :class:`~.base.Effect` (its keys, its physical terms, its fit,
how the report reads it and how the prover conceals it; see :mod:`.base`).  The
registry lists them in a fixed order: the doctor tries its candidates and the prover
draws its trials in this order, so a seed reproduces a run.

Adding an effect (docs/doctor.md, "Adding an effect"):

1. a module here defining ``EFFECT = YourEffect()``, with its keys and
   :meth:`~.base.Effect.contribute` (the physical quantities of :class:`~.terms.Terms`
   it sets), its fit parameters and :meth:`~.base.Effect.to_block`, and
   :meth:`~.base.Effect.conceal`;
2. its line in ``_BUILT_IN`` below (or :func:`register` for an effect defined outside
   the package);
3. its tests: the block parses, the augmented model and the rod agree on it, the
   doctor recovers it from a recording that has it.

The augmented model, the rod, the doctor and the prover then pick it up; none of them
names an effect.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from typing import Any

from ..params import ArmParamsError
from . import (
    axial_compliance,
    backlash,
    capture_frame,
    capture_scale,
    coupling,
    friction,
    gravity,
    load_cell_bias,
    load_cell_gain,
    marker_offset,
    nonconstant_curvature,
    plane_offset,
    rest_curvature,
    routing_radius,
    servo_play,
    spool_gain,
    stiffness,
    tendon_swap,
    time_offset,
    tip_load,
    torsion,
    zero_offset,
)
from .base import Block, Effect, Key, Parameter, Truth, as_vector
from .terms import (
    FRICTION_DIRECTIONS,
    STANDARD_GRAVITY,
    TORSION_RATIO,
    InputTerm,
    MarkerTerm,
    Terms,
)

__all__ = ["EFFECT_NAMES", "FRICTION_DIRECTIONS", "NUMERICS_KEY", "STANDARD_GRAVITY",
           "TORSION_RATIO", "Block", "Effect", "InputTerm", "Key", "MarkerTerm", "Parameter",
           "Terms", "Truth", "as_vector", "effect", "effect_names", "effects", "register",
           "terms_of", "unregister"]

# the order of the first thirteen is fixed (the prover's seeded plan draws in it); later
# effects are appended.  Input terms compose in this order (a spool gain before a zero
# offset, q_arm = gain q + offset), as do the capture's (a marker's offset on the
# backbone, then the capture frame, then its scale)
_BUILT_IN = (gravity, tip_load, friction, torsion, plane_offset, nonconstant_curvature,
             stiffness, load_cell_bias, load_cell_gain, routing_radius, coupling,
             axial_compliance, backlash,
             spool_gain, zero_offset, servo_play, time_offset, tendon_swap, rest_curvature,
             marker_offset, capture_frame, capture_scale)
_REGISTRY: dict[str, Effect] = {m.EFFECT.name: m.EFFECT for m in _BUILT_IN}
#: the built-in effects, in the registry's order
EFFECT_NAMES = tuple(_REGISTRY)
#: the augmented model's numerics in an ``effects:`` block (not an effect)
NUMERICS_KEY = "numerics"


def register(e: Effect) -> Effect:
    """Add an effect defined outside the package (after the built-in ones)."""
    if not e.name or e.name == NUMERICS_KEY:
        raise ValueError(f"an effect needs a name other than {NUMERICS_KEY!r}, got {e.name!r}")
    if e.name in _REGISTRY and _REGISTRY[e.name] is not e:
        raise ValueError(f"an effect named {e.name!r} is registered already")
    _REGISTRY[e.name] = e
    return e


def unregister(name: str) -> None:
    """Remove an effect added by :func:`register` (the built-in ones stay)."""
    if name in EFFECT_NAMES:
        raise ValueError(f"{name!r} is built in")
    _REGISTRY.pop(name, None)


def effect_names() -> tuple[str, ...]:
    """Every registered effect, in the registry's order."""
    return tuple(_REGISTRY)


def effects() -> Iterator[Effect]:
    return iter(tuple(_REGISTRY.values()))


def effect(name: str, where: str = "effects") -> Effect:
    """The registered effect ``name``; an unknown name is an error that lists the known."""
    try:
        return _REGISTRY[name]
    except KeyError:
        raise ArmParamsError(f"{where}.{name}: unknown effect "
                             f"(known: {', '.join(_REGISTRY)})") from None


def terms_of(block: Mapping[str, Any], n_sections: int,
             where: str = "<effects>: effects") -> Terms:
    """Validate an effects block (``where`` names it in errors, e.g. ``arm.yaml:
    effects`` or ``arm.yaml: physics``) and return the physical quantities it sets.
    Every entry is parsed by its effect; errors name the key."""
    if not isinstance(block, Mapping):
        raise ArmParamsError(f"{where}: must be a mapping, got {block!r}")
    terms = Terms(n=int(n_sections))
    parsed: dict[str, dict[str, Any]] = {}
    prefix = where
    for name, body in block.items():
        where = f"{prefix}.{name}"
        if name == NUMERICS_KEY:
            _numerics(body, terms, where)
            continue
        if name not in _REGISTRY:
            raise ArmParamsError(f"{where}: unknown effect (known: {', '.join(_REGISTRY)})")
        parsed[name] = _REGISTRY[name].parse(body, n_sections, where)
    for name, e in _REGISTRY.items():  # the registry's order: readings compose in it
        if name in parsed:
            e.contribute(parsed[name], terms)
            terms.mechanical = terms.mechanical or e.changes_mechanics(parsed[name])
    terms.active = frozenset(parsed)
    return terms


def _numerics(body: Any, terms: Terms, where: str) -> None:
    allowed = {"sub_arcs", "iterations"}
    if body is None:
        body = {}
    if not isinstance(body, Mapping):
        raise ArmParamsError(f"{where}: must be a mapping, got {body!r}")
    unknown = sorted(str(k) for k in set(body) - allowed)
    if unknown:
        raise ArmParamsError(f"{where}: unknown key {unknown[0]!r} "
                             f"(allowed: {', '.join(sorted(allowed))})")
    if "sub_arcs" in body:
        terms.sub_arcs = int(as_vector(body["sub_arcs"], 1, f"{where}.sub_arcs",
                                       positive=True)[0])
    terms.iterations = int(as_vector(body.get("iterations", 40), 1, f"{where}.iterations",
                                     positive=True)[0])
