"""Per-channel calibration: encoder counts <-> metres of tendon, load-cell raw <-> newtons."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace

import numpy as np

from .protocol import N_CHANNELS


class SensorCalibrationError(ValueError):
    """A sensor calibration table (counts <-> SI) that cannot be used (wrong length,
    non-finite, zero gain).  Fitting a calibration fails with calibration/arm_fit.py's
    ``CalibrationError``."""


def channel_array(value, name: str, *, positive: bool = False) -> np.ndarray:
    """A (9,) float array from a scalar or a 9-list, with a clear error naming ``name``."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise SensorCalibrationError(
            f"{name}: not a number or list of numbers ({value!r})") from exc
    if arr.ndim == 0:
        arr = np.full(N_CHANNELS, float(arr))
    if arr.shape != (N_CHANNELS,):
        raise SensorCalibrationError(f"{name}: expected 1 or {N_CHANNELS} values, got {arr.size}")
    if not np.all(np.isfinite(arr)):
        raise SensorCalibrationError(f"{name}: values must be finite, got {arr.tolist()}")
    if positive and np.any(arr <= 0):
        raise SensorCalibrationError(f"{name}: values must be > 0, got {arr.tolist()}")
    return arr


@dataclass(frozen=True)
class Calibration:
    """``displacement = counts * metres_per_count``;
    ``tension = (raw - load_cell_offset - tare) * newtons_per_count``."""

    metres_per_count: np.ndarray
    newtons_per_count: np.ndarray
    load_cell_offset: np.ndarray
    tare: np.ndarray = field(default_factory=lambda: np.zeros(N_CHANNELS))

    @classmethod
    def from_values(cls, metres_per_count, newtons_per_count, load_cell_offset,
                    tare=0.0) -> Calibration:
        return cls(channel_array(metres_per_count, "metres_per_count", positive=True),
                   channel_array(newtons_per_count, "newtons_per_count", positive=True),
                   channel_array(load_cell_offset, "load_cell_offset"),
                   channel_array(tare, "tare"))

    @classmethod
    def from_mapping(cls, values: Mapping[str, object]) -> Calibration:
        return cls.from_values(values["metres_per_count"], values["newtons_per_count"],
                               values["load_cell_offset"], values.get("tare", 0.0))

    def displacement(self, counts: np.ndarray) -> np.ndarray:
        return np.asarray(counts, dtype=float) * self.metres_per_count

    def tension(self, raw: np.ndarray) -> np.ndarray:
        return (np.asarray(raw, dtype=float) - self.load_cell_offset - self.tare) \
            * self.newtons_per_count

    def tared(self, raw_at_zero: np.ndarray) -> Calibration:
        """A copy whose tare makes ``raw_at_zero`` (readings with slack tendons) read 0 N."""
        raw = channel_array(raw_at_zero, "tare readings")
        return replace(self, tare=raw - self.load_cell_offset)
