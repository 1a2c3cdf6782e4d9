"""Which samples the doctor reads: input checks, the settled half of every hold, the
held-out pose groups and the training rows every candidate is fitted on."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ...model.augmented import parse_effects
from ...model.params import ArmParams
from ...recordings import NEGATIVE_READING_LIMIT, Recording

# a schedule segment holds when its tensions drift by at most this fraction of the median
# step between poses over its second half
HOLD_DRIFT_FRACTION = 0.05


class DiagnosisError(ValueError):
    """The recording or arm cannot be diagnosed; the message says why."""


def check_inputs(rec: Any, arm: Any) -> None:
    """Raise :class:`DiagnosisError` with the reason when ``rec`` cannot be diagnosed
    against ``arm``."""
    if not isinstance(arm, ArmParams):
        raise DiagnosisError(f"arm must be ArmParams (load_arm(path)), got {type(arm).__name__}")
    for attr in ("time", "tensions", "marker_stations", "markers"):
        if not hasattr(rec, attr):
            raise DiagnosisError(f"recording has no {attr!r}; read it with read_recording(path)")
    if rec.tensions.shape[1] != arm.n_tendons:
        raise DiagnosisError(f"{rec.source}: {rec.tensions.shape[1]} tensions per sample but the "
                             f"arm {arm.source} has {arm.n_tendons} tendons")
    bad = rec.marker_stations[:, 0] > arm.n_sections
    if bad.any():
        raise DiagnosisError(f"{rec.source}: marker station section "
                             f"{int(rec.marker_stations[bad][0, 0])} does not exist on the "
                             f"{arm.n_sections}-section arm {arm.source}")
    if arm.displacement_driven:  # the model's inputs are displacements (m, any sign)
        q = getattr(rec, "displacements", None)
        if q is None or not np.all(np.isfinite(q)):
            raise DiagnosisError(f"{rec.source}: the arm {arm.source} is driven by "
                                 "displacement: the recording needs finite q_* columns")
    if not np.all(np.isfinite(rec.tensions)):
        raise DiagnosisError(f"{rec.source}: tensions must be finite"
                             + (" (for a displacement-driven arm: the tensions its "
                                "calibrated model solves for, docs/real_data.md)"
                                if arm.displacement_driven else ""))
    if np.any(rec.tensions < -NEGATIVE_READING_LIMIT):
        raise DiagnosisError(f"{rec.source}: a tension reads {rec.tensions.min():.1f} N, more "
                             f"than {NEGATIVE_READING_LIMIT:g} N below zero: not a load-cell "
                             "offset")
    seen = rec.visible()
    if seen.sum() < 10:
        raise DiagnosisError(f"{rec.source}: only {int(seen.sum())} visible marker samples; "
                             "need at least 10 to diagnose")


def settled_samples(rec: Recording, min_run: int = 6,
                    hold_tolerance: float = 0.5) -> np.ndarray | None:
    """Mask of the samples in the second half of every run of one schedule segment,
    when the recording streams many samples per pose (a real session: the first half
    holds the ramp and the arm settling, which a static model cannot match).  None
    when the recording has no segments or only a few samples per pose."""
    if rec.segment is None or rec.n_samples < 2:
        return None
    starts = np.flatnonzero(np.concatenate([[True], np.diff(rec.segment) != 0]))
    lengths = np.diff(np.concatenate([starts, [rec.n_samples]]))
    if np.median(lengths) < min_run:
        return None
    keep = np.zeros(rec.n_samples, dtype=bool)
    drift, means = [], []
    for start, n in zip(starts, lengths, strict=True):
        keep[start + n // 2:start + n] = True
        second = rec.tensions[start + n // 2:start + n]
        means.append(second.mean(axis=0))
        if second.shape[0] >= 4:
            q = max(1, second.shape[0] // 4)
            drift.append(float(np.max(np.abs(second[-q:].mean(axis=0)
                                             - second[:q].mean(axis=0)))))
    # a segment is a pose only if its tensions hold still in its second half: their drift
    # between its first and last quarter is small against the steps between poses (a
    # real driver's tension loop is still creeping by a fraction of a newton there); a
    # path that keeps moving (no holds) drifts by a good part of a step and has nothing
    # to settle into
    change = np.max(np.abs(np.diff(np.array(means), axis=0)), axis=1) if len(means) > 1 \
        else np.zeros(0)
    step = float(np.median(change)) if change.size else 0.0
    if drift and np.median(drift) > max(hold_tolerance, HOLD_DRIFT_FRACTION * step):
        return None
    return keep


@dataclass(frozen=True)
class Samples:
    """The samples a diagnosis reads and how they are split."""

    recording: Recording  # what is diagnosed (the settled samples, when it holds poses)
    groups: np.ndarray  # (T,) pose group of every sample
    fit_rows: np.ndarray  # training rows, the same for every candidate
    test_rows: np.ndarray  # held-out rows: whole pose groups never seen in training
    warnings: tuple[str, ...]  # what was done to the recording, in words


def held_out_groups(rec: Recording, fraction: float, seed: int) -> np.ndarray:
    """(T,) mask of the samples of ``fraction`` of the pose groups, drawn at random."""
    groups = rec.pose_groups()
    ids = np.unique(groups)
    if ids.size < 4:
        raise DiagnosisError(f"{rec.source}: only {ids.size} pose groups; need >= 4 to hold "
                             "poses out (record more poses or add a segment column)")
    rng = np.random.default_rng(seed)
    n_out = max(1, round(fraction * ids.size))
    held = rng.choice(ids, size=n_out, replace=False)
    return np.isin(groups, held)


def draw_rows(rows: np.ndarray, at_most: int, seed: int) -> np.ndarray:
    """``rows``, or ``at_most`` of them drawn at random (sorted), when there are more."""
    if rows.size <= at_most:
        return rows
    rng = np.random.default_rng(seed)
    return np.sort(rng.choice(rows, at_most, replace=False))


def choose_samples(recording: Recording, arm: ArmParams, heldout: np.ndarray | None, *,
                   settle: bool, holdout_fraction: float, seed: int,
                   max_fit_samples: int) -> Samples:
    """Check the inputs, keep the settled samples (``settle``), split off the held-out
    pose groups (``heldout``: a given (T,) mask instead) and draw the training rows."""
    check_inputs(recording, arm)
    if heldout is not None:
        heldout = np.asarray(heldout, dtype=bool)
        if heldout.shape != (recording.n_samples,) or heldout.all() or not heldout.any():
            raise DiagnosisError(f"{recording.source}: heldout must be a boolean mask of "
                                 f"{recording.n_samples} samples with both kinds")
    warnings: list[str] = []
    settled = settled_samples(recording) if settle else None
    if settled is not None and settled.sum() >= 10:
        warnings.append(
            f"used the settled second half of every pose's samples ({int(settled.sum())} of "
            f"{recording.n_samples}); the rest are ramps and settling, which a static model "
            "does not describe")
        recording = recording.select(settled)
        heldout = None if heldout is None else heldout[settled]
    low = recording.tensions < 0
    if low.any():
        k = int(np.argmin(recording.tensions.min(axis=0)))
        warnings.append(
            f"{int(low.any(axis=1).sum())} samples report a tension below zero (lowest "
            f"{recording.tensions[:, k].min():.2f} N on {arm.joint_names[k]}): read as data "
            "(a load cell's bias; the nominal model takes them as slack)")
    parse_effects(arm.effects, arm.n_sections, arm.source)  # fail early on a bad block
    groups = recording.pose_groups()
    test = held_out_groups(recording, holdout_fraction, seed) if heldout is None else heldout
    rows = draw_rows(np.flatnonzero(~test), max_fit_samples, seed + 1)
    return Samples(recording, groups, rows, np.flatnonzero(test), tuple(warnings))
