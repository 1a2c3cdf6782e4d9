"""How much of a recording is noise: the markers' noise floor and the load cells' noise.

The noise floor (3-D RMS of the marker noise) is the yardstick of every gate; it is
measured from consecutive samples at a hold, or, on a recording without holds, from the
second differences of the nominal model's residual along straight stretches of the
tension path.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ...model.factory import model_from_params
from ...model.params import ArmParams
from ...recordings import Recording

DEFAULT_NOISE_FLOOR = 5e-4  # m (3-D), used only when the recording cannot tell
#: the median absolute deviation times this is a normal distribution's standard deviation
MAD_TO_SIGMA = 1.482602218505602
#: a tension change of this many standard deviations of the load cells' noise reverses a
#: tendon's direction of motion; a smaller one is noise (at 5 sigma a hold of a thousand
#: samples flips about once by chance, where no dead band flips it every other sample)
REVERSAL_DEAD_BAND_SIGMAS = 5.0


def estimate_noise_floor(rec: Recording, tension_tolerance: float = 1e-6,
                         hold_tolerance: float = 0.5) -> float | None:
    """3-D RMS of the measurement noise from consecutive samples taken at the same
    tensions (a hold): their marker differences are noise only.  Recordings of a
    real driver never repeat tensions exactly: then consecutive samples of the same
    schedule segment whose tensions differ by less than ``hold_tolerance`` N are used.
    None if the recording has no such pairs."""
    dt = np.max(np.abs(np.diff(rec.tensions, axis=0)), axis=1)
    same = dt <= tension_tolerance
    if same.sum() < 3 and rec.segment is not None:
        same = (dt <= hold_tolerance) & (np.diff(rec.segment) == 0)
    if same.sum() < 3:
        return None
    d = rec.markers[1:][same] - rec.markers[:-1][same]  # (P, K, 3)
    d = d[np.all(np.isfinite(d), axis=-1)]
    if d.shape[0] < 3:
        return None
    # each coordinate difference has variance 2 sigma^2; 3-D RMS is sigma sqrt(3).  The
    # median absolute deviation ignores pairs where the arm was still moving.
    sigma = MAD_TO_SIGMA * float(np.median(np.abs(d))) / math.sqrt(2.0)
    return float(sigma * math.sqrt(3.0))


def neighbour_noise_floor(rec: Recording, arm: ArmParams) -> float | None:
    """Noise from a recording without holds: along a straight stretch of the tension
    path (three consecutive samples whose tensions change linearly, to 0.5 N) the
    nominal model's error changes smoothly, so the second difference of the residual,
    ``r[k-1] - 2 r[k] + r[k+1]``, is noise only (variance 6 sigma^2 per coordinate,
    to first order in the step).  The median absolute deviation ignores the corners."""
    if rec.n_samples < 12:
        return None
    t = rec.model_inputs(arm) if arm.displacement_driven else np.maximum(rec.tensions, 0.0)
    pred = model_from_params(arm).markers(t, rec.marker_stations)
    r = rec.markers - pred
    straight = np.max(np.abs(t[:-2] - 2.0 * t[1:-1] + t[2:]), axis=1) <= 0.5
    d = (r[:-2] - 2.0 * r[1:-1] + r[2:])[straight]
    d = d[np.all(np.isfinite(d), axis=-1)]
    if d.size < 30:
        return None
    sigma = MAD_TO_SIGMA * float(np.median(np.abs(d))) / math.sqrt(6.0)
    return float(sigma * math.sqrt(3.0))


def estimate_tension_noise(tensions: np.ndarray) -> float:
    """Standard deviation (N) of the load cells' noise: the median over the channels of
    a robust scale of each channel's second differences, ``T[k-1] - 2 T[k] + T[k+1]``
    (variance ``6 sigma^2``; zero along a hold and along a linear ramp, so the median
    ignores the corners between them).  0 for tensions that repeat exactly."""
    t = np.asarray(tensions, dtype=float)
    if t.ndim != 2 or t.shape[0] < 3:
        return 0.0
    d2 = t[2:] - 2.0 * t[1:-1] + t[:-2]
    per_channel = MAD_TO_SIGMA * np.median(np.abs(d2), axis=0) / math.sqrt(6.0)
    return float(np.median(per_channel))


def reversal_dead_band(rec: Recording, arm: ArmParams) -> float:
    """The tension change (N) below which a recorded tension's wobble is noise, not a
    reversal of the tendon's motion (0 for an arm driven by displacement)."""
    if arm.displacement_driven:
        return 0.0
    return REVERSAL_DEAD_BAND_SIGMAS * estimate_tension_noise(rec.model_inputs(arm))


#: the median of a chi-square variable with two degrees of freedom (a 5-point quadratic
#: fit leaves 5 - 3 = 2 for the noise)
CHI2_2_MEDIAN = 2.0 * math.log(2.0)


@dataclass(frozen=True)
class NoiseFloor:
    """A noise floor measured from a recording, and how."""

    floor_m: float  # 3-D RMS of the marker noise
    method: str  # in words
    windows: int  # how many windows the estimate is the median over
    per_axis_m: tuple[float, ...]  # the noise's standard deviation per coordinate
    second_differences_m: float | None  # the same from second differences (a check)

    def to_dict(self) -> dict[str, Any]:
        return {"floor_m": self.floor_m, "method": self.method, "windows": self.windows,
                "per_axis_m": list(self.per_axis_m),
                "second_differences_m": self.second_differences_m}


def local_fit_noise_floor(residual: np.ndarray, groups: np.ndarray | None = None,
                          window: int = 5, min_windows: int = 30) -> NoiseFloor | None:
    """The marker noise of a recording without holds, from the scatter of a model's
    residual about a local smooth fit along time.

    ``residual`` (T, K, 3) or (T, 3): measured minus predicted markers in time order
    (any model whose error changes smoothly along a motion: the calibrated one);
    ``groups`` (T,): the pattern of every sample (a window never spans two patterns:
    between them the arm may jump).  In every ``window`` consecutive samples of one
    pattern a quadratic in the sample index is fitted to each coordinate; its residual
    sum of squares is ``sigma^2`` times a chi-square variable with ``window - 3`` degrees
    of freedom, so the median over windows, divided by that distribution's median, is a
    robust ``sigma^2`` (a window over a corner of the motion is an outlier the median
    ignores).  Returned as the 3-D RMS ``sigma sqrt(3)`` (per coordinate summed over the
    axes), with the second-difference estimate beside it.  None with fewer than
    ``min_windows`` windows."""
    r = np.asarray(residual, dtype=float)
    if r.ndim == 2:
        r = r[:, None, :]
    n = r.shape[0]
    if window != 5:
        raise ValueError("window: only 5 samples are implemented")
    g = np.zeros(n, dtype=int) if groups is None else np.asarray(groups)
    if n < window:
        return None
    starts = np.arange(n - window + 1)
    same = np.all(g[starts[:, None] + np.arange(window)] == g[starts, None], axis=1)
    x = np.arange(window, dtype=float) - (window - 1) / 2.0
    A = np.vander(x, 3)
    # the residual-forming matrix of the quadratic fit: I - A (A^T A)^-1 A^T
    M = np.eye(window) - A @ np.linalg.solve(A.T @ A, A.T)
    win = r[starts[same, None] + np.arange(window)]  # (W, window, K, 3)
    ssr = np.einsum("ij,wjka->wika", M, win)
    ssr = np.sum(ssr ** 2, axis=1)  # (W, K, 3)
    ok = np.all(np.isfinite(ssr), axis=-1)
    if ok.sum() < min_windows:
        return None
    per_axis = np.sqrt(np.median(ssr[ok], axis=0) / CHI2_2_MEDIAN)  # (3,)
    floor = float(np.sqrt(np.sum(per_axis ** 2)))
    d2 = r[:-2] - 2.0 * r[1:-1] + r[2:]
    in_one = (g[:-2] == g[1:-1]) & (g[1:-1] == g[2:])
    d2 = d2[in_one][np.all(np.isfinite(d2[in_one]), axis=-1)]
    second = None
    if d2.shape[0] >= min_windows:
        s = MAD_TO_SIGMA * np.median(np.abs(d2), axis=0) / math.sqrt(6.0)
        second = float(np.sqrt(np.sum(s ** 2)))
    method = (f"scatter of the residual about a quadratic fitted along time to every "
              f"{window} consecutive samples of one pattern ({int(ok.sum())} windows; median "
              f"of the residual sum of squares over its chi-square(2) median)")
    return NoiseFloor(floor, method, int(ok.sum()), tuple(float(v) for v in per_axis), second)
