"""The mismatch doctor: locate, explain, decide, model (docs/design.md §8).

:class:`Doctor` is an estimator in the scikit-learn style::

    doc = Doctor().fit(recording, arm)
    doc.diagnosis_.verdict          # 'gravity', ['gravity', 'friction'] or 'none'
    doc.diagnosis_.to_dict()        # the JSON of ``tendon-arm diagnose --json``
    doc.export("fitted_arm.yaml")   # an arm file with an ``effects:`` block
    doc.predict(tensions, stations) # markers of the accepted augmented model

What it does with a recording (time-ordered tensions and measured markers):

1. the baseline (the arm file as given) is evaluated and its residual located
   (:mod:`.locate`);
2. every candidate of the library (:mod:`.effects`) is fitted on *training*
   poses (bounded least squares), and scored on *held-out* poses: whole pose
   groups (``Recording.pose_groups``) are held out, so a held-out pose was never
   seen in training, not even in another cycle;
3. a candidate is accepted only if it clears every test: its held-out RMS is
   lower than the baseline's by ``min_gain`` and it explains at least
   ``min_explained`` of the baseline's held-out error variance *above the noise
   floor*; its information criterion (BIC on the training residuals) drops by
   more than ``ic_threshold``; every fitted parameter is physically plausible;
   and the baseline misses by more than ``noise_factor`` times the noise floor
   in the first place (else the verdict is ``none``);
4. forward selection, conditional on the current model: at every step every
   remaining candidate is scored against the current augmented model (a score /
   Lagrange-multiplier test from the residual Jacobian: the residual sum of squares
   one Gauss-Newton step over the current and the new parameters would remove), the
   best few are refitted jointly and the addition must clear the same tests against
   the model before it; a small beam over the first picks and a backward-elimination
   pass after every addition give a second look, so a near-tie at step one cannot
   lock out the true combination.  Every candidate and combination is scored on the
   same training rows with the same residual and criterion;
5. effects whose held-out fits are too close to call are reported as not
   identifiable on this data, with the experiment (from the library) that
   separates them; a final model that still misses by more than
   ``explain_factor`` times the noise floor is reported as partly explained, with
   what is left, where (the locator on the final residual) and what to record.

Parameter intervals are 95 % Wald intervals from the Jacobian with a covariance
that is robust to residuals correlated within a pose group and to a slightly
wrong model (the cluster "sandwich" estimator).

The doctor sees only the recording and the arm file it is given.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..model.augmented import EFFECT_NAMES, AugmentedModel, parse_effects
from ..model.factory import model_from_params
from ..model.params import ArmParams, ArmParamsError
from ..model.protocol import ArmModel
from .effects import EFFECTS, Effect, describe_parameters, effect
from .locate import locate
from .recordings import NEGATIVE_READING_LIMIT, Recording, RecordingError
from .uncertainty import Z95, covariance_from_information

DEFAULT_NOISE_FLOOR = 5e-4  # m (3-D), used only when the recording cannot tell
LOAD_EFFECTS = ("gravity", "tip_load")
SELECTIONS = ("conditional", "shortlist")
#: forward-difference step of the fits' Jacobian, as a fraction of each parameter's scale
#: (or of its value, when larger): large against the load fixed point's 1e-10 m stop,
#: small against the curvature of the fit over one scale
FD_STEP = 1e-4
#: the default relative uncertainty of the arm file's B and tendon radii
ARM_TOLERANCE = 0.005
#: a calibration that moves B or a radius by more than this many tolerances is refused
CALIBRATION_LIMIT = 3.0
BEAM_REACH = 1.25  # first picks within this factor of the best held-out RMS are followed
STATUSES = ("explained", "partly_explained", "not_explained", "within_noise")
#: the worst share of the held-out pose groups, pooled: a model whose error there is above
#: ``concentrated_factor`` times the noise floor still leaves something to explain, even
#: when the whole held-out RMS is near the floor (a mismatch confined to part of a
#: recording, e.g. the moving samples between its holds, is not hidden by the rest)
WORST_GROUP_SHARE = 0.25
#: effects that rescale what the arm file states within its tolerance (``arm_tolerance``:
#: B and the tendon radii; a load cell's gain trades against its tendon's radius): one
#: whose every fitted scale is within that tolerance of 1 explains the file's own
#: uncertainty, not missing physics
TOLERANCE_EFFECTS = ("stiffness", "routing_radius", "load_cell_gain")


class DiagnosisError(ValueError):
    """The recording or arm cannot be diagnosed; the message says why."""


@dataclass
class Finding:
    """One candidate (or combination) tried: its fit, scores and the decision."""

    effect: str | list[str]
    parameters: dict[str, float]
    intervals: dict[str, list[float]]
    train_rms_m: float
    heldout_rms_m: float
    delta_ic: float
    accepted: bool
    reason: str
    x: np.ndarray = field(default=None, repr=False)
    block: dict[str, Any] = field(default_factory=dict, repr=False)
    plausible: bool = True
    n_scalar: int = 0
    sol: Any = field(default=None, repr=False)
    rows: np.ndarray = field(default=None, repr=False)
    history: bool = False
    corr: np.ndarray = field(default=None, repr=False)  # parameter correlation (plain)
    worst_groups_rms_m: float = math.nan  # held-out RMS of the worst WORST_GROUP_SHARE
    within_tolerance: bool = False  # every scale within the arm file's tolerance
    arm: ArmParams | None = field(default=None, repr=False)  # calibrated (None: the file's)
    calibration: dict[str, list[float]] | None = None  # the nuisances' scales, if calibrated

    @property
    def names(self) -> list[str]:
        return [self.effect] if isinstance(self.effect, str) else list(self.effect)

    def to_dict(self) -> dict[str, Any]:
        return {"effect": self.effect, "parameters": self.parameters,
                "intervals": self.intervals, "train_rms_m": self.train_rms_m,
                "heldout_rms_m": self.heldout_rms_m, "delta_ic": self.delta_ic,
                "accepted": self.accepted, "reason": self.reason}


@dataclass
class Diagnosis:
    verdict: str | list[str]
    findings: list[Finding]
    baseline: dict[str, Any]
    final_model: dict[str, Any]
    location: dict[str, Any]
    noise_floor_m: float
    warnings: list[str]
    statement: str
    timing_s: float = 0.0
    status: str = "explained"  # one of STATUSES
    remaining: dict[str, Any] | None = None  # what the final model leaves (partly explained)

    def to_dict(self) -> dict[str, Any]:
        return {"verdict": self.verdict, "status": self.status, "remaining": self.remaining,
                "findings": [f.to_dict() for f in self.findings],
                "baseline": self.baseline, "final_model": self.final_model,
                "location": self.location, "noise_floor_m": self.noise_floor_m,
                "warnings": self.warnings, "statement": self.statement,
                "timing_s": self.timing_s}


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
    sigma = 1.482602218505602 * float(np.median(np.abs(d))) / math.sqrt(2.0)
    return float(sigma * math.sqrt(3.0))


#: a tension change of this many standard deviations of the load cells' noise reverses a
#: tendon's friction direction; a smaller one is noise (at 5 sigma a hold of a thousand
#: samples flips about once by chance, where no dead band flips it every other sample)
FRICTION_DEAD_BAND_SIGMAS = 5.0


def estimate_tension_noise(tensions: np.ndarray) -> float:
    """Standard deviation (N) of the load cells' noise: the median over the channels of
    a robust scale of each channel's second differences, ``T[k-1] - 2 T[k] + T[k+1]``
    (variance ``6 sigma^2``; zero along a hold and along a linear ramp, so the median
    ignores the corners between them).  0 for tensions that repeat exactly."""
    t = np.asarray(tensions, dtype=float)
    if t.ndim != 2 or t.shape[0] < 3:
        return 0.0
    d2 = t[2:] - 2.0 * t[1:-1] + t[:-2]
    per_channel = 1.482602218505602 * np.median(np.abs(d2), axis=0) / math.sqrt(6.0)
    return float(np.median(per_channel))


# a schedule segment holds when its tensions drift by at most this fraction of the median
# step between poses over its second half
HOLD_DRIFT_FRACTION = 0.05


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


def _check_inputs(rec: Any, arm: Any) -> None:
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


@dataclass(frozen=True)
class Rules:
    """The decision rules a candidate must clear against its reference model."""

    min_gain: float = 0.1  # held-out RMS at least this much lower (relative)
    min_explained: float = 0.3  # share of the reference's error variance above the noise
    ic_threshold: float = 10.0  # the information criterion must drop by more than this
    noise_factor: float = 1.25  # the reference must miss by more than this x the floor


def judge(heldout: float, ref_heldout: float, delta_ic: float, plausible: bool,
          implausible_reason: str, floor: float, rules: Rules) -> tuple[bool, str]:
    """Accept a candidate against its reference model only if it clears every gate;
    returns (accepted, reason), the reason listing every gate it fails."""
    excess = ref_heldout ** 2 - floor ** 2
    explained = (ref_heldout ** 2 - heldout ** 2) / excess if excess > 0 else 0.0
    gain = 1.0 - heldout / ref_heldout
    fails = []
    if ref_heldout <= rules.noise_factor * floor:
        fails.append(f"the reference model is already within {rules.noise_factor:g}x the "
                     f"noise floor ({ref_heldout * 1e3:.2f} vs {floor * 1e3:.2f} mm)")
    if gain < rules.min_gain:
        fails.append(f"held-out RMS improves by only {100 * gain:.0f} % "
                     f"(needs {100 * rules.min_gain:.0f} %)")
    if explained < rules.min_explained:
        fails.append(f"explains {100 * max(explained, 0):.0f} % of the error above the noise "
                     f"(needs {100 * rules.min_explained:.0f} %)")
    if delta_ic > -rules.ic_threshold:
        fails.append(f"information criterion changes by {delta_ic:+.1f} "
                     f"(needs < -{rules.ic_threshold:g})")
    if not plausible:
        fails.append(implausible_reason or "implausible fitted parameters")
    if fails:
        return False, "; ".join(fails)
    return True, ("clears every test: held-out RMS "
                  f"{ref_heldout * 1e3:.2f} -> {heldout * 1e3:.2f} mm "
                  f"({100 * gain:.0f} % lower, {100 * explained:.0f} % of the excess over "
                  f"noise), IC {delta_ic:+.1f}, parameters plausible")


def gravity_angles(tilt_x: float, tilt_y: float) -> tuple[float, float]:
    """Gravity direction ``(tilt_x, tilt_y, -1)`` as angles a person reads: the tilt
    from -z (0 hanging plumb, 90 lying) and the azimuth of the lean from +x toward +y,
    in degrees (-180, 180]."""
    return (math.degrees(math.atan(math.hypot(tilt_x, tilt_y))),
            math.degrees(math.atan2(tilt_y, tilt_x)))


def readable_gravity(f: Finding) -> None:
    """Replace the fit's ``tilt_x``/``tilt_y`` (a projection, unreadable with its
    interval) by ``tilt_deg`` in [0, 180] and ``azimuth_deg`` in (-180, 180], with 95 %
    intervals by the delta method that respect those ranges: a tilt interval reaching
    0 leaves the azimuth undetermined ([-180, 180]); an azimuth interval through +-180
    is written with lo > hi."""
    if "tilt_x" not in f.parameters:
        return
    tx, ty = f.parameters["tilt_x"], f.parameters["tilt_y"]
    hx = 0.5 * (f.intervals["tilt_x"][1] - f.intervals["tilt_x"][0]) / Z95
    hy = 0.5 * (f.intervals["tilt_y"][1] - f.intervals["tilt_y"][0]) / Z95
    names = list(f.parameters)
    rho_xy = 0.0
    if f.corr is not None and f.corr.shape[0] == len(names):
        rho_xy = float(f.corr[names.index("tilt_x"), names.index("tilt_y")])
    cov = np.array([[hx * hx, rho_xy * hx * hy], [rho_xy * hx * hy, hy * hy]])
    tilt, az = gravity_angles(tx, ty)
    rho = math.hypot(tx, ty)
    if rho > 1e-9 and np.all(np.isfinite(cov)):
        g_tilt = np.array([tx, ty]) / (rho * (1.0 + rho * rho))
        g_az = np.array([-ty, tx]) / (rho * rho)
        h_tilt = math.degrees(Z95 * math.sqrt(max(float(g_tilt @ cov @ g_tilt), 0.0)))
        h_az = math.degrees(Z95 * math.sqrt(max(float(g_az @ cov @ g_az), 0.0)))
    else:
        h_tilt = math.degrees(math.atan(Z95 * math.sqrt(max(hx * hx + hy * hy, 0.0)))) \
            if np.all(np.isfinite(cov)) else 180.0
        h_az = math.inf
    tilt_iv = [max(0.0, tilt - h_tilt), min(180.0, tilt + h_tilt)]
    if tilt_iv[0] <= 0.0 or not math.isfinite(h_az) or h_az >= 180.0:
        az_iv = [-180.0, 180.0]
    else:
        def wrap(a: float) -> float:
            return (a + 180.0) % 360.0 - 180.0
        az_iv = [wrap(az - h_az), wrap(az + h_az)]
    params, ints = {}, {}
    for k, v in f.parameters.items():
        if k == "tilt_x":
            params["tilt_deg"], ints["tilt_deg"] = tilt, tilt_iv
            params["azimuth_deg"], ints["azimuth_deg"] = az, az_iv
        elif k != "tilt_y":
            params[k], ints[k] = v, f.intervals[k]
    f.parameters, f.intervals = params, ints


def record_advice(loc: dict[str, Any], rec: Recording) -> str:
    """Which recording would expose what a model leaves, from where its residual is."""
    advice = []
    if rec.n_markers < 3:
        advice.append("markers at the end of every section and in the middle of the tip "
                      "section (3_50)")
    if loc.get("hysteresis_pairs", 0) and loc.get("hysteresis_m", 0.0) > 2 * (
            loc.get("noise_floor_m") or 0.0):
        advice.append("each tendon loaded and unloaded in small and large steps (friction "
                      "vs a dead band)")
    world = loc.get("world", {})
    if world.get("mean_share", 0.0) > 0.3:
        advice.append("the arm hanging and tilted, and poses that bend the tip section both "
                      "ways (loads and load-cell offsets)")
    share = {k: v for k, v in loc.get("bending_plane_share", {}).items() if math.isfinite(v)}
    if share and max(share, key=share.get) == "tangential":
        advice.append("plane sweeps of every section with a mid-section marker (offsets vs "
                      "helical routing)")
    if share and max(share, key=share.get) == "radial":
        advice.append("distal tendons loaded alone and tendons of one section one at a time "
                      "(coupling, radius, stiffness, gain)")
    if share and max(share, key=share.get) == "axial":
        advice.append("every tendon pulled together in steps (axial compliance)")
    if not advice:
        advice.append("repeated cycles with holds of several samples at more poses")
    return "; ".join(advice)


class Doctor:
    """Find the physics the arm file leaves out (see the module docstring).

    Parameters mirror the decision rules; the defaults are what ``tendon-arm
    diagnose`` uses.
    """

    def __init__(self, candidates: Sequence[str] | None = None, *,
                 holdout_fraction: float = 0.3, seed: int = 0, max_effects: int = 2,
                 min_gain: float = 0.1, min_explained: float = 0.3,
                 ic_threshold: float = 10.0, noise_factor: float = 1.25,
                 noise_floor_m: float | None = None, max_fit_samples: int | None = None,
                 max_load_fit_samples: int = 100, arm_tolerance: float = ARM_TOLERANCE,
                 extra_noise_factor: float = 1.5, settle: bool = True,
                 loss: str = "linear",
                 second_candidates: int = 3, progress: Callable[[str], None] | None = None,
                 selection: str = "conditional", beam_width: int = 3,
                 explain_factor: float = 1.5, concentrated_factor: float = 2.0) -> None:
        names = list(EFFECT_NAMES if candidates is None else candidates)
        for n in names:
            effect(n)
        self.candidates = names
        self.holdout_fraction = holdout_fraction
        self.seed = seed
        self.max_effects = max_effects
        self.min_gain = min_gain
        self.min_explained = min_explained
        self.ic_threshold = ic_threshold
        self.noise_factor = noise_factor
        self.noise_floor_m = noise_floor_m
        # one yardstick for every candidate: 200 training rows (the shortlist selection
        # used 400, and 100 for the load effects)
        self.max_fit_samples = max_fit_samples if max_fit_samples is not None else \
            (400 if selection == "shortlist" else 200)
        self.max_load_fit_samples = max_load_fit_samples
        if not (math.isfinite(arm_tolerance) and 0.0 <= arm_tolerance < 1.0):
            raise ValueError("arm_tolerance must be a relative uncertainty in [0, 1) "
                             f"(0.005: B and the tendon radii known to 0.5 %), got "
                             f"{arm_tolerance!r}")
        self.arm_tolerance = arm_tolerance
        self.extra_noise_factor = extra_noise_factor
        self.settle = settle
        self.loss = loss  # 'soft_l1' etc. for sessions with transients (scale: 3 sigma)
        self.second_candidates = second_candidates  # refits per step (both selections)
        self.progress = progress
        if selection not in SELECTIONS:
            raise ValueError(f"selection must be one of {', '.join(SELECTIONS)}, "
                             f"got {selection!r}")
        self.selection = selection  # 'shortlist': the selection before issue 11 (baseline)
        self.beam_width = beam_width
        self.explain_factor = explain_factor
        self.concentrated_factor = concentrated_factor

    # ------------------------------------------------------------------ helpers
    def _say(self, msg: str) -> None:
        if self.progress:
            self.progress(msg)

    def _split(self, rec: Recording) -> tuple[np.ndarray, np.ndarray]:
        groups = rec.pose_groups()
        ids = np.unique(groups)
        if ids.size < 4:
            raise DiagnosisError(f"{rec.source}: only {ids.size} pose groups; need >= 4 to hold "
                                 "poses out (record more poses or add a segment column)")
        rng = np.random.default_rng(self.seed)
        n_out = max(1, round(self.holdout_fraction * ids.size))
        held = rng.choice(ids, size=n_out, replace=False)
        test = np.isin(groups, held)
        return ~test, test

    def _predict_rows(self, block: dict[str, Any], rows: np.ndarray, history: bool,
                      arm: ArmParams | None = None) -> np.ndarray:
        arm = self.arm_ if arm is None else arm
        model = AugmentedModel(arm, {**dict(arm.effects), **block}, self._warm) \
            if block or arm.effects else model_from_params(arm)
        if self._unclipped and isinstance(model, AugmentedModel):
            model.clip_slack = False
        rec = self.recording_
        inputs = rec.model_inputs(arm)  # displacements for a displacement-driven arm
        if inputs is rec.tensions and not isinstance(model, AugmentedModel):
            # the nominal model reads a load cell's reading below zero as slack; the
            # augmented model takes the readings (its load-cell effects explain them)
            inputs = np.maximum(inputs, 0.0)
        if history:  # history effects need the whole sequence in time order
            return model.markers(inputs, rec.marker_stations)[rows]
        return model.markers(inputs[rows], rec.marker_stations)

    def _residuals(self, block: dict[str, Any], rows: np.ndarray, history: bool,
                   arm: ArmParams | None = None) -> np.ndarray:
        pred = self._predict_rows(block, rows, history, arm)
        r = pred - self.recording_.markers[rows]
        return np.where(np.isfinite(r), r, 0.0).reshape(-1)

    def _rms(self, block: dict[str, Any], rows: np.ndarray, history: bool,
             arm: ArmParams | None = None) -> float:
        pred = self._predict_rows(block, rows, history, arm)
        r = pred - self.recording_.markers[rows]
        seen = np.all(np.isfinite(r), axis=2)
        if not seen.any():
            return math.nan
        e2 = np.sum(r[seen] ** 2, axis=1)
        if self.loss != "linear":  # robust fits are scored robustly: the best 90 % of points
            e2 = np.sort(e2)[:max(1, int(0.9 * e2.size))]
        return float(np.sqrt(np.mean(e2)))

    def _blocks(self, effects: list[Effect], x: np.ndarray) -> dict[str, Any]:
        out, k = {}, 0
        for e in effects:
            n = len(e.parameters(self.arm_))
            out[e.name] = e.to_block(self.arm_, x[k:k + n])
            k += n
        if "friction" in out and self.friction_dead_band_ > 0:
            # the direction is read from the recorded (noisy) tensions: noise is no reversal
            out["friction"]["dead_band"] = self.friction_dead_band_
        return out

    # ------------------------------------------------------------------ fitting
    def _fit_effects(self, names: list[str], starts: list[np.ndarray] | None = None,
                     continuation: bool = False) -> Finding:
        from scipy.optimize import least_squares

        effects = [EFFECTS[n] for n in names]
        params = [p for e in effects for p in e.parameters(self.arm_)]
        history = any(e.history for e in effects)
        # load effects iterate the shape to a fixed point: fit them on fewer poses
        # one yardstick: every candidate on the same rows (the old shortlist selection
        # fitted the load effects on a lighter subset)
        rows = self.fit_rows_light_ if self.selection == "shortlist" and not history \
            and any(n in LOAD_EFFECTS for n in names) else self.fit_rows_
        lo = np.array([p.bounds[0] for p in params])
        hi = np.array([p.bounds[1] for p in params])
        scale = np.array([p.scale for p in params])
        x0_default = np.array([p.initial for p in params])
        if starts is None:
            starts = [x0_default]
        n_scalar = int(np.sum(self.recording_.visible()[rows])) * 3
        prior_sd = np.array([p.prior_sd or 0.0 for p in params])
        prior = np.flatnonzero(prior_sd > 0)
        sigma = self.noise_floor_ / math.sqrt(3.0)

        def fun(z: np.ndarray) -> np.ndarray:
            r = self._residuals(self._blocks(effects, z), rows, history)
            if prior.size:  # priors in units of the per-coordinate noise
                r = np.concatenate([r, sigma * (z[prior] - x0_default[prior])
                                    / prior_sd[prior]])
            return r

        last: dict[str, np.ndarray] = {}

        def fun_kept(z: np.ndarray) -> np.ndarray:
            last["z"], last["r"] = z.copy(), fun(z)
            return last["r"]

        def jac(z: np.ndarray) -> np.ndarray:
            # forward differences with a step set by each parameter's scale: scipy's
            # diff_step is relative to |x|, so a parameter at or near zero (a density on
            # its bound, a small bias or load) got a step of 1e-15 and a column of
            # rounding noise (a norm of 1160 where the derivative is 0.29): a collapsed
            # interval, a misleading score and a stalled fit
            r0 = last["r"] if "z" in last and np.array_equal(last["z"], z) else fun(z)
            h = FD_STEP * np.maximum(scale, np.abs(z))
            h = np.where(z + h <= hi, h, -h)  # inside the bounds
            J = np.empty((r0.size, z.size))
            for j in range(z.size):
                zj = z.copy()
                zj[j] += h[j]
                J[:, j] = (fun(zj) - r0) / h[j]
            return J

        def solve(x0: np.ndarray) -> Any:
            self._warm: dict = {}
            last.clear()
            # off a bound: trf's bound scaling stalls a start sitting on one
            x0 = np.clip(x0, lo + 0.2 * scale, hi - 0.2 * scale)
            try:
                return least_squares(fun_kept, x0, jac=jac, bounds=(lo, hi), x_scale=scale,
                                     method="trf", loss=self.loss, f_scale=3.0 * sigma,
                                     max_nfev=60 * (len(params) + 1),
                                     xtol=1e-10, ftol=1e-10)
            except (ArmParamsError, ValueError, FloatingPointError) as exc:
                self._say(f"  fit of {'+'.join(names)} failed from {x0}: {exc}")
                return None

        best = None
        for x0 in starts:
            sol = solve(x0)
            if sol is not None and (best is None or sol.cost < best.cost):
                best = sol
        if continuation and best is not None and "load_cell_bias" in names \
                and not self._unclipped \
                and self._slack_corrected(self._blocks(effects, best.x), rows):
            # the slack clip kinks the bias landscape (a tendon turns slack or taut as its
            # bias moves) into local minima; the smooth model (a corrected reading below
            # zero pulls) agrees with it at the truth and has no kinks: its minimum is one
            # more start (a continuation from the smooth problem to the clipped one)
            self._unclipped = True
            try:
                smooth = solve(best.x)
            finally:
                self._unclipped = False
            sol = solve(smooth.x) if smooth is not None else None
            if sol is not None and sol.cost < best.cost:
                best = sol
        if best is None:
            return Finding(names[0] if len(names) == 1 else names, {}, {}, math.nan, math.nan,
                           math.nan, False, "the fit failed (see the log)", plausible=False)
        x = best.x
        block = self._blocks(effects, x)
        n_data = best.fun.size - prior.size
        r_data = self._residuals(block, rows, history) if self.loss != "linear" \
            else best.fun[:n_data]
        rss = float(r_data @ r_data)
        train_rms = math.sqrt(rss / max(n_scalar / 3, 1))
        heldout = self._rms(block, self.test_rows_, history)
        ic = n_scalar * math.log(max(rss, 1e-300) / n_scalar) + len(params) * math.log(n_scalar)
        base_ic = self._baseline_ic(rows)
        self._last_corr = np.eye(len(params))
        intervals = self._intervals(best, rows, len(params))
        if "load_cell_bias" in names:
            intervals = np.maximum(intervals, self._slack_free_intervals(
                effects, best, rows, history, scale))
        par = {p.name: float(v) for p, v in zip(params, x, strict=True)}
        ints = {p.name: [float(v - h), float(v + h)]
                for p, v, h in zip(params, x, intervals, strict=True)}
        implausible = [p.name for p, v in zip(params, x, strict=True)
                       if not p.plausible[0] <= v <= p.plausible[1]]
        f = Finding(names[0] if len(names) == 1 else names, par, ints, train_rms, heldout,
                    ic - base_ic, False, "", x=x, block=block,
                    plausible=not implausible, n_scalar=n_scalar, sol=best, rows=rows,
                    history=history, corr=self._last_corr)
        if implausible:
            f.reason = f"implausible fitted value(s): {', '.join(implausible)}"
        within = self._within_tolerance(names, x)
        if within:
            f.plausible = False
            f.within_tolerance = len(within) == len(names)
            f.reason = "; ".join([f.reason] if f.reason else []) + (
                f"every fitted scale of {', '.join(within)} is within the arm file's "
                f"tolerance (1 +- {self.arm_tolerance:g}): the file's own uncertainty")
        return f

    def _slack_corrected(self, block: dict[str, Any], rows: np.ndarray) -> bool:
        """True when a load-cell correction makes some reading of ``rows`` a tension
        below zero (which the model clips: a slack tendon)."""
        bias = np.asarray(block.get("load_cell_bias", {}).get("bias", 0.0), dtype=float)
        gain = np.asarray(block.get("load_cell_gain", {}).get("gain", 1.0), dtype=float)
        return bool(np.any((self.recording_.tensions[rows] - bias) / gain < 0.0))

    def _baseline_ic(self, rows: np.ndarray) -> float:
        key = (rows.size, int(rows.sum()))
        if key not in self._baseline_ic_cache:
            r = self._residuals({}, rows, False)
            n = int(np.sum(self.recording_.visible()[rows])) * 3
            self._baseline_ic_cache[key] = n * math.log(max(float(r @ r), 1e-300) / n)
        return self._baseline_ic_cache[key]

    def _nuisance_arm(self, kinds: list[str], c: np.ndarray) -> ArmParams:
        """The arm file with B (one relative change per section) and the tendon radii
        (one per tendon) scaled by ``1 + c``, in the order of ``kinds``."""
        arm, n, k = self.arm_, self.arm_.n_sections, 0
        for kind in kinds:
            if kind == "B":
                scale = 1.0 + c[k:k + n]
                arm = arm.replace(
                    bending_stiffness=arm.bending_stiffness * scale,
                    segment_stiffness=tuple(sb * sc for sb, sc in zip(
                        arm.segment_stiffness, scale, strict=True)))
                k += n
            else:
                m = arm.n_tendons
                arm = arm.replace(tendon_radii=arm.tendon_radii
                                  * (1.0 + c[k:k + m]).reshape(n, -1))
                k += m
        return arm

    def _calibrate_nuisances(self, f: Finding) -> None:
        """Let the data correct the arm file within its tolerance, and give ``f``'s
        intervals the uncertainty that leaves.

        B and the tendon radii of every section are known to ``arm_tolerance`` (relative,
        one standard deviation): a Gaussian prior.  The selection holds them at the
        file's values; a nuisance error ``dc`` then moves the estimate by
        ``-(Je^T Je)^-1 Je^T Jc dc`` (prove trial 59: a non-constant curvature 5.7
        standard errors off over 8 noise draws, its cause the prover's 0.1 % errors in
        B and the radii).  So the chosen model is refitted jointly with them: one
        Gauss-Newton step of the prior-weighted joint problem from the selection's fit,
        halved until it lowers the joint cost, kept when the held-out poses do not get
        worse.  The intervals are the joint marginal (the statistical half-width plus
        what the nuisances add).  When the step is refused (or the fit is robust) the
        estimate stays and its interval carries the whole spread the tolerance causes
        in it, the conservative reading."""
        if f.sol is None or self.arm_tolerance <= 0:
            return
        arm, n = self.arm_, self.arm_.n_sections
        kinds = [k for k in ("B", "r") if not (k == "B" and "stiffness" in f.names)
                 and not (k == "r" and "routing_radius" in f.names)]
        if not kinds:
            return
        n_data = f.rows.size * self.recording_.n_markers * 3
        r_data = f.sol.fun[:n_data]
        step = 1e-4
        m = sum(n if kind == "B" else arm.n_tendons for kind in kinds)
        cols = []
        for j in range(m):
            c = np.zeros(m)
            c[j] = step
            cols.append((self._residuals(f.block, f.rows, f.history,
                                         self._nuisance_arm(kinds, c)) - r_data) / step)
        Jc = np.vstack([np.stack(cols, axis=1),
                        np.zeros((f.sol.fun.size - n_data, m))])  # the effects' prior rows
        Je, r0 = f.sol.jac, f.sol.fun
        p = Je.shape[1]
        sigma2 = max(float(r0 @ r0) / max(r0.size - p, 1), (self.noise_floor_ ** 2) / 3.0)
        tol = self.arm_tolerance
        J = np.concatenate([Je, Jc], axis=1)
        A = J.T @ J / sigma2
        A[p:, p:] += np.eye(m) / tol ** 2
        cov_joint = covariance_from_information(A)[:p, :p]
        cov_fixed = covariance_from_information(Je.T @ Je / sigma2)
        # what the nuisances add to the variance of the jointly fitted estimate
        extra_joint = np.maximum(np.diag(cov_joint) - np.diag(cov_fixed), 0.0)
        bounds = {q.name: q.bounds for n_ in f.names for q in EFFECTS[n_].parameters(arm)}
        names = list(f.parameters)
        lo = np.array([bounds.get(k, (-math.inf, math.inf))[0] for k in names])
        hi = np.array([bounds.get(k, (-math.inf, math.inf))[1] for k in names])
        # the statistical (cluster-robust) standard errors of the selection's fit
        stat = np.array([max(f.parameters[k] - f.intervals[k][0],
                             f.intervals[k][1] - f.parameters[k]) for k in names]) / Z95
        calibrated = self.loss == "linear" and self._joint_step(f, kinds, Je, Jc, r0, n_data,
                                                                sigma2, lo, hi)
        if calibrated:  # calibrated, or already at the joint fit's minimum
            extra = extra_joint
        else:
            sensitivity = covariance_from_information(Je.T @ Je) @ (Je.T @ Jc)  # (p, m)
            extra = np.maximum((tol ** 2) * np.sum(sensitivity ** 2, axis=1), extra_joint)
        for k, name in enumerate(names):
            v = f.parameters[name]
            half = Z95 * math.sqrt(stat[k] ** 2 + extra[k])
            if not math.isfinite(half):
                continue
            # an interval does not reach past what the parameter can be (a density < 0)
            f.intervals[name] = [float(max(v - half, min(lo[k], v))),
                                 float(min(v + half, max(hi[k], v)))]

    def _joint_step(self, f: Finding, kinds: list[str], Je: np.ndarray, Jc: np.ndarray,
                    r0: np.ndarray, n_data: int, sigma2: float, lo: np.ndarray,
                    hi: np.ndarray) -> bool:
        """One damped Gauss-Newton step of the joint fit (effects and nuisances, the
        nuisances' prior in the same units as the data).  On success ``f`` takes the
        step's values and the calibrated arm (``f.arm``).  True also when the step would
        gain less than one unit of chi-square: the selection's fit is then the joint
        fit's minimum already (the arm file is right within what the data tell)."""
        p, m, tol = Je.shape[1], Jc.shape[1], self.arm_tolerance
        sigma = math.sqrt(sigma2)
        M = np.block([[Je, Jc], [np.zeros((m, p)), (sigma / tol) * np.eye(m)]])
        b = -np.concatenate([r0, np.zeros(m)])
        delta = np.linalg.lstsq(M, b, rcond=None)[0]
        effects = [EFFECTS[n_] for n_ in f.names]
        cost0 = float(r0 @ r0)
        predicted = cost0 - float(np.sum((M @ delta - b) ** 2))
        if predicted < sigma2:  # less than one unit of chi-square to gain: nothing to move
            return True
        worst = float(np.max(np.abs(delta[p:])))
        if worst > CALIBRATION_LIMIT * tol:
            # the prior says 3 standard deviations are all but impossible: what pulls
            # B or a radius that far is physics the chosen model leaves out, not the file
            self._say(f"  calibration of B and the radii refused: the data pull them up to "
                      f"{100 * worst:.2f} % off the file ({worst / tol:.1f}x its tolerance)")
            return False
        for damping in (1.0, 0.5, 0.25):
            x1 = np.clip(f.x + damping * delta[:p], lo, hi)
            c1 = damping * delta[p:]
            arm1 = self._nuisance_arm(kinds, c1)
            block1 = self._blocks(effects, x1)
            try:
                r_data = self._residuals(block1, f.rows, f.history, arm1)
            except (ArmParamsError, ValueError, FloatingPointError):
                continue
            r_prior = r0[n_data:] + Je[n_data:] @ (x1 - f.x)  # the priors are linear
            cost1 = float(r_data @ r_data + r_prior @ r_prior) + sigma2 / tol ** 2 * float(c1 @ c1)
            if not cost1 < cost0:
                continue
            held = self._rms(block1, self.test_rows_, f.history, arm1)
            if not held <= f.heldout_rms_m * (1.0 + 1e-3):
                self._say(f"  calibration of B and the radii refused: held-out "
                          f"{f.heldout_rms_m * 1e3:.3f} -> {held * 1e3:.3f} mm")
                return False
            self._say(f"  B and the radii calibrated (RMS "
                      f"change {100 * math.sqrt(float(np.mean(c1 ** 2))):.3f} %): held-out "
                      f"{f.heldout_rms_m * 1e3:.3f} -> {held * 1e3:.3f} mm")
            f.x, f.block, f.heldout_rms_m = x1, block1, held
            f.train_rms_m = math.sqrt(float(r_data @ r_data) / max(r_data.size / 3, 1))
            f.parameters = {k: float(v) for k, v in zip(f.parameters, x1, strict=True)}
            f.arm, f.worst_groups_rms_m = arm1, math.nan
            f.calibration = self._calibration_summary(kinds, c1)
            return True
        return False

    def _calibration_summary(self, kinds: list[str], c: np.ndarray) -> dict[str, list[float]]:
        n, k, out = self.arm_.n_sections, 0, {}
        for kind in kinds:
            size = n if kind == "B" else self.arm_.n_tendons
            key = "bending_stiffness_scale" if kind == "B" else "tendon_radius_scale"
            out[key] = [float(1.0 + v) for v in c[k:k + size]]
            k += size
        return out

    def _slack_free_intervals(self, effects: list[Effect], sol: Any, rows: np.ndarray,
                              history: bool, scale: np.ndarray) -> np.ndarray:
        """Half-widths from the Jacobian of the smooth model (a corrected reading below
        zero pulls negatively instead of going slack).  A fit of load-cell biases can
        settle where a tendon's corrected tension is exactly zero: there the slack clip
        is a kink whose one-sided slope pins a direction the bending cannot see (equal
        biases on a section's three tendons), and the Wald interval comes out far too
        narrow.  The smooth model's slope is the one of the side the data do not pin."""
        x = sol.x
        self._unclipped = True
        try:
            r0 = self._residuals(self._blocks(effects, x), rows, history)
            cols = []
            for k in range(x.size):
                h = 1e-4 * scale[k]
                z = x.copy()
                z[k] += h
                cols.append((self._residuals(self._blocks(effects, z), rows, history) - r0) / h)
        finally:
            self._unclipped = False
        J = np.stack(cols, axis=1)
        n_prior = sol.fun.size - r0.size
        if n_prior:
            J = np.vstack([J, sol.jac[r0.size:]])
        smooth = type(sol)(x=x, fun=np.concatenate([r0, sol.fun[r0.size:]]), jac=J)
        return self._intervals(smooth, rows, x.size)

    def _intervals(self, sol: Any, rows: np.ndarray, p: int) -> np.ndarray:
        """95 % half-widths, cluster-robust over pose groups."""
        J = sol.jac
        r = sol.fun
        groups = self.groups_[rows]
        K3 = self.recording_.n_markers * 3
        # prior rows (if any) come after the data; they get a cluster each
        g_scalar = np.concatenate([np.repeat(groups, K3),
                                   -1 - np.arange(r.size - groups.size * K3)])
        try:
            bread = covariance_from_information(J.T @ J)  # not pinv: see its docstring
        except np.linalg.LinAlgError:
            return np.full(p, math.inf)
        meat = np.zeros((p, p))
        for g in np.unique(g_scalar):
            sel = g_scalar == g
            s = J[sel].T @ r[sel]
            meat += np.outer(s, s)
        G = np.unique(g_scalar).size
        n = r.size
        correction = (G / max(G - 1, 1)) * ((n - 1) / max(n - p, 1))
        with np.errstate(invalid="ignore", over="ignore"):
            cov_robust = correction * bread @ meat @ bread
            dof = max(n - p, 1)
            cov_plain = bread * float(r @ r) / dof
            var = np.maximum(np.diag(cov_robust), np.diag(cov_plain))
            sd = np.sqrt(np.maximum(np.diag(cov_plain), 1e-300))
            self._last_corr = np.clip(cov_plain / np.outer(sd, sd), -1.0, 1.0)
        var = np.where(np.isfinite(var), var, np.inf)  # unseen direction: unbounded
        return Z95 * np.sqrt(np.maximum(var, 0.0))

    def _starts(self, name: str, direction: np.ndarray | None = None
                ) -> list[np.ndarray] | None:
        """Starting values: a load starts along the world offset of the residual
        (``direction``, the baseline's by default); None for the null values."""
        e = EFFECTS[name]
        params = e.parameters(self.arm_)
        x0 = np.array([p.initial for p in params])
        if direction is None:
            direction = self._world_direction(None)
        offset = direction is not None
        direction = direction if offset else np.array([0.0, 0.0, -1.0])
        if name == "gravity":
            # start from a hanging arm, or from the common world offset the residual shows
            n = self.arm_.n_sections
            z = x0.copy()
            z[:n] = 0.02
            if direction[2] < -0.05:
                z[n], z[n + 1] = -direction[0] / direction[2], -direction[1] / direction[2]
            else:  # (nearly) horizontal or upward residual: a lying arm
                h = np.hypot(direction[0], direction[1]) or 1.0
                z[n], z[n + 1] = 10 * direction[0] / h, 10 * direction[1] / h
            return [z]
        if name == "tip_load" and offset:
            z = x0.copy()
            z[:3] = 0.02 * direction
            return [z]
        return None

    # ------------------------------------------------------------------ decide
    def _judge(self, f: Finding, ref_heldout: float, ref: Finding | None, floor: float,
               noise_factor: float | None = None) -> None:
        """Set ``accepted`` and ``reason`` of ``f`` against a reference model (the
        baseline when ``ref`` is None), by :func:`judge`."""
        noise_factor = self.noise_factor if noise_factor is None else noise_factor
        if not math.isfinite(f.heldout_rms_m):
            f.accepted, f.reason = False, f.reason or "no held-out error (fit failed)"
            return
        if ref is None:
            dic = f.delta_ic
        else:  # per-scalar change when the two were fitted on different pose sets
            n = max(f.n_scalar, ref.n_scalar)
            dic = (f.delta_ic / f.n_scalar - ref.delta_ic / ref.n_scalar) * n
        rules = Rules(self.min_gain, self.min_explained, self.ic_threshold, noise_factor)
        f.accepted, f.reason = judge(f.heldout_rms_m, ref_heldout, dic, f.plausible,
                                     f.reason, floor, rules)

    # ------------------------------------------------------------------ public
    def fit(self, recording: Recording, arm: ArmParams,
            heldout: np.ndarray | None = None) -> Doctor:
        """Diagnose ``recording`` against ``arm``: one method per step.  ``heldout``:
        optional (T,) boolean mask of the samples to judge on (e.g. a separate validation
        recording appended to the training one); by default whole pose groups are drawn
        at random (``holdout_fraction``)."""
        t_start = time.perf_counter()
        self._prepare(recording, arm, heldout)
        self._baseline()
        singles = self._candidates()
        if self.selection == "shortlist":
            chosen, combos = self._select_shortlist(singles)
        else:
            chosen, combos = self._select_conditional(singles)
        self._identifiability(singles, chosen)
        self._finalise(singles + combos, chosen)
        self._conclude(chosen, time.perf_counter() - t_start)
        return self

    # step 0: inputs, hold-out split, rows, noise floor
    def _prepare(self, recording: Recording, arm: ArmParams,
                 heldout: np.ndarray | None = None) -> None:
        _check_inputs(recording, arm)
        if heldout is not None:
            heldout = np.asarray(heldout, dtype=bool)
            if heldout.shape != (recording.n_samples,) or heldout.all() or not heldout.any():
                raise DiagnosisError(f"{recording.source}: heldout must be a boolean mask of "
                                     f"{recording.n_samples} samples with both kinds")
        settled = settled_samples(recording) if self.settle else None
        self.warnings_: list[str] = []
        if settled is not None and settled.sum() >= 10:
            self.warnings_.append(
                f"used the settled second half of every pose's samples ({int(settled.sum())} of "
                f"{recording.n_samples}); the rest are ramps and settling, which a static model "
                "does not describe")
            recording = recording.select(settled)
            heldout = None if heldout is None else heldout[settled]
        low = recording.tensions < 0
        if low.any():
            k = int(np.argmin(recording.tensions.min(axis=0)))
            self.warnings_.append(
                f"{int(low.any(axis=1).sum())} samples report a tension below zero (lowest "
                f"{recording.tensions[:, k].min():.2f} N on {arm.joint_names[k]}): read as data "
                "(a load cell's bias; the nominal model takes them as slack)")
        self.recording_ = recording
        self.arm_ = arm
        self._warm = {}
        self._unclipped = False
        self.friction_dead_band_ = FRICTION_DEAD_BAND_SIGMAS * estimate_tension_noise(
            recording.model_inputs(arm)) if not arm.displacement_driven else 0.0
        parse_effects(arm.effects, arm.n_sections, arm.source)  # fail early on a bad block
        self.groups_ = recording.pose_groups()
        train, test = self._split(recording) if heldout is None else (~heldout, heldout)
        rows = np.flatnonzero(train)
        if rows.size > self.max_fit_samples:
            rng = np.random.default_rng(self.seed + 1)
            rows = np.sort(rng.choice(rows, self.max_fit_samples, replace=False))
        self.fit_rows_ = rows
        if rows.size > self.max_load_fit_samples:
            rng = np.random.default_rng(self.seed + 2)
            self.fit_rows_light_ = np.sort(rng.choice(rows, self.max_load_fit_samples,
                                                      replace=False))
        else:
            self.fit_rows_light_ = rows
        self.test_rows_ = np.flatnonzero(test)
        floor = self.noise_floor_m or estimate_noise_floor(recording)
        if floor is None:
            floor = self._neighbour_noise_floor()
            if floor is not None:
                self.warnings_.append(
                    f"the recording has no repeated samples at a hold; the noise floor "
                    f"{floor * 1e3:.2f} mm was estimated from the second differences of the "
                    "nominal model's residual along straight stretches of the tension path "
                    "(record each pose for several samples to measure it)")
        if floor is None:
            floor = DEFAULT_NOISE_FLOOR
            self.warnings_.append(
                f"the recording has no repeated samples at a hold, so the noise floor cannot "
                f"be measured; assumed {floor * 1e3:.2f} mm (record each pose for several "
                "samples)")
        self.noise_floor_ = floor

    def _neighbour_noise_floor(self) -> float | None:
        """Noise from a recording without holds: along a straight stretch of the tension
        path (three consecutive samples whose tensions change linearly, to 0.5 N) the
        nominal model's error changes smoothly, so the second difference of the residual,
        ``r[k-1] - 2 r[k] + r[k+1]``, is noise only (variance 6 sigma^2 per coordinate,
        to first order in the step).  The median absolute deviation ignores the corners."""
        rec = self.recording_
        if rec.n_samples < 12:
            return None
        t = rec.model_inputs(self.arm_) if self.arm_.displacement_driven \
            else np.maximum(rec.tensions, 0.0)
        pred = model_from_params(self.arm_).markers(t, rec.marker_stations)
        r = rec.markers - pred
        straight = np.max(np.abs(t[:-2] - 2.0 * t[1:-1] + t[2:]), axis=1) <= 0.5
        d = (r[:-2] - 2.0 * r[1:-1] + r[2:])[straight]
        d = d[np.all(np.isfinite(d), axis=-1)]
        if d.size < 30:
            return None
        sigma = 1.482602218505602 * float(np.median(np.abs(d))) / math.sqrt(6.0)
        return float(sigma * math.sqrt(3.0))

    # step 1: the baseline and where it fails
    def _baseline(self) -> None:
        rec, arm, floor = self.recording_, self.arm_, self.noise_floor_
        inputs = rec.model_inputs(arm) if arm.displacement_driven \
            else np.maximum(rec.tensions, 0.0)
        base_pred = model_from_params(arm).markers(inputs, rec.marker_stations)
        self.location_ = locate(rec, arm, base_pred, floor)
        self._baseline_ic_cache: dict[tuple[int, int], float] = {}
        rows = self.fit_rows_
        r_train = self._residuals({}, rows, False)
        n_scalar = int(np.sum(rec.visible()[rows])) * 3
        self.base_train_ = math.sqrt(float(r_train @ r_train) / max(n_scalar / 3, 1))
        self.base_held_ = self._rms({}, self.test_rows_, False)
        self._say(f"baseline: train {self.base_train_ * 1e3:.2f} mm, held-out "
                  f"{self.base_held_ * 1e3:.2f} mm, noise floor {floor * 1e3:.2f} mm")

    # step 2: every candidate on its own against the baseline
    def _candidates(self) -> list[Finding]:
        findings: list[Finding] = []
        for name in self.candidates:
            if EFFECTS[name].parameters(self.arm_) == []:
                continue
            t0 = time.perf_counter()
            f = self._fit_effects([name], self._starts(name))
            self._judge(f, self.base_held_, None, self.noise_floor_)
            findings.append(f)
            self._say(f"  {name:22s} held-out {f.heldout_rms_m * 1e3:8.3f} mm  dIC "
                      f"{f.delta_ic:+10.1f}  {'ACCEPT' if f.accepted else 'reject'}  "
                      f"({time.perf_counter() - t0:.1f} s)")
        self._against_tolerance(findings)
        return findings

    def _against_tolerance(self, findings: list[Finding]) -> None:
        """What the arm file's own tolerance explains is no finding: when a scale kept
        within it (B, a radius, a gain) fits the held-out poses better than the arm file,
        every other candidate is judged against that fit instead of the arm file."""
        tol = [f for f in findings if f.within_tolerance and math.isfinite(f.heldout_rms_m)]
        if not tol:
            return
        best = min(tol, key=lambda f: f.heldout_rms_m)
        if best.heldout_rms_m >= self.base_held_:
            return
        self._say(f"  the arm file's tolerance ({best.effect} within 1 +- "
                  f"{self.arm_tolerance:g}) reaches {best.heldout_rms_m * 1e3:.3f} mm: the "
                  "reference for every candidate")
        for f in findings:
            if f.within_tolerance or not f.accepted:
                continue
            self._judge(f, best.heldout_rms_m, None, self.noise_floor_)
            if not f.accepted:
                f.reason += (f" (against {best.effect} within the arm file's tolerance, "
                             f"{best.heldout_rms_m * 1e3:.2f} mm)")

    # step 3a: the selection before issue 11 (kept as the benchmark's baseline)
    def _select_shortlist(self, findings: list[Finding]
                          ) -> tuple[Finding | None, list[Finding]]:
        floor = self.noise_floor_
        accepted = sorted([f for f in findings if f.accepted], key=lambda f: f.heldout_rms_m)
        if not accepted:
            return None, []
        combos: list[Finding] = []
        current = accepted[0]
        while (len(current.names) < self.max_effects
               and current.heldout_rms_m > self.extra_noise_factor * floor):
            others = sorted([f for f in findings if f.effect not in current.names
                             and math.isfinite(f.delta_ic)], key=lambda f: f.delta_ic)
            best_next: Finding | None = None
            for other in others[:self.second_candidates]:
                names = [*current.names, other.effect]
                f = self._fit_effects(names, [np.concatenate([current.x, other.x])])
                self._judge(f, current.heldout_rms_m, current, floor, self.extra_noise_factor)
                combos.append(f)
                if f.accepted and (best_next is None
                                   or f.heldout_rms_m < best_next.heldout_rms_m):
                    best_next = f
            if best_next is None:
                break
            current = best_next
        return current, combos

    # step 3b: forward selection conditional on the current model, with a second look
    def _select_conditional(self, findings: list[Finding]
                            ) -> tuple[Finding | None, list[Finding]]:
        floor = self.noise_floor_
        accepted = sorted([f for f in findings if f.accepted], key=lambda f: f.heldout_rms_m)
        # a candidate that fails only the plausibility gate may be compensating for a
        # second effect (a radius scale of 2 standing in for the coupling rule): it may
        # start a path, but the model a path ends in must be plausible
        provisional = [f for f in findings if not f.accepted and not f.plausible
                       and not f.within_tolerance and self._passes_if_plausible(f)]
        starts = sorted(accepted + provisional, key=lambda f: f.heldout_rms_m)
        if not starts:
            return None, []
        self._fitted: dict[frozenset[str], Finding] = {frozenset(f.names): f for f in findings}
        combos: list[Finding] = []
        finals: list[Finding] = []
        # the beam: the first pick and every near-tie of it (a stand-in for a bigger
        # effect can beat the true one on its own by a little)
        lead = starts[0].heldout_rms_m
        beam = [f for f in starts[:self.beam_width] if f.heldout_rms_m <= BEAM_REACH * lead]
        if accepted and accepted[0] not in beam:
            beam.append(accepted[0])
        for start in beam:
            current, seen = start, {frozenset(start.names)}
            while (len(current.names) < self.max_effects
                   and (current.heldout_rms_m > self.extra_noise_factor * floor
                        or self._worst_groups_rms(current) > self.concentrated_factor * floor)):
                nxt = self._forward_step(current, combos)
                if nxt is None:
                    break
                nxt = self._backward_step(nxt, combos)
                key = frozenset(nxt.names)
                if key in seen:
                    current = nxt
                    break
                seen.add(key)
                current = nxt
            if current.plausible:
                finals.append(current)
        if not finals:
            return None, combos
        best = min(f.heldout_rms_m for f in finals)
        close = [f for f in finals if f.heldout_rms_m <= (1.0 + 0.5 * self.min_gain) * best]
        chosen = min(close, key=lambda f: (len(f.names), f.delta_ic))
        return chosen, combos

    def _worst_groups_rms(self, f: Finding | None) -> float:
        """Pooled held-out RMS of the worst ``WORST_GROUP_SHARE`` of the held-out pose
        groups under ``f``'s model (None: the arm file's)."""
        if f is not None and math.isfinite(f.worst_groups_rms_m):
            return f.worst_groups_rms_m
        rows = self.test_rows_
        block, history, arm = ({}, False, None) if f is None else (f.block, f.history, f.arm)
        r = self._predict_rows(block, rows, history, arm) - self.recording_.markers[rows]
        seen = np.all(np.isfinite(r), axis=2)
        e2 = np.where(seen, np.sum(np.where(np.isfinite(r), r, 0.0) ** 2, axis=2), 0.0).sum(1)
        n = seen.sum(axis=1)
        groups = self.groups_[rows]
        ids = np.unique(groups)
        sse = np.array([e2[groups == g].sum() for g in ids])
        cnt = np.array([n[groups == g].sum() for g in ids])
        ok = cnt > 0
        if not ok.any():
            return math.nan
        order = np.argsort(-(sse[ok] / cnt[ok]))
        k = max(1, math.ceil(WORST_GROUP_SHARE * order.size))
        worst = float(np.sqrt(sse[ok][order[:k]].sum() / cnt[ok][order[:k]].sum()))
        if f is not None:
            f.worst_groups_rms_m = worst
        return worst

    def _passes_if_plausible(self, f: Finding) -> bool:
        """True when ``f`` fails the baseline's tests only by an implausible value."""
        if not math.isfinite(f.heldout_rms_m):
            return False
        rules = Rules(self.min_gain, self.min_explained, self.ic_threshold, self.noise_factor)
        return judge(f.heldout_rms_m, self.base_held_, f.delta_ic, True, "",
                     self.noise_floor_, rules)[0]

    def _forward_step(self, current: Finding, combos: list[Finding]) -> Finding | None:
        """Score every remaining candidate against ``current`` (score test), refit the
        best ``second_candidates`` jointly, and return the best accepted addition."""
        floor = self.noise_floor_
        scores = self._score_candidates(current)
        if not scores:
            return None
        ranked = sorted(scores, key=lambda kv: kv[1])
        self._say("  score test vs " + "+".join(current.names) + ": " + ", ".join(
            f"{n} {v:+.0f}" for n, v in ranked[:6]))
        best: Finding | None = None
        # the search goes on past a model within 1.5x the floor when its worst held-out
        # groups are not (a mismatch confined to part of the recording); the addition's
        # noise gate says the same, or the search would look and refuse every find (a
        # loop recording: gravity at 1.30 mm, 1.99 mm on its worst quarter, against a
        # 0.88 mm floor; gravity + friction 0.88 mm refused as "already within noise")
        concentrated = self._worst_groups_rms(current) > self.concentrated_factor * floor
        gate = 0.0 if concentrated else self.extra_noise_factor
        for name, _score in ranked[:self.second_candidates]:
            names = [*current.names, name]
            key = frozenset(names)
            if key in self._fitted:
                f = self._fitted[key]
            else:
                f = self._fit_effects(names, [np.concatenate([current.x, self._start_x(
                    name, current)])])
                self._fitted[key] = f
                combos.append(f)
            self._judge(f, current.heldout_rms_m, current, floor, gate)
            self._say(f"  {'+'.join(names):30s} held-out {f.heldout_rms_m * 1e3:8.3f} mm  "
                      f"{'ACCEPT' if f.accepted else 'reject'}")
            if not f.accepted:
                f = self._without_stand_ins(f, combos)
                if f is None or f.heldout_rms_m >= current.heldout_rms_m:
                    continue
            if f.accepted and (best is None or f.heldout_rms_m < best.heldout_rms_m):
                best = f
        return best

    def _within_tolerance(self, names: list[str], x: np.ndarray) -> list[str]:
        """The rescaling effects of ``names`` whose every fitted scale in ``x`` is within
        the arm file's tolerance of 1 (``TOLERANCE_EFFECTS``)."""
        if self.arm_tolerance <= 0:
            return []
        return [n for n in names if n in TOLERANCE_EFFECTS
                and np.all(np.abs(x[self._slice(names, n)] - 1.0) <= self.arm_tolerance)]

    def _stand_ins(self, f: Finding) -> list[str]:
        """The effects of a combination ``f`` whose every fitted scale fell back inside
        the arm file's tolerance: with the rest of ``f`` in the model they are not needed."""
        if f.x is None or len(f.names) < 2:
            return []
        return self._within_tolerance(f.names, f.x)

    def _without_stand_ins(self, f: Finding, combos: list[Finding]) -> Finding | None:
        """A second look at a combination whose stand-in collapsed (a radius scale that
        imitated part of an EI taper goes back to 1 once the taper is in the model): the
        rest is refitted alone from the combination's values.  Its own fit from the null
        values can end in another minimum (prove trial 144: a taper of 0.9 / -0.12 / 1.15
        fitted alone stalled at 3.3 mm, beside 0.55 mm with a radius scale of 0.999), so
        the better of the two fits is kept, judged against the arm file's model."""
        stand_ins = self._stand_ins(f)
        rest = [n for n in f.names if n not in stand_ins]
        if not stand_ins or not rest:
            return None
        start = np.concatenate([f.x[self._slice(f.names, n)] for n in rest])
        refit = self._fit_effects(rest, [start])
        if not math.isfinite(refit.heldout_rms_m):
            return None
        key = frozenset(rest)
        old = self._fitted.get(key)
        if old is not None and old.sol is not None and refit.sol is not None \
                and not refit.sol.cost < old.sol.cost:
            return None  # the fit it has is as good: nothing new to look at
        if old is None:
            self._fitted[key] = refit
            combos.append(refit)
            old = refit
        else:  # one finding per set of effects: the better fit replaces the first
            for name in ("parameters", "intervals", "train_rms_m", "heldout_rms_m",
                         "delta_ic", "reason", "x", "block", "plausible", "n_scalar", "sol",
                         "rows", "history", "corr", "within_tolerance"):
                setattr(old, name, getattr(refit, name))
            old.worst_groups_rms_m = math.nan
        self._judge(old, self.base_held_, None, self.noise_floor_)
        self._say(f"  second look: {'+'.join(stand_ins)} back inside the file's tolerance; "
                  f"{'+'.join(rest)} refitted from there: held-out "
                  f"{old.heldout_rms_m * 1e3:.3f} mm  {'ACCEPT' if old.accepted else 'reject'}")
        return old

    def _backward_step(self, f: Finding, combos: list[Finding]) -> Finding:
        """After an addition, drop every earlier effect the model no longer needs: an
        effect stays only if adding it back to the rest clears the tests."""
        floor = self.noise_floor_
        current = f
        for name in list(current.names[:-1]):
            if len(current.names) < 2:
                break
            rest = [n for n in current.names if n != name]
            key = frozenset(rest)
            reduced = self._fitted.get(key)
            if reduced is None:
                reduced = self._fit_effects(rest, [np.concatenate([
                    current.x[self._slice(current.names, n)] for n in rest])])
                self._fitted[key] = reduced
                combos.append(reduced)
            trial = Finding(current.effect, {}, {}, current.train_rms_m, current.heldout_rms_m,
                            current.delta_ic, False, "", plausible=current.plausible,
                            n_scalar=current.n_scalar)
            self._judge(trial, reduced.heldout_rms_m, reduced, floor, self.extra_noise_factor)
            if not trial.accepted and math.isfinite(reduced.heldout_rms_m) and reduced.plausible:
                self._say(f"  backward: {name} no longer needed with {'+'.join(rest)}")
                current = reduced
        return current

    def _slice(self, names: list[str], name: str) -> slice:
        k = 0
        for n in names:
            m = len(EFFECTS[n].parameters(self.arm_))
            if n == name:
                return slice(k, k + m)
            k += m
        raise KeyError(name)

    def _start_x(self, name: str, current: Finding) -> np.ndarray:
        """Null values of ``name``'s parameters (a direction for loads from the current
        residual's world offset)."""
        starts = self._starts(name, self._world_direction(current))
        if starts:
            return starts[0]
        return np.array([p.initial for p in EFFECTS[name].parameters(self.arm_)])

    def _world_direction(self, f: Finding | None) -> np.ndarray | None:
        """Unit mean residual vector (measured - model) of ``f`` on the training rows,
        when it holds a sizeable share of the residual; else None."""
        rows = self.fit_rows_
        if f is None:
            world = self.location_["world"]
            mean, share = np.asarray(world["mean_vector_m"]), world["mean_share"]
        else:
            r = -(self._residuals(f.block, rows, f.history).reshape(rows.size, -1, 3))
            seen = np.all(self.recording_.visible()[rows][..., None], axis=-1)
            v = r[seen] if seen.any() else r.reshape(-1, 3)
            mean = v.mean(axis=0)
            share = float(mean @ mean / max(np.mean(np.sum(v ** 2, axis=1)), 1e-300))
        if share > 0.3 and np.linalg.norm(mean) > 0:
            return mean / np.linalg.norm(mean)
        return None

    def _score_candidates(self, current: Finding) -> list[tuple[str, float]]:
        """Score test of every remaining candidate against ``current``: the residual sum
        of squares one Gauss-Newton step over the current and the candidate's parameters
        removes (its Lagrange-multiplier statistic times sigma^2), as the change of the
        same information criterion a full refit is judged by."""
        rows, arm = self.fit_rows_, self.arm_
        n_data = rows.size * self.recording_.n_markers * 3
        out: list[tuple[str, float]] = []
        if current.sol is None:
            return out
        r0 = current.sol.fun[:n_data]
        J0 = current.sol.jac[:n_data]
        rss = float(r0 @ r0)
        n_scalar = current.n_scalar
        for name in self.candidates:
            if name in current.names or not EFFECTS[name].parameters(arm):
                continue
            params = EFFECTS[name].parameters(arm)
            x0 = self._start_x(name, current)
            lo = np.array([p.bounds[0] for p in params])
            hi = np.array([p.bounds[1] for p in params])
            scale = np.array([p.scale for p in params])
            x0 = np.clip(x0, lo + 0.2 * scale, hi - 0.2 * scale)
            names = [*current.names, name]
            effects = [EFFECTS[n] for n in names]
            history = current.history or EFFECTS[name].history
            self._warm = {}
            base = self._residuals(self._blocks(effects, np.concatenate([current.x, x0])),
                                   rows, history)
            cols = []
            for j in range(x0.size):
                h = 0.1 * scale[j] * (1.0 if x0[j] + 0.1 * scale[j] <= hi[j] else -1.0)
                z = x0.copy()
                z[j] += h
                try:
                    rj = self._residuals(self._blocks(effects, np.concatenate([current.x, z])),
                                         rows, history)
                except (ArmParamsError, ValueError, FloatingPointError):
                    rj = base
                cols.append((rj - base) / h)
            Jc = np.stack(cols, axis=1)
            J = np.concatenate([J0, Jc], axis=1)
            try:
                step, *_ = np.linalg.lstsq(J, -base, rcond=None)
            except np.linalg.LinAlgError:
                continue
            new = base + J @ step
            drop = max(rss - float(new @ new), 0.0) if np.isfinite(new).all() else 0.0
            score = n_scalar * math.log(max(rss - drop, 1e-300) / max(rss, 1e-300)) \
                + x0.size * math.log(max(n_scalar, 2))
            out.append((name, score))
        return out

    # step 4: rivals that explain the data as well as the chosen model
    def _identifiability(self, findings: list[Finding], chosen: Finding | None) -> None:
        if chosen is None:
            return
        floor, base_held = self.noise_floor_, self.base_held_
        accepted = sorted([f for f in findings if f.accepted], key=lambda f: f.heldout_rms_m)
        lead = next((f for f in accepted if f.effect in chosen.names), None)
        if lead is None:
            return
        excess = base_held ** 2 - floor ** 2
        for rival in accepted:
            if rival.effect in chosen.names:
                continue
            close = (rival.heldout_rms_m ** 2 - lead.heldout_rms_m ** 2) < 0.15 * excess \
                or rival.heldout_rms_m < 1.1 * lead.heldout_rms_m
            # in a combination, the rival in the lead's place was fitted too: if it does
            # clearly worse there, the data did separate them
            swapped = getattr(self, "_fitted", {}).get(
                frozenset([*(n for n in chosen.names if n != lead.effect), rival.effect]))
            if swapped is not None and len(chosen.names) > 1 and \
                    swapped.heldout_rms_m > 1.1 * chosen.heldout_rms_m:
                close = False
            if close:
                how = EFFECTS[lead.effect].separates.get(rival.effect) or \
                    EFFECTS[rival.effect].separates.get(lead.effect) or \
                    "poses that load each tendon alone, plane sweeps per section and " \
                    "mid-section markers"
                self.warnings_.append(
                    f"{lead.effect} and {rival.effect} both explain this data (held-out "
                    f"{lead.heldout_rms_m * 1e3:.2f} vs {rival.heldout_rms_m * 1e3:.2f} "
                    f"mm): not identifiable here; to separate them, record {how}.")

    # step 5: mark the chosen model, widen its intervals, readable parameters
    def _finalise(self, findings: list[Finding], chosen: Finding | None) -> None:
        for f in findings:
            if f is not chosen:
                if f.accepted and chosen is not None:
                    f.reason = f"{f.reason} (not chosen: another model fits the held-out " \
                               "poses better)"
                f.accepted = False
        if chosen is not None:
            chosen.accepted = True
            self._refit_past_the_slack_clip(chosen)
            self._calibrate_nuisances(chosen)
            if chosen not in findings:
                findings.append(chosen)
        for f in findings:
            if "gravity" in f.names and f.parameters:
                readable_gravity(f)
        self.findings_ = findings

    def _refit_past_the_slack_clip(self, chosen: Finding) -> None:
        """A chosen model with load-cell biases is refitted through the smooth problem
        (``_fit_effects(continuation=True)``) when its fit leaves some tendon slack, and
        takes that fit's values when it is the better minimum.  Only the chosen model:
        the selection's many bias fits would cost it several times over, and a local
        minimum there moves the values, not the verdict."""
        if "load_cell_bias" not in chosen.names or chosen.x is None or chosen.sol is None \
                or not self._slack_corrected(chosen.block, chosen.rows):
            return  # no tendon slack: no kink, and the fit it would repeat is this one
        refit = self._fit_effects(chosen.names, [chosen.x], continuation=True)
        if refit.sol is None or not refit.sol.cost < chosen.sol.cost * (1.0 - 1e-9):
            return
        self._say(f"  {'+'.join(chosen.names)}: a lower minimum past the slack clip "
                  f"(cost {chosen.sol.cost:.4g} -> {refit.sol.cost:.4g})")
        for name in ("parameters", "intervals", "train_rms_m", "heldout_rms_m", "x",
                     "block", "sol", "corr"):
            setattr(chosen, name, getattr(refit, name))

    # step 6: verdict, status, what is left, statement
    def _conclude(self, chosen: Finding | None, seconds: float) -> None:
        floor, base_held = self.noise_floor_, self.base_held_
        if chosen is None:
            verdict: str | list[str] = "none"
            final_effects: dict[str, Any] = {}
            final_held = base_held
        else:
            verdict = chosen.effect
            final_effects = chosen.block
            final_held = chosen.heldout_rms_m
        self.chosen_ = chosen
        self.final_effects_ = final_effects
        self.final_arm_ = chosen.arm if chosen is not None and chosen.arm is not None \
            else self.arm_
        remaining = None
        worst = self._worst_groups_rms(chosen)
        if final_held > self.explain_factor * floor or worst > self.concentrated_factor * floor:
            status = "partly_explained" if chosen is not None else "not_explained"
            remaining = self._remaining(chosen, final_held)
        else:
            status = "explained" if chosen is not None else "within_noise"
        baseline = {"train_rms_m": self.base_train_, "heldout_rms_m": base_held,
                    "per_section_rms_m": self.location_["per_section_rms_m"]}
        statement = self._statement(chosen, base_held, floor, remaining)
        self.diagnosis_ = Diagnosis(
            verdict=verdict, findings=self.findings_, baseline=baseline,
            final_model={"effects": final_effects, "heldout_rms_m": final_held, "file": None,
                         "calibration": None if chosen is None else chosen.calibration},
            location=self.location_, noise_floor_m=floor, warnings=self.warnings_,
            statement=statement, timing_s=seconds, status=status, remaining=remaining)

    def _remaining(self, chosen: Finding | None, final_held: float) -> dict[str, Any]:
        """What the final model leaves: size above the noise, where (the locator on the
        final residual) and which recording would expose it."""
        rec, floor = self.recording_, self.noise_floor_
        if chosen is None:
            loc = self.location_
        else:
            pred = self._predict_rows(chosen.block, np.arange(rec.n_samples), chosen.history,
                                      chosen.arm)
            loc = locate(rec, chosen.arm or self.arm_, pred, floor)
        excess = math.sqrt(max(final_held ** 2 - floor ** 2, 0.0))
        worst = self._worst_groups_rms(chosen)
        return {"heldout_rms_m": final_held, "excess_over_noise_m": excess,
                "noise_factor": final_held / floor, "worst_groups_rms_m": worst,
                "worst_groups_share": WORST_GROUP_SHARE, "location": loc,
                "record": record_advice(loc, rec)}

    def _statement(self, chosen: Finding | None, base_held: float, floor: float,
                   remaining: dict[str, Any] | None = None) -> str:
        loc_words = " ".join(self.location_["sentences"])
        left = ""
        if remaining is not None:
            where = " ".join(remaining["location"]["sentences"][:2])
            left = (f" Not fully explained: {remaining['excess_over_noise_m'] * 1e3:.2f} mm above "
                    f"the noise floor remain ({remaining['noise_factor']:.1f}x the floor; "
                    f"{remaining['worst_groups_rms_m'] * 1e3:.2f} mm on the worst "
                    f"{100 * remaining['worst_groups_share']:.0f} % of the held-out poses). "
                    f"What is left: {where} To expose it, record {remaining['record']}.")
        if chosen is None:
            return (f"{loc_words} Verdict: none. No candidate effect clears every test "
                    f"(held-out RMS {base_held * 1e3:.2f} mm, noise floor {floor * 1e3:.2f} "
                    f"mm).{left}")
        parts = []
        for name in chosen.names:
            e = EFFECTS[name]
            sl = self._slice(chosen.names, name)
            parts.append(f"{name} ({e.summary}; expected signature: {e.signature}; the model "
                         f"leaves it out: {e.assumption}), modelled as "
                         f"{describe_parameters(self.arm_, name, chosen.x[sl])}")
        calibrated = ""
        if chosen.calibration:
            words = []
            for key, what in (("bending_stiffness_scale", "B"),
                              ("tendon_radius_scale", "tendon radii")):
                if key in chosen.calibration:
                    dev = 100 * (np.asarray(chosen.calibration[key]) - 1.0)
                    words.append(f"{what} by {np.min(dev):+.2f} to {np.max(dev):+.2f} %")
            calibrated = (f" With it, the fit calibrated the arm file's {' and '.join(words)} "
                          f"(its tolerance: {100 * self.arm_tolerance:g} %).")
        return (f"{loc_words} Verdict: {' + '.join(parts)}; held-out RMS "
                f"{base_held * 1e3:.2f} mm -> {chosen.heldout_rms_m * 1e3:.2f} mm "
                f"(noise floor {floor * 1e3:.2f} mm).{calibrated}{left}")

    def _check_fitted(self) -> None:
        if not hasattr(self, "diagnosis_"):
            raise RuntimeError("call fit(recording, arm) first")

    @property
    def model_(self) -> ArmModel:
        self._check_fitted()
        arm = self.final_arm_
        effects = {**dict(arm.effects), **self.final_effects_}
        return AugmentedModel(arm, effects) if effects else model_from_params(arm)

    def predict(self, tensions: np.ndarray, marker_stations: np.ndarray) -> np.ndarray:
        return self.model_.markers(tensions, marker_stations)

    def export(self, path: str | os.PathLike[str]) -> Path:
        """Write the arm file with the accepted effects (``effects:`` block), and B and
        the tendon radii as the final fit calibrated them (within the file's tolerance)."""
        self._check_fitted()
        effects = {**dict(self.arm_.effects), **self.final_effects_}
        out = self.final_arm_.replace(effects=effects)
        p = Path(path)
        out.save(p)
        self.diagnosis_.final_model["file"] = str(p)
        return p


def diagnose_file(recording_path: str | os.PathLike[str], arm_path: str | os.PathLike[str],
                  **options: Any) -> Doctor:
    """Read a recording file and an arm file, and fit a :class:`Doctor` on them."""
    from ..model.arm_file import load_arm
    from .recordings import read_recording

    try:
        rec = read_recording(recording_path)
    except RecordingError:
        raise
    arm = load_arm(arm_path)
    return Doctor(**options).fit(rec, arm)


