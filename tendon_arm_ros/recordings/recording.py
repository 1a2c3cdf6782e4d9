"""The recording data model: tensions and measured marker positions in time order, and
what a reader skipped (:class:`SkipReport`).  Formats are in the sibling modules."""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np

from ..interfaces import FRAME_ID as FRAME_ID  # re-exported for the formats
from ..interfaces import JOINT_NAMES

N_TENSIONS = len(JOINT_NAMES)
TENSION_COLUMNS = tuple(f"t_{name[len('tendon_'):]}" for name in JOINT_NAMES)
# a load cell with a negative bias reads a few newtons below zero when its tendon is
# slack: such readings are data (load_cell_bias explains them); lower ones are not
NEGATIVE_READING_LIMIT = 20.0  # N
DISPLACEMENT_COLUMNS = tuple(f"q_{name[len('tendon_'):]}" for name in JOINT_NAMES)


class RecordingError(ValueError):
    """A recording file is unusable; the message names the file, where, and what."""


@dataclass
class SkipReport:
    """How many samples (rows or messages) a reader skipped, and why."""

    counts: Counter = field(default_factory=Counter)
    examples: dict[str, str] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)  # data read but not used, not samples lost
    adjusted: Counter = field(default_factory=Counter)  # values kept after a stated change

    def add(self, reason: str, where: str = "", n: int = 1) -> None:
        self.counts[reason] += n
        if where and reason not in self.examples:
            self.examples[reason] = where

    @property
    def total(self) -> int:
        return int(sum(self.counts.values()))

    def __bool__(self) -> bool:
        return self.total > 0

    def summary(self) -> str:
        kept = "".join(f"; {n} {reason}" for reason, n in self.adjusted.most_common())
        if not self.total:
            return "no samples skipped" + kept
        parts = []
        for reason, n in self.counts.most_common():
            ex = self.examples.get(reason)
            parts.append(f"{n} {reason}" + (f" (first: {ex})" if ex else ""))
        return f"{self.total} skipped: " + "; ".join(parts) + kept

    def to_dict(self) -> dict[str, object]:
        return {"total": self.total, "reasons": dict(self.counts), "first": dict(self.examples),
                "notes": list(self.notes), "adjusted": dict(self.adjusted)}


def station_percent(fraction: float) -> int:
    return round(float(fraction) * 100.0)


@dataclass
class Recording:
    """Tensions and measured marker positions over time.

    ``time`` (T,) s, increasing; ``tensions`` (T, 9) N, positive, order
    ``tendon_1_1 … tendon_3_3``; ``marker_stations`` (K, 2) rows of (section
    1-based, fraction of that section in (0, 1]); ``markers`` (T, K, 3) m in
    ``tendon_arm_base``, NaN where a marker was not seen.  ``segment`` is the
    optional (T,) integer id of the excitation-schedule segment (pose) each
    sample belongs to; ``skipped`` says what the reader left out and why.
    """

    time: np.ndarray
    tensions: np.ndarray
    marker_stations: np.ndarray
    markers: np.ndarray
    metadata: dict[str, str] = field(default_factory=dict)
    source: str = "<memory>"
    segment: np.ndarray | None = None
    skipped: SkipReport = field(default_factory=SkipReport)
    displacements: np.ndarray | None = None  # (T, 9) m, positive = pulled in

    def __post_init__(self) -> None:
        self.time = np.asarray(self.time, dtype=float).reshape(-1)
        self.tensions = np.asarray(self.tensions, dtype=float)
        self.marker_stations = np.asarray(self.marker_stations, dtype=float).reshape(-1, 2)
        self.markers = np.asarray(self.markers, dtype=float)
        T, K = self.time.shape[0], self.marker_stations.shape[0]
        where = self.source
        # nine tendons (three sections) by default; an arm of n sections has 3n
        if self.tensions.ndim != 2 or self.tensions.shape[0] != T \
                or self.tensions.shape[1] % 3 or self.tensions.shape[1] == 0:
            raise RecordingError(f"{where}: tensions must be ({T}, {N_TENSIONS}) (or ({T}, "
                                 f"3n) for an arm of n sections), got {self.tensions.shape}")
        if self.markers.shape != (T, K, 3):
            raise RecordingError(f"{where}: markers must be ({T}, {K}, 3), "
                                 f"got {self.markers.shape}")
        for sec, frac in self.marker_stations:
            if sec != int(sec) or sec < 1 or not 0.0 < frac <= 1.0:
                raise RecordingError(f"{where}: unknown marker station ({sec:g}, {frac:g}); "
                                     "need section >= 1 and fraction in (0, 1]")
        names = self.marker_names
        if len(set(names)) != len(names):
            raise RecordingError(f"{where}: duplicate marker stations {names}")
        if self.segment is not None:
            self.segment = np.asarray(self.segment).astype(int).reshape(-1)
            if self.segment.shape != (T,):
                raise RecordingError(f"{where}: segment must have {T} entries, "
                                     f"got {self.segment.shape}")
        if self.displacements is not None:
            self.displacements = np.asarray(self.displacements, dtype=float)
            if self.displacements.shape != self.tensions.shape:
                raise RecordingError(f"{where}: displacements must be "
                                     f"{self.tensions.shape} like the tensions, "
                                     f"got {self.displacements.shape}")
        self.metadata = {str(k): str(v) for k, v in dict(self.metadata).items()}

    def model_inputs(self, arm) -> np.ndarray:
        """What the arm's model takes: the displacements for a displacement-driven arm
        (``arm.displacement_driven``), else the tensions."""
        if getattr(arm, "displacement_driven", False):
            if self.displacements is None:
                raise RecordingError(f"{self.source}: the arm {arm.source} is driven by "
                                     "displacement but the recording has no q_* columns")
            return self.displacements
        return self.tensions

    @property
    def n_samples(self) -> int:
        return int(self.time.shape[0])

    @property
    def n_markers(self) -> int:
        return int(self.marker_stations.shape[0])

    @property
    def marker_names(self) -> list[str]:
        """``m_<section>_<percent>`` per marker (``m_3_100`` is the tip of a 3-section arm)."""
        return [f"m_{int(s)}_{station_percent(f)}" for s, f in self.marker_stations]

    def tip_index(self, n_sections: int = 3) -> int | None:
        """Index of the tip marker (station (n_sections, 1.0)), or None."""
        for k, (s, f) in enumerate(self.marker_stations):
            if int(s) == n_sections and abs(f - 1.0) < 1e-9:
                return k
        return None

    def pose_groups(self, n_blocks: int = 10) -> np.ndarray:
        """An integer group id per sample, for hold-out by groups of poses.

        The schedule's ``segment`` ids when the recording has them (repeated cycles
        of one pose share a group, so a held-out group is a pose never seen in
        training); otherwise ``n_blocks`` contiguous blocks in time (neighbouring
        samples are correlated through friction and motion, so they go together).
        """
        if self.segment is not None:
            _, ids = np.unique(self.segment, return_inverse=True)
            return ids.astype(int)
        T = self.n_samples
        n = max(1, min(int(n_blocks), T))
        return np.minimum((np.arange(T) * n) // max(T, 1), n - 1).astype(int)

    def select(self, mask: np.ndarray | Iterable[int]) -> Recording:
        """A recording with only the samples in ``mask`` (boolean (T,) or indices)."""
        idx = np.asarray(mask)
        if idx.dtype == bool:
            if idx.shape != (self.n_samples,):
                raise RecordingError(f"{self.source}: mask must have {self.n_samples} entries")
            idx = np.flatnonzero(idx)
        idx = idx.astype(int)
        return Recording(
            time=self.time[idx], tensions=self.tensions[idx],
            marker_stations=self.marker_stations.copy(), markers=self.markers[idx],
            metadata=dict(self.metadata), source=self.source,
            segment=None if self.segment is None else self.segment[idx],
            skipped=self.skipped,
            displacements=None if self.displacements is None else self.displacements[idx],
        )

    def settled(self, settle: float) -> np.ndarray:
        """(T,) True for samples at least ``settle`` s after the start of their schedule
        segment (the ramp into a pose and the motion after it are left out).  Without
        segments every sample is kept."""
        if self.segment is None or settle <= 0:
            return np.ones(self.n_samples, dtype=bool)
        change = np.concatenate([[True], self.segment[1:] != self.segment[:-1]])
        start = np.maximum.accumulate(np.where(change, np.arange(self.n_samples), 0))
        return (self.time - self.time[start]) >= settle

    def visible(self) -> np.ndarray:
        """(T, K) True where the marker was seen (all three coordinates finite)."""
        return np.all(np.isfinite(self.markers), axis=2)


def concatenate(recordings: Sequence[Recording], source: str = "<concatenated>") -> Recording:
    """One recording of several sessions of the same arm, in the order given (their times
    must increase across them: the sessions of one run, one after the other).

    Every part must have the same marker stations and ``segment`` ids; each part's ids are
    offset past the previous parts', so no pose group spans two sessions.  Friction and
    backlash read the history across the joins as one session (the arm was not reset in
    between)."""
    parts = list(recordings)
    if not parts:
        raise RecordingError(f"{source}: nothing to concatenate")
    first = parts[0]
    offset = 0
    segments = []
    for k, rec in enumerate(parts):
        if not np.array_equal(rec.marker_stations, first.marker_stations):
            raise RecordingError(f"{source}: {rec.source} has marker stations "
                                 f"{rec.marker_names}, {first.source} has {first.marker_names}")
        if rec.segment is None:
            raise RecordingError(f"{source}: {rec.source} has no segment ids (give it pose "
                                 "groups first, e.g. blocks of time)")
        if (rec.displacements is None) != (first.displacements is None):
            raise RecordingError(f"{source}: {rec.source} and {first.source} differ in "
                                 "having displacements")
        if k and rec.n_samples and parts[k - 1].n_samples and \
                rec.time[0] <= parts[k - 1].time[-1]:
            raise RecordingError(f"{source}: {rec.source} starts at {rec.time[0]:.3f} s, "
                                 f"before {parts[k - 1].source} ends "
                                 f"({parts[k - 1].time[-1]:.3f} s)")
        ids = rec.segment - (rec.segment.min() if rec.n_samples else 0) + offset
        segments.append(ids)
        offset = int(ids.max()) + 1 if rec.n_samples else offset
    skipped = SkipReport()
    for rec in parts:
        for reason, n in rec.skipped.counts.items():
            skipped.add(f"{rec.source}: {reason}", rec.skipped.examples.get(reason, ""), n)
        for reason, n in rec.skipped.adjusted.items():
            skipped.adjusted[f"{rec.source}: {reason}"] += n
        skipped.notes.extend(f"{rec.source}: {note}" for note in rec.skipped.notes)
    return Recording(
        time=np.concatenate([r.time for r in parts]),
        tensions=np.concatenate([r.tensions for r in parts]),
        marker_stations=first.marker_stations.copy(),
        markers=np.concatenate([r.markers for r in parts]),
        metadata={**first.metadata, "concatenated": ", ".join(r.source for r in parts)},
        source=source, segment=np.concatenate(segments), skipped=skipped,
        displacements=None if first.displacements is None else
        np.concatenate([r.displacements for r in parts]))


def time_blocks(rec: Recording, seconds: float) -> Recording:
    """``rec`` with a segment id per ``seconds`` of time (pose groups for a recording
    without holds: neighbouring samples are correlated, so they are held out together)."""
    if not seconds > 0:
        raise ValueError(f"seconds must be > 0, got {seconds!r}")
    t0 = rec.time[0] if rec.n_samples else 0.0
    out = rec.select(np.arange(rec.n_samples))
    # a stamp on a block boundary belongs to the block it starts (epoch stamps in float
    # seconds carry ~1e-7 s of rounding)
    out.segment = np.floor((rec.time - t0) / seconds + 1e-5).astype(int)
    return out
