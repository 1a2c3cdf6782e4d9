"""The capture frame turned, tilted and moved against the arm file's registration."""

from __future__ import annotations

import math
from collections.abc import Mapping
from types import MappingProxyType
from typing import Any

import numpy as np

from ..params import ArmParams
from .base import Block, Effect, Getter, Key, Parameter, Truth, loguniform
from .terms import MarkerTerm, Terms
from .zero_offset import millimetres


def rotation_matrix(rotation_vector: np.ndarray) -> np.ndarray:
    """Rodrigues' formula, (3,) rad -> (3, 3)."""
    w = np.asarray(rotation_vector, dtype=float)
    angle = float(np.linalg.norm(w))
    if angle == 0.0:
        return np.eye(3)
    k = w / angle
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(angle) * K + (1.0 - math.cos(angle)) * (K @ K)


class FrameMove(MarkerTerm):
    """``p' = R p + t`` in the base frame (before the arm file's registration)."""

    def __init__(self, rotation: np.ndarray, translation: np.ndarray) -> None:
        self.R = rotation_matrix(rotation)
        self.translation = np.asarray(translation, dtype=float)

    def apply(self, positions, frames, stations, n_sections):
        return np.asarray(positions, dtype=float) @ self.R.T + self.translation


def random_unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def reach(arm: ArmParams) -> float:
    """The straight arm's length (m): the lever a turn of the capture frame acts on."""
    return float(np.sum(arm.lengths))


class CaptureFrame(Effect):
    name = "capture_frame"
    short = "the capture frame turned and moved"
    keys = (Key("rotation", 3, "rad", "rotation vector R of p' = R p + t, about the base "
                                      "frame's axes"),
            Key("translation", 3, "m", "t of p' = R p + t, in the base frame"))
    summary = ("the capture system's frame turned, tilted and moved against where the arm "
               "file's registration puts it: p' = R p + t in the base frame (6 numbers)")
    signature = ("every marker's residual is one rigid motion: a common offset plus a turn "
                 "about the base that grows with the marker's distance from it; there "
                 "unloaded as much as bent")
    assumption = "the registration between the base and the capture frame is exact"
    separates = MappingProxyType({
        "gravity": (
            "the same poses with the arm turned (upright, lying): a turned capture frame "
            "moves the whole unloaded arm, a weight only bends it"),
        "plane_offset": (
            "every section bent alone in several planes: a turned capture frame turns the "
            "straight arm too, a plane offset only the bends of its section"),
        "marker_offset": (
            "poses that turn the marker's station both ways: a moved capture frame shifts "
            "every marker alike, an offset turns with the backbone's frame"),
        "capture_scale": (
            "markers near the base and far from it: a scale error grows with the "
            "distance from the capture's centre, a turn with the distance from the base"),
    })
    headline = "capture frame turned {angle_deg} deg about {axis}, moved {translation_mm} mm"
    mechanical = False
    planned = False
    prover_group, prover_rank = "capture", 1

    def read(self, get: Getter, body: Mapping[str, Any], n: int, where: str) -> dict[str, Any]:
        return {"rotation": get("rotation", np.zeros(3), scalar_ok=False),
                "translation": get("translation", np.zeros(3), scalar_ok=False)}

    def contribute(self, values: Mapping[str, Any], terms: Terms) -> None:
        if np.any(values["rotation"] != 0.0) or np.any(values["translation"] != 0.0):
            terms.capture.append(FrameMove(values["rotation"], values["translation"]))

    def parameters(self, arm: ArmParams) -> list[Parameter]:
        return [*[Parameter(f"frame_rotation_{c}", "rad", 0.0, (-0.5, 0.5), (-0.2, 0.2), 1e-3)
                  for c in "xyz"],
                *[Parameter(f"frame_translation_{c}", "m", 0.0, (-0.2, 0.2), (-0.05, 0.05),
                            1e-4) for c in "xyz"]]

    def to_block(self, arm: ArmParams, x: np.ndarray) -> Block:
        return {"rotation": [float(v) for v in x[:3]],
                "translation": [float(v) for v in x[3:6]]}

    def describe_fields(self, arm: ArmParams, entry: Block) -> dict[str, str]:
        w = np.asarray(entry.get("rotation", [0.0] * 3), dtype=float)
        angle = float(np.linalg.norm(w))
        axis = w / angle if angle > 0 else np.array([0.0, 0.0, 1.0])
        return {"angle_deg": f"{math.degrees(angle):.3g}",
                "axis": "[" + ", ".join(f"{v:.2f}" for v in axis) + "]",
                "translation_mm": millimetres(entry.get("translation", [0.0] * 3))}

    def conceal(self, arm: ArmParams, rng: np.random.Generator, truth: Truth) -> None:
        """A turn about a random axis that moves the straight arm's tip by 0.3-20 mm and a
        shift of 0.3-10 mm in a random direction."""
        angle = loguniform(rng, 3e-4, 0.02) / reach(arm)
        rotation = angle * random_unit(rng)
        translation = loguniform(rng, 3e-4, 0.01) * random_unit(rng)
        truth.block[self.name] = {"rotation": rotation.tolist(),
                                  "translation": translation.tolist()}
        truth.recover.update({f"frame_rotation_{c}": float(v)
                              for c, v in zip("xyz", rotation, strict=True)})
        truth.recover.update({f"frame_translation_{c}": float(v)
                              for c, v in zip("xyz", translation, strict=True)})


EFFECT = CaptureFrame()
