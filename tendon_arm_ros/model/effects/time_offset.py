"""A time offset between the actuation stream and the motion capture."""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from types import MappingProxyType
from typing import Any

import numpy as np

from ..params import ArmParams
from .base import Block, Effect, Getter, Key, Parameter, Truth, loguniform
from .terms import InputTerm, Terms


class TimeOffsetError(ValueError):
    """A time shift asked for without the samples' times, or with times that cannot be
    read (wrong length, not finite)."""


def shift_in_time(x: np.ndarray, time: np.ndarray, shift: float) -> np.ndarray:
    """``x`` (T, m) as it was at ``time - shift`` (T,): linear interpolation along the
    recording's time, held at its ends.  A recording whose time goes back (two
    recordings appended) is read as runs, each interpolated within itself."""
    t = np.asarray(time, dtype=float).reshape(-1)
    if t.shape[0] != x.shape[0]:
        raise TimeOffsetError(f"time_offset: {t.shape[0]} times for {x.shape[0]} samples")
    if not np.all(np.isfinite(t)):
        raise TimeOffsetError("time_offset: the samples' times must be finite")
    out = np.empty_like(x, dtype=float)
    cuts = np.concatenate([[0], np.flatnonzero(np.diff(t) < 0) + 1, [t.size]])
    for a, b in itertools.pairwise(cuts):
        tt = t[a:b]
        for c in range(x.shape[1]):
            out[a:b, c] = np.interp(tt - shift, tt, x[a:b, c])
    return out


class TimeShift(InputTerm):
    """The arm at measurement time ``t`` had the inputs recorded at ``t - delay``."""

    needs_time = True

    def __init__(self, delay: float) -> None:
        self.delay = float(delay)

    def apply(self, x, previous=None, *, displacement=False, series_stiffness=None, time=None):
        if time is None:
            raise TimeOffsetError(
                f"time_offset: a delay of {self.delay:g} s needs the samples' times (pass "
                "time=...: the recording's time column)")
        return shift_in_time(np.atleast_2d(x), time, self.delay).reshape(np.shape(x)), None

    def report(self, true, *, displacement=False, time=None):
        if time is None:
            raise TimeOffsetError(f"time_offset: a delay of {self.delay:g} s needs the "
                                  "samples' times")
        return shift_in_time(np.atleast_2d(true), time, -self.delay).reshape(np.shape(true))


class TimeOffset(Effect):
    name = "time_offset"
    short = "the actuation stream shifted against the capture"
    keys = (Key("delay", 1, "s", "the markers at time t show the arm with the inputs "
                                 "recorded at t - delay (> 0: the capture lags)"),)
    summary = ("a time offset between the actuation stream and the motion capture (s): the "
               "two streams' clocks or their latencies differ")
    signature = ("residuals along the direction of motion while the inputs change, growing "
                 "with their speed and vanishing at holds; loading and unloading err in "
                 "opposite directions")
    assumption = "the recorded inputs and markers are simultaneous"
    separates = MappingProxyType({
        "friction": (
            "the same path driven at two speeds and with holds: a time offset's loop grows "
            "with the speed and closes at a hold, friction's stays at a hold"),
        "backlash": (
            "the same path driven at two speeds and with holds: a time offset closes at a "
            "hold, a dead band does not"),
        "servo_play": (
            "the same path driven at two speeds and with holds: a time offset closes at a "
            "hold, a play does not"),
    })
    headline = "time offset {delay_ms} ms"
    history = True
    mechanical = False
    reading = True
    needs_time = True
    planned = False
    prover_group, prover_rank = "actuation", 3

    def read(self, get: Getter, body: Mapping[str, Any], n: int, where: str) -> dict[str, Any]:
        return {"delay": float(get("delay")[0])}

    def contribute(self, values: Mapping[str, Any], terms: Terms) -> None:
        if values["delay"] != 0.0:
            terms.recording.append(TimeShift(values["delay"]))

    def parameters(self, arm: ArmParams) -> list[Parameter]:
        return [Parameter("delay", "s", 0.0, (-5.0, 5.0), (-1.0, 1.0), 0.01)]

    def to_block(self, arm: ArmParams, x: np.ndarray) -> Block:
        return {"delay": float(x[0])}

    def describe_fields(self, arm: ArmParams, entry: Block) -> dict[str, str]:
        return {"delay_ms": f"{1e3 * float(entry['delay']):.3g}"}

    def conceal(self, arm: ArmParams, rng: np.random.Generator, truth: Truth) -> None:
        delay = float(rng.choice([-1.0, 1.0])) * loguniform(rng, 0.02, 0.6)
        truth.block[self.name] = {"delay": delay}
        truth.recover["delay"] = delay


EFFECT = TimeOffset()
