"""A marker displaced from its nominal station, in the backbone's frame there."""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType
from typing import Any

import numpy as np

from ..params import ArmParams, ArmParamsError, checked_number
from .base import Block, Effect, Getter, Key, Parameter, Truth, loguniform
from .terms import MarkerTerm, Terms
from .zero_offset import millimetres


class MarkerShift(MarkerTerm):
    """The marker at ``station`` (section, fraction) sits at ``p + R offset``, ``R`` the
    section frame there (x, y and z = -tangent)."""

    needs_frames = True

    def __init__(self, station: np.ndarray, offset: np.ndarray) -> None:
        self.station = np.asarray(station, dtype=float)
        self.offset = np.asarray(offset, dtype=float)

    def apply(self, positions, frames, stations, n_sections):
        ms = np.asarray(stations, dtype=float).reshape(-1, 2)
        hit = (ms[:, 0] == self.station[0]) & (np.abs(ms[:, 1] - self.station[1]) < 1e-9)
        if not hit.any():
            return positions
        out = np.array(positions, dtype=float, copy=True)
        out[:, hit] += np.asarray(frames)[:, hit] @ self.offset
        return out


def station_of(value: Any, n: int, where: str) -> np.ndarray:
    """(section 1..n, fraction in (0, 1]) from ``[section, fraction]``."""
    if not isinstance(value, list | tuple) or len(value) != 2:
        raise ArmParamsError(f"{where}: expected [section, fraction], got {value!r}")
    sec = checked_number(value[0], f"{where}[0]")
    frac = checked_number(value[1], f"{where}[1]")
    if sec != int(sec) or not 1 <= sec <= n or not 0.0 < frac <= 1.0:
        raise ArmParamsError(f"{where}: need a section 1..{n} and a fraction in (0, 1], "
                             f"got {value!r}")
    return np.array([float(sec), float(frac)])


class MarkerOffset(Effect):
    name = "marker_offset"
    short = "a marker off its nominal station"
    keys = (Key("offset", 3, "m", "the marker's displacement in the section frame at its "
                                  "station (x, y; z = against the tangent: a marker d beyond "
                                  "the tip is [0, 0, -d])"),
            Key("station", 2, "-", "[section, fraction] of the marker (default: the tip, "
                                   "[n, 1.0])"))
    summary = ("one marker mounted off its nominal station (m, in the backbone's frame "
               "there): its holder, or where it was glued")
    signature = ("one marker's residual of fixed length that turns with the backbone's frame "
                 "at its station (the others fit): along the tangent it reads as a length "
                 "error, across it as a bend")
    assumption = "the markers sit on the backbone at their stations"
    separates = MappingProxyType({
        "capture_frame": (
            "poses that turn the marker's station both ways: an offset turns with the "
            "backbone's frame there, a moved capture frame shifts every marker alike"),
        "tip_load": (
            "the arm straight and bent both ways: an offset is there unloaded and turns "
            "with the tip, a tip load's deflection grows with the lever"),
    })
    headline = "marker at {station_name} off by {offset_mm} mm (section frame x, y, z)"
    mechanical = False
    planned = False
    prover_group, prover_rank = "capture", 0

    def read(self, get: Getter, body: Mapping[str, Any], n: int, where: str) -> dict[str, Any]:
        station = (station_of(body["station"], n, f"{where}.station") if "station" in body
                   else np.array([float(n), 1.0]))
        return {"offset": get("offset", scalar_ok=False), "station": station}

    def body(self, values: Mapping[str, Any]) -> Block:
        sec, frac = values["station"]
        return {"offset": [float(v) for v in values["offset"]],
                "station": [int(sec), float(frac)]}

    def contribute(self, values: Mapping[str, Any], terms: Terms) -> None:
        if np.any(values["offset"] != 0.0):
            terms.capture.append(MarkerShift(values["station"], values["offset"]))

    def parameters(self, arm: ArmParams) -> list[Parameter]:
        # the doctor fits the tip marker's offset (the one marker every layout has)
        return [Parameter(f"marker_{c}", "m", 0.0, (-0.05, 0.05), (-0.02, 0.02), 1e-3)
                for c in "xyz"]

    def to_block(self, arm: ArmParams, x: np.ndarray) -> Block:
        return {"offset": [float(v) for v in x[:3]], "station": [arm.n_sections, 1.0]}

    def describe_fields(self, arm: ArmParams, entry: Block) -> dict[str, str]:
        sec, frac = entry.get("station", [arm.n_sections, 1.0])
        return {"offset_mm": millimetres(entry["offset"]),
                "station_name": f"{int(sec)}_{round(100 * float(frac))}"}

    def conceal(self, arm: ArmParams, rng: np.random.Generator, truth: Truth) -> None:
        """The tip marker off by 0.3-10 mm in a random direction."""
        v = rng.normal(size=3)
        offset = loguniform(rng, 3e-4, 0.01) * v / np.linalg.norm(v)
        truth.block[self.name] = {"offset": offset.tolist(), "station": [arm.n_sections, 1.0]}
        truth.recover.update({f"marker_{c}": float(o) for c, o in zip("xyz", offset,
                                                                       strict=True)})


EFFECT = MarkerOffset()
