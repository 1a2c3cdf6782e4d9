"""The blind prover on a real robot's recording (``tendon-arm prove --real``).

The simulated prover (:mod:`tendon_arm_ros.diagnosis.prove`) conceals an effect in a
recording that a simulator made.  Here the recording is the robot's own: a known
mismatch of known size is concealed in it, and the robot's own unexplained residual
against its calibrated model stays underneath.  Per run:

1. the training recording is read through its mapping and the arm is calibrated on it
   as ``real-chain`` does (:func:`reference`; cached per run, optionally on disk); the
   recording is mapped into the base frame through the fitted registration, so the
   reference model is the calibrated arm without a registration;
2. the marker noise floor is *measured* on the recording (:func:`measured_noise_floor`:
   the scatter of the calibrated model's residual about a local straight line along
   consecutive samples of one pattern), and the doctor is given it;
3. every trial (:func:`plan`) draws a random subset of the patterns (so no two nulls are
   the same data), splits them into fit and held-out patterns (no pattern in both), and
   conceals one effect at a random size, or nothing (a null):

   * actuation (a servo's zero offset, a spool gain, two tendons' columns swapped, a
     time shift between the streams): the recorded inputs are replaced by what a
     recording with that mismatch would hold, ``Terms.report`` (the effect's inverse),
     so that the effect's own model maps them back onto what the robot was driven with;
   * measurement (a marker offset, a turned capture frame, a scale error): the markers
     are moved as the effect's model says (a frame or scale change applied to the
     measured points; a marker offset along the calibrated model's frame at the tip);
   * physics (a tip payload, gravity in a tilted base's direction): the calibrated
     model's difference with and without the effect is added to the measured markers;

4. the doctor (public API, ``Doctor(...).fit(recording, arm, heldout=mask)``) is run
   blind against the calibrated arm on the trial's recording, with the same candidates
   every trial, and scored: the verdict against the concealed effect, the true values
   against the reported 95 % intervals, the held-out RMS before and after.

The truth never reaches the doctor: it gets a recording and an arm, nothing else.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import time
from collections import defaultdict
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..model.arm_file import load_arm
from ..model.augmented import AugmentedModel
from ..model.displacement import DisplacementModel
from ..model.effects import Truth, effect, terms_of
from ..model.factory import model_from_params
from ..model.params import ArmParams
from ..recordings import Recording
from ..recordings.third_party import load_mapping, read_third_party

NULL = "none"
#: the effects a real recording can carry concealed (issue 22 section 4)
ACTUATION = ("zero_offset", "spool_gain", "tendon_swap", "time_offset")
MEASUREMENT = ("marker_offset", "capture_frame", "capture_scale")
PHYSICS = ("tip_load", "gravity")
REAL_EFFECTS = ACTUATION + MEASUREMENT + PHYSICS
#: what the doctor tries in every trial (it is never told which one is concealed)
DEFAULT_CANDIDATES = REAL_EFFECTS
NULL_SHARE = 0.2
PATTERNS_PER_TRIAL = 12
HELDOUT_SHARE = 0.35
FIT_SAMPLES = 80  # training rows the doctor fits each candidate on
MAX_STARTS = 2  # of a load's starting points (gravity: the residual's direction, then hanging)
DEFAULT_FIT = ("registration,stiffness,pretension,B,radius,plane_offset2,plane_offset3,"
               "marker_offset")


# --------------------------------------------------------------------------- reference
@dataclass
class Reference:
    """The calibrated arm in its base frame and the recording mapped into that frame."""

    arm: ArmParams  # calibrated, registration removed (the tip marker offset kept)
    recording: Recording  # markers in the base frame; tensions solved by the arm
    noise_floor_m: float
    noise_method: str
    own_rms_m: float  # the calibrated model's RMS on the whole recording
    calibrated_path: str
    seconds: float
    #: per effect, the values the doctor fits to the unconcealed recording (the robot's
    #: own share of each parameter, which a concealed value adds to); see :func:`own_values`
    own: dict[str, dict[str, float]] = field(default_factory=dict)
    own_verdict: str = ""


def measured_noise_floor(arm: ArmParams, rec: Recording) -> tuple[float, str]:
    """3-D RMS of the marker noise, measured on the recording: the second difference of
    the model's residual over three consecutive samples of one pattern, ``r[k-1] - 2
    r[k] + r[k+1]``, removes what changes smoothly along the motion (the model's own
    error) and leaves the noise (variance ``6 sigma^2`` per coordinate); its median
    absolute deviation ignores the corners of the path."""
    pred = model_from_params(arm).markers(rec.model_inputs(arm), rec.marker_stations)
    r = rec.markers - pred
    seg = rec.pose_groups()
    same = (seg[:-2] == seg[1:-1]) & (seg[1:-1] == seg[2:])
    d = (r[:-2] - 2.0 * r[1:-1] + r[2:])[same]
    d = d[np.all(np.isfinite(d), axis=-1)]
    if d.size < 30:
        raise ValueError(f"{rec.source}: too few consecutive samples within a pattern to "
                         "measure the noise floor")
    sigma = 1.482602218505602 * float(np.median(np.abs(d))) / math.sqrt(6.0)
    how = (f"measured: second differences of the calibrated model's residual over "
           f"{d.shape[0]} triples of consecutive samples within a pattern (median absolute "
           "deviation)")
    return float(sigma * math.sqrt(3.0)), how


#: effects whose parameters compose additively (to first order) with the robot's own
#: values; a spool gain composes as a product; gravity's density and direction do not
#: compose into one gravity (two fields), so its truth is the concealed value alone
ADDITIVE = ("zero_offset", "time_offset", "marker_offset", "capture_frame", "capture_scale")
OWN_FIT_SAMPLES = 150


def own_values(arm: ArmParams, rec: Recording, noise_floor: float,
               candidates: Sequence[str], seed: int = 0) -> tuple[dict[str, dict[str, float]],
                                                                  str]:
    """What every candidate fits on the *unconcealed* recording (the doctor's own fits,
    on ``OWN_FIT_SAMPLES`` training rows of its grouped split), and the doctor's verdict
    there: a real robot has some zero offset, some registration error, some delay of its
    own, so the doctor's estimate on a concealed recording is the concealed value plus
    the robot's own.  Gravity is left out (two gravity fields do not add up to one), and so
    is a tip load (the loads are the slowest fits; its truth is the concealed value)."""
    from ..diagnosis.doctor import Doctor

    names = [c for c in candidates if c in ADDITIVE or c == "spool_gain"]
    if not names:
        return {}, ""
    doc = Doctor(names, settle=False, noise_floor_m=noise_floor, max_effects=1,
                 max_fit_samples=OWN_FIT_SAMPLES, max_starts=MAX_STARTS, seed=seed,
                 holdout_fraction=HELDOUT_SHARE).fit(rec, arm)
    d = doc.diagnosis_.to_dict()
    own = {f["effect"]: {k: float(v) for k, v in f["parameters"].items()}
           for f in d["findings"] if isinstance(f["effect"], str)}
    verdict = d["verdict"] if isinstance(d["verdict"], str) else "+".join(d["verdict"])
    return own, verdict


def with_own(name: str, truth: dict[str, float], own: dict[str, dict[str, float]]
             ) -> dict[str, float]:
    """The true values of the concealed effect ``name`` on top of the robot's own."""
    mine = own.get(name, {})
    if name == "spool_gain":
        return {k: v * mine.get(k, 1.0) for k, v in truth.items()}
    if name in ADDITIVE:
        return {k: v + mine.get(k, 0.0) for k, v in truth.items()}
    return dict(truth)


def _digest(*paths: Path, extra: str = "") -> str:
    h = hashlib.sha256(extra.encode())
    for p in paths:
        h.update(Path(p).read_bytes())
    return h.hexdigest()[:16]


def reference(recording_path: str | Path, mapping_path: str | Path, arm_path: str | Path,
              *, calibrated_path: str | Path | None = None, cache_dir: str | Path | None = None,
              fit: str = DEFAULT_FIT, max_fit_samples: int = 1000, max_nfev: int = 60,
              own_candidates: Sequence[str] = (),
              progress: Callable[[str], None] | None = None) -> Reference:
    """Calibrate the arm on the recording as ``real-chain`` does (every pose group keeps
    its share of at most ``max_fit_samples`` samples), or load ``calibrated_path``, or
    the calibration cached in ``cache_dir`` for the same files and settings."""
    from ..calibration.arm_fit import Calibrator
    from .chain import center_registration, in_base_frame, usable, with_model_tensions

    say = progress or (lambda msg: None)
    t0 = time.perf_counter()
    rec = read_third_party(recording_path, load_mapping(mapping_path))
    cached = None
    if calibrated_path is None and cache_dir is not None:
        key = _digest(Path(recording_path), Path(mapping_path), Path(arm_path),
                      extra=f"{fit}|{max_fit_samples}|{max_nfev}")
        cached = Path(cache_dir) / f"calibrated_{key}.yaml"
        if cached.exists():
            calibrated_path = cached
    if calibrated_path is not None:
        calibrated = load_arm(calibrated_path)
        say(f"reference: calibrated arm {calibrated_path}")
    else:
        nominal = center_registration(load_arm(arm_path), rec)
        rec, _ = usable(nominal, rec, "nominal arm")
        fit_rec = rec
        if rec.n_samples > max_fit_samples:
            fit_rec = rec.select(np.arange(0, rec.n_samples,
                                           math.ceil(rec.n_samples / max_fit_samples)))
        calibrated = Calibrator(nominal, fit, n_folds=0, max_nfev=max_nfev).fit(fit_rec).arm_
        if cached is not None:
            cached.parent.mkdir(parents=True, exist_ok=True)
            calibrated.save(cached)
            calibrated_path = cached
        say(f"reference: calibrated on {fit_rec.n_samples} samples "
            f"({time.perf_counter() - t0:.1f} s)")
    rec, unused = usable(calibrated, rec, "calibrated arm")
    if unused:
        say(f"reference: {len(unused)} samples the calibrated arm cannot solve set aside")
    arm, rec_b = in_base_frame(calibrated, rec)
    rec_b = with_model_tensions(arm, rec_b)
    floor, how = measured_noise_floor(arm, rec_b)
    pred = model_from_params(arm).markers(rec_b.displacements, rec_b.marker_stations)
    own = float(np.sqrt(np.nanmean(np.sum((rec_b.markers - pred) ** 2, axis=2))))
    say(f"reference: residual {1e3 * own:.2f} mm RMS, noise floor {1e3 * floor:.3f} mm ({how})")
    t1 = time.perf_counter()
    values, verdict = own_values(arm, rec_b, floor, own_candidates)
    if own_candidates:
        say(f"reference: the doctor on the unconcealed recording: {verdict or 'none'} "
            f"({time.perf_counter() - t1:.1f} s)")
    return Reference(arm, rec_b, floor, how, own,
                     str(calibrated_path) if calibrated_path is not None else "",
                     time.perf_counter() - t0, values, verdict)


# --------------------------------------------------------------------------- trials
@dataclass(frozen=True)
class RealTrialSpec:
    index: int
    seed: int
    effect: str | None  # None: a null
    patterns: int = PATTERNS_PER_TRIAL


def plan(n_trials: int, seed: int, effects: Sequence[str] = REAL_EFFECTS,
         null_share: float = NULL_SHARE, patterns: int = PATTERNS_PER_TRIAL
         ) -> list[RealTrialSpec]:
    """``null_share`` nulls, the rest every effect in turn (each round in a random order),
    shuffled; every trial its own seed."""
    rng = np.random.default_rng(seed)
    n_null = max(1, round(null_share * n_trials)) if n_trials > 1 else 0
    kinds: list[str | None] = []
    while len(kinds) < n_trials - n_null:
        kinds.extend(rng.permutation(list(effects)).tolist())
    kinds = kinds[:n_trials - n_null] + [None] * n_null
    kinds = [kinds[i] for i in rng.permutation(len(kinds))]
    return [RealTrialSpec(i, int(rng.integers(2**31)), k, patterns)
            for i, k in enumerate(kinds)]


def _subset(rec: Recording, rng: np.random.Generator, n_patterns: int
            ) -> tuple[Recording, np.ndarray]:
    """A random subset of the recording's patterns (in time order) and the held-out mask:
    whole patterns, ``HELDOUT_SHARE`` of them, never in the fit."""
    groups = rec.pose_groups()
    ids = np.unique(groups)
    pick = rng.choice(ids, size=min(n_patterns, ids.size), replace=False)
    sub = rec.select(np.isin(groups, pick))
    n_out = max(1, round(HELDOUT_SHARE * pick.size))
    held = np.isin(sub.pose_groups(), np.unique(sub.pose_groups())[
        rng.choice(pick.size, size=n_out, replace=False)])
    return sub, held


def conceal(arm: ArmParams, rec: Recording, name: str, rng: np.random.Generator
            ) -> tuple[Recording, Truth, float]:
    """``rec`` with the effect ``name`` concealed at a random size (its own
    ``Effect.conceal``), the truth, and the RMS (m) by which it moved the markers the
    reference model predicts (the size of the mismatch as the doctor sees it)."""
    truth = Truth([name])
    e = effect(name)
    e.conceal(arm, rng, truth)
    block = truth.block
    terms = terms_of(block, arm.n_sections)
    out = rec.select(np.arange(rec.n_samples))
    base = model_from_params(arm)
    before = base.markers(rec.displacements, rec.marker_stations)
    if terms.recording or terms.transmissions:
        # what a recording with this mismatch holds: the effect's inverse of the inputs
        # the robot was driven with (its own model maps them back)
        out.displacements = terms.report(rec.displacements, rec.time, displacement=True)
        model = DisplacementModel(arm, strict=False)
        t = model.tensions(out.displacements)
        out.tensions = np.where(np.isfinite(t), t, rec.tensions)
        after = base.markers(out.displacements, rec.marker_stations)
        size = before - after  # what the reference model now gets wrong
    elif terms.capture and not any(term.needs_frames for term in terms.capture):
        moved = rec.markers
        for term in terms.capture:
            moved = term.apply(moved, None, rec.marker_stations, arm.n_sections)
        size = moved - rec.markers
        out.markers = moved
    else:  # a marker on the backbone's frame, or a physical effect: the model's difference
        with_effect = AugmentedModel(arm, block).markers(rec.displacements, rec.marker_stations)
        size = with_effect - before
        out.markers = rec.markers + size
    out.metadata["generator"] = "tendon-arm prove --real"
    rms = float(np.sqrt(np.nanmean(np.sum(size ** 2, axis=-1))))
    return out, truth, rms


@dataclass
class RealTrialResult:
    index: int
    truth: str
    verdict: str
    correct: bool
    size_m: float = math.nan  # RMS of the concealed change at the markers
    samples: int = 0
    heldout_samples: int = 0
    own_heldout_m: float = math.nan  # the unconcealed recording's held-out RMS
    baseline_heldout_m: float = math.nan
    final_heldout_m: float = math.nan
    status: str = ""
    #: true value (concealed on top of the robot's own) inside the 95 % interval
    recovered: dict[str, bool] = field(default_factory=dict)
    recovered_concealed_only: dict[str, bool] = field(default_factory=dict)
    #: per recovered parameter: [concealed, concealed + the robot's own, estimate,
    #: interval low, interval high]
    checks: dict[str, list[float]] = field(default_factory=dict)
    block: dict[str, Any] = field(default_factory=dict)
    seconds: float = 0.0
    error: str = ""
    reason: str = ""  # the doctor's reason for the concealed effect's own finding

    @property
    def excess_removed(self) -> float:
        """The share of the concealed effect's held-out error that the final model
        removed: ``1 - e_after / e_before`` with ``e = sqrt(rms^2 - own^2)``, ``own`` the
        held-out RMS of the same samples without the concealment."""
        own = self.own_heldout_m
        before = self.baseline_heldout_m ** 2 - own ** 2
        if not (math.isfinite(before) and before > 0 and math.isfinite(self.final_heldout_m)):
            return math.nan
        return 1.0 - math.sqrt(max(self.final_heldout_m ** 2 - own ** 2, 0.0) / before)


def run_real_trial(spec: RealTrialSpec, ref: Reference, candidates: Sequence[str],
                   fit_samples: int = FIT_SAMPLES, max_effects: int = 1) -> RealTrialResult:
    """Draw the trial's patterns, conceal, diagnose blind, score."""
    from ..diagnosis.doctor import Doctor

    rng = np.random.default_rng(spec.seed)
    sub, held = _subset(ref.recording, rng, spec.patterns)
    arm = ref.arm
    if spec.effect is None:
        rec, truth, size = sub, Truth([]), 0.0
    else:
        rec, truth, size = conceal(arm, sub, spec.effect, rng)
    pred = model_from_params(arm).markers(sub.displacements, sub.marker_stations)
    own = float(np.sqrt(np.nanmean(np.sum((sub.markers - pred)[held] ** 2, axis=-1))))
    label = spec.effect or NULL
    res = RealTrialResult(spec.index, label, "", False, size, rec.n_samples, int(held.sum()),
                          own, block=_plain(truth.block))
    t0 = time.perf_counter()
    try:
        doc = Doctor(list(candidates), settle=False, noise_floor_m=ref.noise_floor_m,
                     max_effects=max_effects, max_fit_samples=fit_samples,
                     max_starts=MAX_STARTS, seed=spec.seed % 1000).fit(rec, arm, heldout=held)
    except Exception as exc:  # a crash is a failed trial, reported, not a failed run
        res.error = f"{type(exc).__name__}: {exc}"
        res.seconds = time.perf_counter() - t0
        return res
    res.seconds = time.perf_counter() - t0
    d = doc.diagnosis_.to_dict()
    verdict = d["verdict"]
    res.verdict = verdict if isinstance(verdict, str) else "+".join(verdict)
    res.correct = res.verdict == label
    res.status = d.get("status", "")
    res.baseline_heldout_m = float(d["baseline"]["heldout_rms_m"])
    res.final_heldout_m = float(d["final_model"]["heldout_rms_m"])
    own_finding = next((f for f in d["findings"] if f["effect"] == label), None)
    if own_finding is not None:
        res.reason = str(own_finding.get("reason", ""))
    if res.correct and spec.effect is not None:
        chosen = next(f for f in d["findings"] if f["accepted"])
        total = with_own(spec.effect, truth.recover, ref.own)
        for name, value in truth.recover.items():
            lo, hi = chosen["intervals"].get(name, [math.nan, math.nan])
            res.recovered[name] = _inside(name, total[name], lo, hi)
            res.recovered_concealed_only[name] = _inside(name, value, lo, hi)
            res.checks[name] = [float(value), float(total[name]),
                                float(chosen["parameters"].get(name, math.nan)),
                                float(lo), float(hi)]
    return res


def _inside(name: str, value: float, lo: float, hi: float) -> bool:
    if name.startswith("azimuth") and lo > hi:  # an interval through +-180 degrees
        return bool(value >= lo or value <= hi)
    return bool(lo <= value <= hi)


def _plain(obj: Any) -> Any:
    return json.loads(json.dumps(obj, default=lambda o: o.tolist()
                                 if isinstance(o, np.ndarray) else float(o)))


# --------------------------------------------------------------------------- report
@dataclass
class RealProofReport:
    results: list[RealTrialResult]
    seconds: float
    jobs: int
    reference: dict[str, Any]
    settings: dict[str, Any]

    def summary(self) -> dict[str, Any]:
        res = self.results
        nulls = [r for r in res if r.truth == NULL]
        present = [r for r in res if r.truth != NULL]
        rec = [v for r in res for v in r.recovered.values()]
        rec_c = [v for r in res for v in r.recovered_concealed_only.values()]
        per: dict[str, list[RealTrialResult]] = defaultdict(list)
        for r in res:
            per[r.truth].append(r)
        table = {}
        for name, rs in sorted(per.items()):
            params = [v for r in rs for v in r.recovered.values()]
            params_c = [v for r in rs for v in r.recovered_concealed_only.values()]
            red = [1 - r.final_heldout_m / r.baseline_heldout_m for r in rs
                   if math.isfinite(r.baseline_heldout_m) and r.baseline_heldout_m > 0]
            exc = [r.excess_removed for r in rs if math.isfinite(r.excess_removed)]
            table[name] = {
                "trials": len(rs), "correct": sum(r.correct for r in rs),
                "top1": sum(r.correct for r in rs) / len(rs),
                "false_positive": (sum(r.verdict != NULL for r in rs) / len(rs))
                if name == NULL else None,
                "parameters_in_interval": (sum(params) / len(params)) if params else None,
                "parameters_in_interval_concealed_only": (sum(params_c) / len(params_c))
                if params_c else None,
                "parameters_checked": len(params),
                "median_size_mm": 1e3 * float(np.median([r.size_m for r in rs])),
                "median_heldout_before_mm": 1e3 * float(np.median([r.baseline_heldout_m
                                                                   for r in rs])),
                "median_heldout_after_mm": 1e3 * float(np.median([r.final_heldout_m
                                                                  for r in rs])),
                "median_heldout_reduction": float(np.median(red)) if red else None,
                "median_excess_removed": float(np.median(exc)) if exc else None,
                "verdicts": dict(sorted(_count(r.verdict for r in rs).items())),
            }
        big = [r for r in present if r.size_m >= self.reference["own_rms_m"]]
        return {
            "trials": len(res), "seconds": self.seconds, "jobs": self.jobs,
            "top1": sum(r.correct for r in res) / max(len(res), 1),
            "top1_with_effect": sum(r.correct for r in present) / max(len(present), 1),
            "top1_effect_at_least_own_residual": (sum(r.correct for r in big) / len(big))
            if big else None,
            "trials_effect_at_least_own_residual": len(big),
            "null_trials": len(nulls),
            "null_false_positive_rate": (sum(r.verdict != NULL for r in nulls) / len(nulls))
            if nulls else None,
            "parameter_recovery": (sum(rec) / len(rec)) if rec else None,
            "parameter_recovery_concealed_only": (sum(rec_c) / len(rec_c)) if rec_c else None,
            "parameters_checked": len(rec),
            "heldout_lowered_fraction": float(np.mean(
                [r.final_heldout_m < r.baseline_heldout_m for r in present if r.correct]))
            if any(r.correct for r in present) else None,
            "diagnosis_seconds_median": float(np.median([r.seconds for r in res])) if res else 0,
            "diagnosis_seconds_max": float(max((r.seconds for r in res), default=0.0)),
            "errors": [f"trial {r.index}: {r.error}" for r in res if r.error],
            "per_effect": table,
            "by_size": _by_size(present),
        }

    def to_dict(self) -> dict[str, Any]:
        return {"summary": self.summary(), "reference": self.reference,
                "settings": self.settings,
                "trials": [asdict(r) | {"excess_removed": r.excess_removed}
                           for r in self.results]}

    def markdown(self) -> str:
        s = self.summary()

        def pct(v: float | None) -> str:
            return "-" if v is None else f"{100 * v:.0f} %"

        lines = ["| concealed | trials | top-1 | null FP | params in 95 % | median size (mm) "
                 "| held-out before -> after (mm, median) | excess removed (median) "
                 "| verdicts |",
                 "|---|---|---|---|---|---|---|---|---|"]
        for name, e in s["per_effect"].items():
            pin = "-" if e["parameters_in_interval"] is None else \
                f"{pct(e['parameters_in_interval'])} " \
                f"({pct(e['parameters_in_interval_concealed_only'])}) of {e['parameters_checked']}"
            verdicts = ", ".join(f"{k} {v}" for k, v in e["verdicts"].items())
            lines.append(
                f"| {name} | {e['trials']} | {pct(e['top1'])} | {pct(e['false_positive'])} "
                f"| {pin} | {e['median_size_mm']:.2f} | {e['median_heldout_before_mm']:.2f} "
                f"-> {e['median_heldout_after_mm']:.2f} | {pct(e['median_excess_removed'])} "
                f"| {verdicts} |")
        lines.append(
            f"| **all** | {s['trials']} | {pct(s['top1'])} | "
            f"{pct(s['null_false_positive_rate'])} | {pct(s['parameter_recovery'])} "
            f"({pct(s['parameter_recovery_concealed_only'])}) of {s['parameters_checked']} "
            "| | | | |")
        lines.append("")
        lines.append("| concealed size at the markers (mm RMS) | trials | top-1 |")
        lines.append("|---|---|---|")
        for b in s["by_size"]:
            lines.append(f"| {b['range_mm']} | {b['trials']} | {pct(b['top1'])} |")
        return "\n".join(lines)

    def text(self) -> str:
        s = self.summary()
        ref = self.reference
        out = [f"tendon-arm prove --real: {s['trials']} trials in {s['seconds']:.0f} s "
               f"({s['jobs']} jobs); reference residual {1e3 * ref['own_rms_m']:.2f} mm RMS, "
               f"noise floor {1e3 * ref['noise_floor_m']:.3f} mm ({ref['noise_method']})", "",
               self.markdown(), "",
               f"top-1 {100 * s['top1']:.1f} % (with an effect "
               f"{100 * s['top1_with_effect']:.1f} %); null false positives "
               + ("-" if s["null_false_positive_rate"] is None
                  else f"{100 * s['null_false_positive_rate']:.1f} %")
               + f" of {s['null_trials']}; true values inside their 95 % intervals "
               + ("-" if s["parameter_recovery"] is None
                  else f"{100 * s['parameter_recovery']:.1f} %")
               + f" of {s['parameters_checked']}; diagnosis median "
               f"{s['diagnosis_seconds_median']:.1f} s, max {s['diagnosis_seconds_max']:.1f} s"]
        if s["errors"]:
            out += ["", "errors:", *s["errors"]]
        return "\n".join(out)


def report_from_log(log_path: str | Path, reference: dict[str, Any] | None = None,
                    settings: dict[str, Any] | None = None, seconds: float = math.nan,
                    jobs: int = 0) -> RealProofReport:
    """The report of the trials a run has written to its JSON-lines log so far (a run
    stopped early is still read)."""
    results = []
    for line in Path(log_path).read_text().splitlines():
        if line.strip():
            results.append(RealTrialResult(**json.loads(line)))
    results.sort(key=lambda r: r.index)
    return RealProofReport(results, seconds, jobs, reference or {"own_rms_m": math.nan},
                           settings or {})


def _count(items) -> dict[str, int]:
    out: dict[str, int] = defaultdict(int)
    for i in items:
        out[i] += 1
    return dict(out)


SIZE_BINS_MM = (0.0, 0.5, 1.0, 2.0, 4.0, 8.0, math.inf)


def _by_size(present: list[RealTrialResult]) -> list[dict[str, Any]]:
    out = []
    for lo, hi in itertools.pairwise(SIZE_BINS_MM):
        rs = [r for r in present if lo <= 1e3 * r.size_m < hi]
        if rs:
            out.append({"range_mm": f"{lo:g}-{hi:g}" if math.isfinite(hi) else f">= {lo:g}",
                        "trials": len(rs), "top1": sum(r.correct for r in rs) / len(rs)})
    return out


def prove_real(recording_path: str | Path, mapping_path: str | Path, arm_path: str | Path,
               trials: int = 60, seed: int = 0, jobs: int = 1, *,
               calibrated_path: str | Path | None = None, cache_dir: str | Path | None = None,
               candidates: Sequence[str] = DEFAULT_CANDIDATES,
               effects: Sequence[str] = REAL_EFFECTS, null_share: float = NULL_SHARE,
               patterns: int = PATTERNS_PER_TRIAL, fit_samples: int = FIT_SAMPLES,
               max_effects: int = 1, specs: Sequence[RealTrialSpec] | None = None,
               ref: Reference | None = None, log_path: str | Path | None = None,
               progress: Callable[[str], None] | None = None) -> RealProofReport:
    """Calibrate once (:func:`reference`), then run the trials (joblib, ``jobs``);
    ``log_path``: every trial's result appended there as one JSON line when it ends."""
    say = progress or (lambda msg: None)
    t0 = time.perf_counter()
    if ref is None:
        ref = reference(recording_path, mapping_path, arm_path, calibrated_path=calibrated_path,
                        cache_dir=cache_dir, own_candidates=candidates, progress=say)
    specs = list(specs) if specs is not None else plan(trials, seed, effects, null_share,
                                                       patterns)
    results: list[RealTrialResult] = []
    if jobs == 1:
        gen = (run_real_trial(s, ref, tuple(candidates), fit_samples, max_effects) for s in specs)
    else:
        import joblib

        gen = joblib.Parallel(n_jobs=jobs, return_as="generator")(
            joblib.delayed(run_real_trial)(s, ref, tuple(candidates), fit_samples, max_effects)
            for s in specs)
    if log_path is not None:
        Path(log_path).write_text("")
    for r in gen:
        results.append(r)
        if log_path is not None:
            with Path(log_path).open("a") as log:
                log.write(json.dumps(asdict(r), default=float) + "\n")
        say(f"trial {r.index}: {r.truth} ({1e3 * r.size_m:.2f} mm) -> {r.verdict or r.error} "
            f"({'ok' if r.correct else 'WRONG'}; {r.seconds:.1f} s)")
    results.sort(key=lambda r: r.index)
    info = {"recording": str(recording_path), "calibrated_arm": ref.calibrated_path,
            "samples": ref.recording.n_samples,
            "patterns": int(np.unique(ref.recording.pose_groups()).size),
            "own_rms_m": ref.own_rms_m, "noise_floor_m": ref.noise_floor_m,
            "noise_method": ref.noise_method, "reference_seconds": ref.seconds,
            "own_values": ref.own, "own_verdict": ref.own_verdict or NULL}
    settings = {"trials": len(specs), "seed": seed, "candidates": list(candidates),
                "effects": list(effects), "null_share": null_share, "patterns": patterns,
                "heldout_share": HELDOUT_SHARE, "fit_samples": fit_samples,
                "max_starts": MAX_STARTS,
                "max_effects": max_effects}
    return RealProofReport(results, time.perf_counter() - t0, jobs, info, settings)
