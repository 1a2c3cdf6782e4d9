"""Which way each tendon slides through its spacers: the direction friction acts in.

A tendon being pulled in (toward its motor) loses tension along its path like a rope on
a capstan, ``exp(-mu Theta)``; one being paid out gains it.  The direction is read from
the tendon's history, in one rule for every model that has friction (the Cosserat
simulator, the augmented model, the simulated device): +1 (pulled in) while its signal
(the tension, or minus the path length) rises, -1 (paid out) while it falls; a change of
at most ``dead_band`` since the direction was last decided keeps it (a pause, or a
wobble smaller than the dead band, is no reversal); the first sample counts as pulled in
(tendons are tensioned from slack).
"""

from __future__ import annotations

import numpy as np

#: a change this small is arithmetic rounding, not a reversal (a pose computed twice may
#: differ by 1e-14 N), whatever the dead band
ROUNDING_BAND = 1e-9


class PullDirection:
    """The pull direction of each tendon along a history fed in pieces (streaming).

    ``update`` takes the next samples (T, n) or one sample (n,) and returns their
    directions in the same shape; the state carries over between calls.
    """

    def __init__(self, dead_band: float = 0.0) -> None:
        if not dead_band >= 0.0:
            raise ValueError(f"dead_band must be >= 0, got {dead_band!r}")
        self.dead_band = float(dead_band)
        self._band = max(self.dead_band, ROUNDING_BAND)
        self.direction: np.ndarray | None = None  # +1 / -1 per tendon
        self.reference: np.ndarray | None = None  # the signal when it was last decided

    def update(self, signal: np.ndarray) -> np.ndarray:
        s = np.asarray(signal, dtype=float)
        rows = np.atleast_2d(s)
        out = np.empty_like(rows)
        for k, row in enumerate(rows):
            if self.reference is None:
                self.reference, self.direction = row.copy(), np.ones_like(row)
            else:
                change = row - self.reference
                moved = np.abs(change) > self._band
                self.direction = np.where(moved, np.sign(change), self.direction)
                self.reference = np.where(moved, row, self.reference)
            out[k] = self.direction
        return out.reshape(s.shape)


def pull_direction(signal: np.ndarray, dead_band: float = 0.0) -> np.ndarray:
    """+1 (pulled in) / -1 (paid out) for every sample of a whole history ``signal``
    (T, n), by the rule of this module."""
    return PullDirection(dead_band).update(signal)


#: the smallest tension (N) whose logarithm the stick state reads: a slack tendon carries
#: no friction, and its state must not swing on the logarithm of a rounding-level tension
STICK_TENSION_FLOOR_N = 0.1
#: the smallest wrap (rad) the stick band is computed for: a straight tendon slides at once
STICK_WRAP_FLOOR_RAD = 1e-3


class StickSlipState:
    """The friction state of each tendon along a tension history: a capstan that sticks
    before it slides.  One rule for every model with tension-driven friction (the
    Cosserat simulator's sequences, the simulated device's plant, the augmented model).

    The tension a tendon passes to its distal sections is ``T exp(-s mu Theta)`` with
    ``s`` in [-1, 1]: ``s = +1`` while it slides toward its motor (pulled in), ``-1``
    while it slides out, and in between it sticks in its spacers.  While it sticks the
    distal tension holds, so ``s`` moves by ``d ln T / (mu Theta)`` as the motor-side
    tension ``T`` changes; it slides again once ``T`` has moved through the band's width,
    ``2 mu Theta T``.  A wobble of the motor's tension loop (a few 0.01 N) therefore
    moves the distal tension by the same few 0.01 N, never by the whole band, whereas a
    +-1 direction (:class:`PullDirection`) flips the whole band on any change above its
    dead band.  Along a monotone history ``s`` is +-1, the rule of
    :class:`PullDirection`.

    ``dead_band`` (N) filters a *measured* tension first (a play of that half-width:
    load-cell noise below it moves nothing), for models that read recorded tensions.
    ``update(tensions, wrap)`` takes the next samples (T, n) or one sample (n,) and each
    tendon's wrap ``Theta`` (rad) at them, in the same shape; the state carries over
    between calls.  The first sample counts as pulled in (tensioned from slack).
    """

    def __init__(self, coefficient: float, dead_band: float = 0.0) -> None:
        if not coefficient >= 0.0:
            raise ValueError(f"coefficient must be >= 0, got {coefficient!r}")
        if not dead_band >= 0.0:
            raise ValueError(f"dead_band must be >= 0, got {dead_band!r}")
        self.coefficient = float(coefficient)
        self.dead_band = float(dead_band)
        self.state: np.ndarray | None = None  # s per tendon, in [-1, 1]
        self._reference: np.ndarray | None = None  # the tension after the noise play
        self._log_tension: np.ndarray | None = None

    def update(self, tensions: np.ndarray, wrap: np.ndarray) -> np.ndarray:
        t = np.asarray(tensions, dtype=float)
        rows = np.atleast_2d(t)
        wraps = np.broadcast_to(np.atleast_2d(np.asarray(wrap, dtype=float)), rows.shape)
        out = np.empty_like(rows)
        db = self.dead_band
        for k in range(rows.shape[0]):
            x = rows[k]
            if self.state is None or self._reference is None or self._log_tension is None:
                self._reference = x.copy()
                self._log_tension = np.log(np.maximum(x, STICK_TENSION_FLOOR_N))
                self.state = np.ones_like(x)
            else:
                if db > 0.0:
                    self._reference = np.clip(self._reference, x - db, x + db)
                else:
                    self._reference = x
                log_t = np.log(np.maximum(self._reference, STICK_TENSION_FLOOR_N))
                if self.coefficient > 0.0:
                    band = self.coefficient * np.maximum(wraps[k], STICK_WRAP_FLOOR_RAD)
                    self.state = np.clip(self.state + (log_t - self._log_tension) / band,
                                         -1.0, 1.0)
                self._log_tension = log_t
            out[k] = self.state
        return out.reshape(t.shape)
