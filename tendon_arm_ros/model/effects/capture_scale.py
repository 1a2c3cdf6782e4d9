"""A scale error of the capture system."""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType
from typing import Any

import numpy as np

from ..params import ArmParams
from .base import Block, Effect, Getter, Key, Parameter, Truth, loguniform
from .capture_frame import random_unit, reach
from .terms import MarkerTerm, Terms
from .zero_offset import millimetres


class Scale(MarkerTerm):
    """``p' = (1 + e) p + t`` in the base frame (before the arm file's registration)."""

    def __init__(self, error: float, translation: np.ndarray) -> None:
        self.error = float(error)
        self.translation = np.asarray(translation, dtype=float)

    def apply(self, positions, frames, stations, n_sections):
        return (1.0 + self.error) * np.asarray(positions, dtype=float) + self.translation


#: the largest scale error the prover conceals (the plausible range is 5 %)
MAX_CONCEALED_ERROR = 0.04


class CaptureScale(Effect):
    name = "capture_scale"
    short = "a scale error of the capture system"
    keys = (Key("error", 1, "1", "e of p' = (1 + e) p + t: the capture reads lengths 1 + e "
                                 "times too long"),
            Key("translation", 3, "m", "t: where the scale's centre puts the base "
                                       "(-e times the centre's position)"))
    summary = ("the capture system's lengths scaled by 1 + e about an unknown centre "
               "(a calibration wand's length, a lens model): p' = (1 + e) p + t")
    signature = ("residuals that grow in proportion to the markers' distance from the "
                 "scale's centre, pointing away from it: the straight arm reads too long or "
                 "too short")
    assumption = "the capture system measures lengths exactly"
    separates = MappingProxyType({
        "axial_compliance": (
            "the straight arm at zero and at high tension: a scale error makes it too long "
            "at both, an axial compliance only shortens it under tension"),
        "stiffness": (
            "the straight arm unloaded: a scale error reads its length wrong, a stiffness "
            "error only changes how far it bends"),
        "capture_frame": (
            "markers near the base and far from it: a scale error grows with the distance "
            "from the capture's centre, a turn with the distance from the base"),
    })
    headline = "capture scale error {error_percent} %, centre shift {translation_mm} mm"
    mechanical = False
    planned = False
    prover_group, prover_rank = "capture", 2

    def read(self, get: Getter, body: Mapping[str, Any], n: int, where: str) -> dict[str, Any]:
        return {"error": float(get("error")[0]),
                "translation": get("translation", np.zeros(3), scalar_ok=False)}

    def contribute(self, values: Mapping[str, Any], terms: Terms) -> None:
        if values["error"] != 0.0 or np.any(values["translation"] != 0.0):
            terms.capture.append(Scale(values["error"], values["translation"]))

    def parameters(self, arm: ArmParams) -> list[Parameter]:
        return [Parameter("scale_error", "1", 0.0, (-0.2, 0.2), (-0.05, 0.05), 1e-4),
                *[Parameter(f"scale_translation_{c}", "m", 0.0, (-0.2, 0.2), (-0.05, 0.05),
                            1e-4) for c in "xyz"]]

    def to_block(self, arm: ArmParams, x: np.ndarray) -> Block:
        return {"error": float(x[0]), "translation": [float(v) for v in x[1:4]]}

    def describe_fields(self, arm: ArmParams, entry: Block) -> dict[str, str]:
        return {"error_percent": f"{100 * float(entry['error']):.3g}",
                "translation_mm": millimetres(entry.get("translation", [0.0] * 3))}

    def conceal(self, arm: ArmParams, rng: np.random.Generator, truth: Truth) -> None:
        """A scale error that stretches the straight arm by 0.3-20 mm, either way, about a
        centre within one arm length of the base; at most 4 %, inside the plausible 5 %
        (a short arm: 20 mm of a 187 mm arm would be 11 %, which no capture system has)."""
        L = reach(arm)
        error = float(rng.choice([-1.0, 1.0])) * min(loguniform(rng, 3e-4, 0.02) / L,
                                                      MAX_CONCEALED_ERROR)
        centre = L * rng.uniform(0.0, 1.0) ** (1.0 / 3.0) * random_unit(rng)
        translation = -error * centre
        truth.block[self.name] = {"error": error, "translation": translation.tolist()}
        truth.recover["scale_error"] = error
        truth.recover.update({f"scale_translation_{c}": float(v)
                              for c, v in zip("xyz", translation, strict=True)})


EFFECT = CaptureScale()
