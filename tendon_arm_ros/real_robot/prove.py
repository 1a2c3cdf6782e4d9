"""The blind prover on a real robot's recording (``tendon-arm prove --real``).

The simulated prover (:mod:`tendon_arm_ros.diagnosis.prove`) conceals an effect in a
recording that a simulator made.  Here the recording is the robot's own: a known
mismatch of known size is concealed in it, and the robot's own unexplained residual
against its calibrated model stays underneath.  Per run:

1. the training recording is read through its mapping and the arm is calibrated on it
   as ``real-chain`` does (:func:`reference`; cached per run, optionally on disk); the
   recording is mapped into the base frame through the fitted registration, so the
   reference model is the calibrated arm without a registration.  By default the
   reference is the *diagnosed and saturated* arm: ``real-chain``'s doctor is run on the
   unconcealed recording and the physics it names (on v4 a servo play, spool gains and a
   rest bend) joins the reference, and so does the robot's own share of every stateless
   actuation and capture candidate, fitted on the whole recording (:func:`saturated`),
   so the residual left underneath is what no effect explains;
2. the marker noise floor is *measured* on the recording (:func:`measured_noise_floor`:
   the scatter of the calibrated model's residual about a local quadratic along
   consecutive samples of one pattern, as ``real-chain`` measures it), and the doctor
   is given it;
3. every trial (:func:`plan`) takes the recording's patterns (all by default, or a
   random subset), splits them at random into fit and held-out patterns (no pattern in
   both), and conceals one effect at a random size on top of the reference's own
   effects, or nothing (a null):

   * actuation (a servo's zero offset, a spool gain, two tendons' columns swapped, a
     time shift between the streams): the recorded inputs are replaced by what a
     recording with that mismatch would hold, ``Terms.report`` (the effect's inverse),
     so that the reference with the effect on top maps them back onto what the robot
     was driven with;
   * measurement (a marker offset, a turned capture frame, a scale error): the markers
     are moved as the effect's model says (a frame or scale change applied to the
     measured points; a marker offset along the reference model's frame at the tip);
   * physics (a tip payload, gravity in a tilted base's direction): the reference
     model's difference with and without the effect is added to the measured markers;

4. the doctor (public API, ``Doctor(...).fit(recording, arm, heldout=mask)``) is run
   blind against the reference arm on the trial's recording, with the same candidates
   and gates every trial (:data:`TRIAL_RULES`), and scored: the verdict against the
   concealed effect, the true values against the reported 95 % intervals, the held-out
   RMS before and after.

The truth never reaches the doctor: it gets a recording and an arm, nothing else.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import time
from collections import defaultdict
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..model.arm_file import load_arm
from ..model.displacement import DisplacementModel
from ..model.effects import Terms, Truth, effect, terms_of
from ..model.params import ArmParams
from ..recordings import Recording
from ..recordings.third_party import load_mapping, read_third_party
from .chain import (
    center_registration,
    diagnose_own,
    fit_on_every_pattern,
    in_base_frame,
    measure_noise_floor,
    predict,
    refit_on_train,
    usable,
    with_model_tensions,
)

NULL = "none"
#: the effects a real recording can carry concealed (issue 22 section 4)
ACTUATION = ("zero_offset", "spool_gain", "tendon_swap", "time_offset")
MEASUREMENT = ("marker_offset", "capture_frame", "capture_scale")
PHYSICS = ("tip_load", "gravity")
REAL_EFFECTS = ACTUATION + MEASUREMENT + PHYSICS
#: what the doctor tries in every trial (it is never told which one is concealed)
DEFAULT_CANDIDATES = REAL_EFFECTS
NULL_SHARE = 0.2
#: patterns drawn per trial (0: every pattern of the recording).  The reference is
#: calibrated on the whole recording, so a subset of its patterns carries a registration-
#: like bias of its own that measurement effects fit on nulls; with every pattern each
#: trial differs by its held-out split (and by what is concealed)
PATTERNS_PER_TRIAL = 0
HELDOUT_SHARE = 0.35
FIT_SAMPLES = 200  # training rows the doctor fits each candidate on
#: the gates in every trial: a held-out improvement consistent across the held-out
#: patterns (a one-sided signed-rank test over them at this level) instead of the doctor's
#: relative gates (``--gates relative``: 10 % lower and 30 % of the excess over the floor,
#: which under a residual of the robot's own 13x the floor cannot name anything below
#: about 2 mm, docs/real_data.md), with the information criterion as before.
#: ``real-chain``'s looser relative gates: ``REAL_ARM_RULES``, ``--gates real``
TRIAL_RULES: dict[str, float] = {"significance": 0.01}
RELATIVE_RULES: dict[str, float] = {}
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
    """3-D RMS of the marker noise, measured on the recording the way ``real-chain``
    measures it (:func:`~.chain.measure_noise_floor`: the scatter of the reference
    model's residual about a local quadratic along consecutive samples of one pattern)."""
    noise = measure_noise_floor(arm, rec)
    if noise is None:
        raise ValueError(f"{rec.source}: too few runs of five consecutive samples of one "
                         "pattern to measure the noise floor")
    return noise.floor_m, "measured: " + noise.method


#: effects whose parameters compose additively (to first order) with the robot's own
#: values; a spool gain composes as a product; gravity's density and direction do not
#: compose into one gravity (two fields), so its truth is the concealed value alone
ADDITIVE = ("zero_offset", "time_offset", "marker_offset", "capture_frame", "capture_scale")
OWN_FIT_SAMPLES = 150
#: keys of an effect's body that say where it acts (a marker's station), not how much
WHERE_KEYS = ("station",)


def own_values(arm: ArmParams, rec: Recording, noise_floor: float,
               candidates: Sequence[str], seed: int = 0,
               rules: Mapping[str, float] | None = None
               ) -> tuple[dict[str, dict[str, float]], str]:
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
                 holdout_fraction=HELDOUT_SHARE,
                 **(TRIAL_RULES if rules is None else rules)).fit(rec, arm)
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


#: the effects whose robot's own share the default reference carries (``saturate``):
#: the stateless actuation and capture effects, which compose with a concealed value
SATURATE = ("zero_offset", "spool_gain", "time_offset", "marker_offset", "capture_frame",
            "capture_scale")


def entry_values(arm: ArmParams, name: str) -> dict[str, float]:
    """The doctor's parameters (by name) of the arm's own ``effects`` entry ``name``:
    the inverse of the effect's ``to_block``, checked by mapping them back."""
    e = effect(name)
    entry = dict(arm.effects[name])
    params = e.parameters(arm)
    # the fields in the order the effect writes them (a file may list them otherwise)
    template = e.to_block(arm, np.array([p.initial for p in params]))
    leaves = [np.ravel(np.asarray(entry[k], float)) for k, v in template.items()
              if k in entry and k not in WHERE_KEYS and not isinstance(v, str)]
    x = np.concatenate(leaves) if leaves else np.zeros(0)
    back = e.to_block(arm, x) if x.size == len(params) else None
    if back is None or any(not np.allclose(np.asarray(back.get(k, v), float),
                                           np.asarray(v, float))
                           for k, v in entry.items() if not isinstance(v, str)):
        raise ValueError(f"prove --real: the reference's {name} entry {entry} is not one "
                         "the doctor's parameters of that effect describe")
    return {p.name: float(v) for p, v in zip(params, x, strict=True)}


def saturated(arm: ArmParams, rec: Recording, floor: float, names: Sequence[str],
              max_samples: int = 1000) -> dict[str, Any]:
    """The robot's own share of every one of ``names`` the arm does not carry yet, fitted
    jointly on the whole recording (every pattern keeping its share of at most
    ``max_samples`` rows) on top of the arm's own effects: the effects block to add.

    A reference with it is the robot as characterised: whatever of its residual these
    effects can explain is in the model, so what is left underneath is orthogonal to
    them (to first order), and a concealed value on top is a change of the robot, which
    the doctor's estimate adds to the robot's own."""
    todo = [n for n in names if n not in arm.effects]
    if not todo:
        return {}
    fit = fit_on_every_pattern(arm, rec, floor, todo, max_samples)
    if fit.failed:
        raise RuntimeError(f"prove --real: the robot's own {' + '.join(todo)} could not be "
                           f"fitted on the recording ({fit.note})")
    return _plain(fit.block)


def _digest(*paths: Path, extra: str = "") -> str:
    h = hashlib.sha256(extra.encode())
    for p in paths:
        h.update(Path(p).read_bytes())
    return h.hexdigest()[:16]


def _cached_json(calibrated: Path | None, prefix: str, key: str,
                 compute: Callable[[], Any]) -> Any:
    """``compute()``, kept as JSON beside the cached calibration ``calibrated`` (named by
    ``prefix``, the calibration's key and a digest of ``key``) and read from there by the
    next run; computed every time without a cache."""
    if calibrated is None:
        return _plain(compute())
    path = calibrated.with_name(calibrated.name.replace("calibrated_", prefix).replace(
        ".yaml", f"_{_digest(extra=key)}.json"))
    if path.exists():
        return json.loads(path.read_text())
    value = _plain(compute())
    path.write_text(json.dumps(value))
    return value


def reference(recording_path: str | Path, mapping_path: str | Path, arm_path: str | Path,
              *, calibrated_path: str | Path | None = None, cache_dir: str | Path | None = None,
              fit: str = DEFAULT_FIT, max_fit_samples: int = 1000, max_nfev: int = 60,
              own_candidates: Sequence[str] = (), diagnosed: bool = False,
              diagnose_candidates: Sequence[str] | None = None,
              saturate: Sequence[str] = (),
              rules: Mapping[str, float] | None = None,
              progress: Callable[[str], None] | None = None) -> Reference:
    """Calibrate the arm on the recording as ``real-chain`` does (every pose group keeps
    its share of at most ``max_fit_samples`` samples), or load ``calibrated_path``, or
    the calibration cached in ``cache_dir`` for the same files and settings.

    ``diagnosed``: the reference is the arm after ``real-chain``'s doctor (its effects,
    chosen on this recording's grouped folds and refitted on all of it as the chain does,
    added to the calibrated arm; cached in ``cache_dir`` too), so that the robot's own
    physics the chain names is part of the reference and the residual left underneath is
    what no effect explains.  An arm file given as ``calibrated_path`` that carries an
    ``effects:`` block (``real-chain``'s ``diagnosed_arm.yaml``) is such a reference
    already.  ``diagnose_candidates``: what that doctor tries (default: the chain's
    candidates for servo-driven arms).  ``saturate``: effects whose robot's own share is
    fitted on the whole recording and added to the reference (:func:`saturated`; cached
    too); the robot's own value of a concealed parameter is then the reference's entry.
    ``rules``: the trials' gates, which the doctor on the unconcealed recording
    (:func:`own_values`) uses too."""
    from ..calibration.arm_fit import Calibrator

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
    # the floor as the chain measures it: on the calibrated arm's residual
    floor, how = measured_noise_floor(arm.replace(effects={}), rec_b)
    if diagnosed and not arm.effects:
        options = None if diagnose_candidates is None else \
            {"candidates": list(diagnose_candidates)}
        t1 = time.perf_counter()

        def diagnose() -> dict[str, Any]:
            doctor = diagnose_own(arm, rec_b, floor, doctor_options=options)
            return refit_on_train(doctor, arm, rec_b, floor, max_fit_samples)[0]

        effects = _cached_json(cached, "diagnosed_effects_", f"refit|{options}", diagnose)
        arm = arm.replace(effects=effects)
        say(f"reference: the chain's doctor on the recording names "
            f"{' + '.join(effects) or 'nothing'} ({time.perf_counter() - t1:.1f} s)")
    entries: dict[str, dict[str, float]] = {}
    if saturate:
        what = json.dumps([_plain(dict(arm.effects)), list(saturate)], sort_keys=True)
        t1 = time.perf_counter()
        extra = _cached_json(cached, "saturated_", what,
                             lambda: saturated(arm, rec_b, floor, saturate, max_fit_samples))
        arm = arm.replace(effects={**dict(arm.effects), **extra})
        entries = {n: entry_values(arm, n) for n in saturate if n in arm.effects}
        say(f"reference: the robot's own {' + '.join(extra) or 'nothing new'} fitted on "
            f"the whole recording ({time.perf_counter() - t1:.1f} s)")
    pred = predict(arm, rec_b)
    own = float(np.sqrt(np.nanmean(np.sum((rec_b.markers - pred) ** 2, axis=2))))
    say(f"reference: residual {1e3 * own:.2f} mm RMS, noise floor {1e3 * floor:.3f} mm ({how})")
    t1 = time.perf_counter()
    values, verdict = own_values(arm, rec_b, floor, own_candidates, rules=rules)
    if saturate:  # the robot's own share is the reference's: the doctor's run is the check
        values = entries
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
    size = ids.size if n_patterns <= 0 else min(n_patterns, ids.size)
    pick = rng.choice(ids, size=size, replace=False)
    sub = rec.select(np.isin(groups, pick))
    n_out = max(1, round(HELDOUT_SHARE * pick.size))
    held = np.isin(sub.pose_groups(), np.unique(sub.pose_groups())[
        rng.choice(pick.size, size=n_out, replace=False)])
    return sub, held


def combined(name: str, own: Mapping[str, Any], concealed: Mapping[str, Any]
             ) -> dict[str, Any]:
    """The body of effect ``name`` that a reference already carrying ``own`` (its body
    of the same effect, or nothing) holds with ``concealed`` on top: a spool gain
    multiplies, an additive effect adds, anything else cannot be stacked."""
    if not own:
        return dict(concealed)
    if name == "spool_gain":
        return {"gain": (np.asarray(own["gain"], float)
                         * np.asarray(concealed["gain"], float)).tolist()}
    if name in ADDITIVE:
        out = {}
        for k, v in concealed.items():
            if k in WHERE_KEYS:  # where the effect acts, not how much: one place
                if k in own and not np.allclose(np.asarray(own[k], float),
                                                np.asarray(v, float)):
                    raise ValueError(f"prove --real: cannot conceal {name} at {k} {v} on a "
                                     f"reference whose own {name} is at {own[k]}")
                out[k] = v
            else:
                out[k] = (np.asarray(own.get(k, 0.0), float) + np.asarray(v, float)).tolist()
        return out
    raise ValueError(f"prove --real: cannot conceal {name} on a reference that already "
                     f"has its own {name} (it does not compose with itself)")


def _stateless(terms: Terms) -> Terms:
    return replace(terms, transmissions=[t for t in terms.transmissions if not t.stateful])


def conceal(arm: ArmParams, rec: Recording, name: str, rng: np.random.Generator
            ) -> tuple[Recording, Truth, float]:
    """``rec`` with the effect ``name`` concealed at a random size (its own
    ``Effect.conceal``), the truth, and the RMS (m) by which it moved the markers the
    reference model predicts (the size of the mismatch as the doctor sees it).

    The reference may carry effects of its own (``arm.effects``: the robot's physics the
    chain named); the concealed effect goes on top of them, composed the way the doctor
    composes a candidate with the arm's block (a candidate replaces the arm's entry of
    the same name, so that entry holds the robot's own value and the concealed one
    together, :func:`combined`)."""
    truth = Truth([name])
    e = effect(name)
    e.conceal(arm, rng, truth)
    block = truth.block
    own = dict(arm.effects)
    full = {**own, name: combined(name, own.get(name, {}), block[name])}
    terms = terms_of(block, arm.n_sections)
    out = rec.select(np.arange(rec.n_samples))
    before = predict(arm, rec)
    if terms.recording or terms.transmissions:
        # what a recording with this mismatch holds: the inputs for which the reference
        # with the effect on top drives the arm as the reference drove it from the
        # recorded ones (the stateless servo terms inverted; a play keeps its history)
        own_t = _stateless(terms_of(own, arm.n_sections))
        full_t = _stateless(terms_of(full, arm.n_sections))
        driven = own_t.transmit(own_t.unrecord(rec.displacements, displacement=True,
                                               time=rec.time), displacement=True)
        out.displacements = full_t.report(driven, rec.time, displacement=True)
        model = DisplacementModel(arm, strict=False)
        t = model.tensions(out.displacements)
        out.tensions = np.where(np.isfinite(t), t, rec.tensions)
        after = predict(arm, out)
        size = before - after  # what the reference model now gets wrong
    elif terms.capture and not any(term.needs_frames for term in terms.capture):
        moved = rec.markers
        for term in terms.capture:
            moved = term.apply(moved, None, rec.marker_stations, arm.n_sections)
        size = moved - rec.markers
        out.markers = moved
    else:  # a marker on the backbone's frame, or a physical effect: the model's difference
        size = predict(arm.replace(effects=full), rec) - before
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
                   fit_samples: int = FIT_SAMPLES, max_effects: int = 1,
                   rules: Mapping[str, float] | None = None) -> RealTrialResult:
    """Draw the trial's patterns, conceal, diagnose blind, score."""
    from ..diagnosis.doctor import Doctor
    rng = np.random.default_rng(spec.seed)
    sub, held = _subset(ref.recording, rng, spec.patterns)
    arm = ref.arm
    if spec.effect is None:
        rec, truth, size = sub, Truth([]), 0.0
    else:
        rec, truth, size = conceal(arm, sub, spec.effect, rng)
    pred = predict(arm, sub)
    own = float(np.sqrt(np.nanmean(np.sum((sub.markers - pred)[held] ** 2, axis=-1))))
    label = spec.effect or NULL
    res = RealTrialResult(spec.index, label, "", False, size, rec.n_samples, int(held.sum()),
                          own, block=_plain(truth.block))
    t0 = time.perf_counter()
    try:
        doc = Doctor(list(candidates), settle=False, noise_floor_m=ref.noise_floor_m,
                     max_effects=max_effects, max_fit_samples=fit_samples,
                     max_starts=MAX_STARTS, seed=spec.seed % 1000,
                     **(TRIAL_RULES if rules is None else rules)).fit(rec, arm, heldout=held)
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
               f"({s['jobs']} jobs); reference: the calibrated arm"
               + "".join(f" + {e}" for e in ref.get("reference_effects", {}))
               + f", residual {1e3 * ref['own_rms_m']:.2f} mm RMS, "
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
               max_effects: int = 1, rules: Mapping[str, float] | None = None,
               specs: Sequence[RealTrialSpec] | None = None,
               ref: Reference | None = None, log_path: str | Path | None = None,
               diagnosed: bool = True, saturate: Sequence[str] | None = None,
               progress: Callable[[str], None] | None = None) -> RealProofReport:
    """Calibrate once (:func:`reference`), then run the trials (joblib, ``jobs``);
    ``log_path``: every trial's result appended there as one JSON line when it ends.
    ``saturate``: the effects whose robot's own share the reference carries (default:
    those of :data:`SATURATE` among the candidates; () for none)."""
    say = progress or (lambda msg: None)
    t0 = time.perf_counter()
    rules = dict(TRIAL_RULES if rules is None else rules)
    if saturate is None:
        saturate = tuple(n for n in SATURATE if n in candidates)
    if ref is None:
        ref = reference(recording_path, mapping_path, arm_path, calibrated_path=calibrated_path,
                        cache_dir=cache_dir, own_candidates=candidates,
                        diagnosed=diagnosed, saturate=saturate, rules=rules, progress=say)
    specs = list(specs) if specs is not None else plan(trials, seed, effects, null_share,
                                                       patterns)
    results: list[RealTrialResult] = []
    if jobs == 1:
        gen = (run_real_trial(s, ref, tuple(candidates), fit_samples, max_effects, rules)
               for s in specs)
    else:
        import joblib

        gen = joblib.Parallel(n_jobs=jobs, return_as="generator")(
            joblib.delayed(run_real_trial)(s, ref, tuple(candidates), fit_samples, max_effects,
                                           rules)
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
            "own_values": ref.own, "own_verdict": ref.own_verdict or NULL,
            "reference_effects": _plain(dict(ref.arm.effects))}
    settings = {"trials": len(specs), "seed": seed, "candidates": list(candidates),
                "effects": list(effects), "null_share": null_share, "patterns": patterns,
                "heldout_share": HELDOUT_SHARE, "fit_samples": fit_samples,
                "max_starts": MAX_STARTS, "max_effects": max_effects,
                "rules": rules}
    return RealProofReport(results, time.perf_counter() - t0, jobs, info, settings)
