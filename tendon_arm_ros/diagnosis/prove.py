"""The blind prover: recordings with a concealed effect, diagnosed blind.

Each trial draws a hidden truth (one effect, sometimes two, sometimes none) at a
random magnitude, generates a recording of the default excitation schedule from
the higher-fidelity source, adds marker noise and small nuisance errors in
other arm parameters, writes the recording as a CSV and the *nominal* arm as a
YAML file into a temporary directory, and hands the doctor only those two file
paths (:func:`tendon_arm_ros.diagnosis.doctor.diagnose_file`).  The truth stays
in this module; the doctor's modules never import it (a test checks).

Sources of the truth, per effect:

* **physics** (the Cosserat-rod simulator in ``tendon_arm_ros.physics``) for
  every effect it implements: gravity, tip load, friction (``simulate_sequence``),
  torsion (helical routing with finite GJ), plane offset, non-constant curvature
  (EI profile), routing radius (tendon radius error) and the load cells
  (``reported_tensions``);
* the effects the simulator does not have are made by perturbing the arm or the
  sensor around the simulator: ``stiffness`` (B scaled), ``axial_compliance``
  (K scaled), ``backlash`` (a dead band on the tensions the rod feels), and
  ``coupling``: the truth is the rod (which *is* the consistent coupling rule)
  while the nominal arm the doctor gets says ``variant: paper``.  In every other
  trial the nominal arm says ``variant: consistent``, because without effects
  the rod and the consistent model agree to ~1e-9 m: a ``paper`` nominal would
  hide a coupling mismatch in every trial.
* When ``tendon_arm_ros.physics`` is not importable the prover falls back to the
  doctor's own augmented model as the generator and says so (``source``).
"""

from __future__ import annotations

import json
import math
import tempfile
import time
from collections import Counter, defaultdict
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..model.arm_file import load_arm
from ..model.augmented import AugmentedModel
from ..model.effects import Truth, effect, effect_names, effects, terms_of
from ..model.params import ArmParams
from ..recordings import Recording, write_csv
from ..recordings.excitation_schedule import ScheduleOptions, build_schedule

NULL = "none"
MARKER_STATIONS = np.array([[1, 1.0], [2, 1.0], [3, 0.5], [3, 1.0]])
NUISANCE = 0.001  # relative RMS error of B and r in the truth vs the nominal arm file
SAMPLES_PER_HOLD = 2  # repeated samples at a hold give the doctor its noise floor


def prover_schedule(arm: ArmParams, seed: int, quick: bool = False) -> ScheduleOptions:
    """The excitation the prover records: the recorder's default schedule, shortened
    (``quick``: shorter still, for the test suite)."""
    if quick:
        return ScheduleOptions(steps=2, sweep_angles=6, combined=4, cycles=2, seed=seed)
    return ScheduleOptions(steps=3, sweep_angles=8, combined=8, cycles=2, seed=seed)


def simulated_block(truth: Truth) -> dict[str, Any]:
    """What the simulator gets: every effect of the block it implements."""
    return {k: v for k, v in truth.block.items() if effect(k).simulated}


def draw_effect(name: str, arm: ArmParams, rng: np.random.Generator, truth: Truth) -> None:
    """Add one hidden effect at a random magnitude to ``truth`` (its block entry, in the
    one vocabulary both the simulator and the doctor read): the effect's own
    :meth:`~tendon_arm_ros.model.effects.Effect.conceal`."""
    try:
        e = effect(name)
    except ValueError:
        raise ValueError(f"unknown effect {name!r}") from None
    e.conceal(arm, rng, truth)


MARKER_LAYOUTS = {
    "four": MARKER_STATIONS,
    "two": np.array([[2, 1.0], [3, 1.0]]),
    "tip": np.array([[3, 1.0]]),
}
# effects grouped by where they come from (each effect's ``prover_group``): two-effect
# draws take one from each of two groups, as a real arm combines (a load with a sensor
# error, friction with gravity ...)
PAIR_GROUPS = ("loads", "sensors", "routing", "material", "transmission")


def effect_groups() -> dict[str, tuple[str, ...]]:
    """Group -> its planned effects (``Effect.planned``), by ``prover_rank`` (the order the
    draws depend on)."""
    out = {}
    for group in PAIR_GROUPS:
        members = sorted((e for e in effects() if e.prover_group == group and e.planned),
                         key=lambda e: e.prover_rank)
        if members:
            out[group] = tuple(e.name for e in members)
    return out


FAMILIES = ("single", "paper", "pair", "two_markers", "tip_only", "no_holds", "null")


@dataclass(frozen=True)
class TrialSpec:
    index: int
    seed: int
    effects: tuple[str, ...]
    noise_m: float
    n_samples: int | None = None  # None: the prover schedule's length
    quick: bool = False  # the short schedule (tests)
    candidates: tuple[str, ...] | None = None  # the doctor's candidate list (None: all)
    family: str = "single"
    markers: str = "four"  # MARKER_LAYOUTS key
    schedule: str = "holds"  # 'holds' (the prover schedule) or 'random' (no holds)
    search: Any = None  # the doctor's search strategy (None: its default, the conditional)


def plan_trials(n_trials: int, seed: int, search: Any = None) -> list[TrialSpec]:
    """Trials over the families: single effects (every effect in turn) on the
    ``consistent`` nominal; the ``paper`` nominal (config/arm.yaml) with an effect on
    top (right answer: coupling + the effect); two effects from two different groups;
    two-marker and tip-only recordings; a random schedule without holds; nulls
    (across the layouts and schedules).  Shares: 10 % null, 32 % single, 16 % paper,
    22 % pair, 6 % two markers, 6 % tip only, 8 % no holds."""
    rng = np.random.default_rng(seed)
    shares = {"null": 0.10, "paper": 0.16, "pair": 0.22, "two_markers": 0.06,
              "tip_only": 0.06, "no_holds": 0.08}
    counts = {f: max(1, round(v * n_trials)) for f, v in shares.items()}
    counts["single"] = max(0, n_trials - sum(counts.values()))
    # every registered effect the plan holds (Effect.planned) is drawn
    names = [e for e in effect_names() if effect(e).planned]
    on_top = [e for e in names if effect(e).prover_group is not None]  # over the paper nominal

    def cycle(pool: list[str], k: int) -> list[str]:
        out: list[str] = []
        while len(out) < k:
            out.extend(rng.permutation(pool).tolist())
        return out[:k]

    kinds: list[tuple[str, tuple[str, ...], str, str]] = []  # family, effects, markers, sched
    kinds += [("single", (e,), "four", "holds") for e in cycle(names, counts["single"])]
    kinds += [("paper", ("coupling", e), "four", "holds")
              for e in cycle(on_top, counts["paper"])]
    by_group = effect_groups()
    groups = list(by_group)
    for _ in range(counts["pair"]):
        ga, gb = rng.choice(groups, size=2, replace=False)
        kinds.append(("pair", (str(rng.choice(by_group[ga])),
                               str(rng.choice(by_group[gb]))), "four", "holds"))
    kinds += [("two_markers", (e,), "two", "holds") for e in cycle(on_top, counts["two_markers"])]
    kinds += [("tip_only", (e,), "tip", "holds") for e in cycle(on_top, counts["tip_only"])]
    kinds += [("no_holds", (e,), "four", "random") for e in cycle(on_top, counts["no_holds"])]
    layouts = [("four", "holds"), ("two", "holds"), ("tip", "holds"), ("four", "random")]
    kinds += [("null", (), *layouts[i % len(layouts)]) for i in range(counts["null"])]
    kinds = [kinds[i] for i in rng.permutation(len(kinds))]
    return [TrialSpec(i, int(rng.integers(2**31)), k[1], float(rng.uniform(2e-4, 5e-4)),
                      family=k[0], markers=k[2], schedule=k[3], search=search)
            for i, k in enumerate(kinds)]


def random_schedule(arm: ArmParams, rng: np.random.Generator, n_samples: int = 240,
                    waypoints: int = 30) -> tuple[np.ndarray, np.ndarray]:
    """A random tension path without holds: random waypoints (one to three sections
    loaded, up to the schedule's level) joined by straight lines, one sample per step, so
    no two samples share their tensions.  Returns the tensions and a segment id per
    sample (the path between two waypoints)."""
    from ..recordings.excitation_schedule import default_levels

    levels = np.repeat(default_levels(arm), 3)
    pts = [np.full(arm.n_tendons, 2.0)]
    for _ in range(waypoints):
        active = rng.random(arm.n_tendons) < 0.4
        pts.append(2.0 + active * rng.uniform(0.0, 1.0, arm.n_tendons) * levels)
    per = max(2, n_samples // waypoints)
    seq, seg = [], []
    for k in range(waypoints):
        frac = np.arange(per)[:, None] / per
        seq.append(pts[k] + frac * (pts[k + 1] - pts[k]))
        seg.append(np.full(per, k))
    return np.concatenate(seq), np.concatenate(seg)


def _physics_available() -> bool:
    try:
        from ..physics import simulate_sequence  # noqa: F401
    except ImportError:
        return False
    return True


def _nuisance(arm: ArmParams, rng: np.random.Generator) -> ArmParams:
    """Small errors in B and the tendon radii (0.1 % RMS) on top of the hidden effect."""
    b = arm.bending_stiffness * (1.0 + rng.normal(0.0, NUISANCE, arm.n_sections))
    return arm.replace(bending_stiffness=b,
                       segment_stiffness=tuple(np.array([v]) for v in b),
                       tendon_radii=arm.tendon_radii * (1.0 + rng.normal(0.0, NUISANCE,
                                                                          arm.tendon_radii.shape)))


def generate(spec: TrialSpec, nominal: ArmParams, source: str = "auto"
             ) -> tuple[Recording, ArmParams, Truth, str]:
    """The recording of one trial, the nominal arm the doctor gets, and the truth."""
    rng = np.random.default_rng(spec.seed)
    truth = Truth(list(spec.effects))
    for name in spec.effects:
        if "tension" not in effect(name).drives:
            raise ValueError(f"{name} acts on displacement-driven arms only; the simulated "
                             "prover's arm is driven by tensions")
        draw_effect(name, nominal, rng, truth)
    true_arm = _nuisance(nominal.with_variant("consistent"), rng)
    # the nuisance is part of the truth where it is the same parameter as the effect
    b_ratio = true_arm.bending_stiffness / nominal.bending_stiffness
    r_ratio = (true_arm.tendon_radii / nominal.tendon_radii).mean(axis=1)
    for i in range(nominal.n_sections):
        if "stiffness" in spec.effects:
            truth.recover[f"scale_{i + 1}"] *= float(b_ratio[i])
        if "routing_radius" in spec.effects:
            truth.recover[f"scale_{i + 1}"] += float(r_ratio[i]) - 1.0
    nominal_for_doctor = nominal.with_variant(truth.arm_changes.get("nominal_variant",
                                                                    "consistent"))
    stations = MARKER_LAYOUTS[spec.markers]
    repeats = SAMPLES_PER_HOLD
    if spec.schedule == "random":
        commanded, pose_ids = random_schedule(nominal, rng)
        step = 0.1
        repeats = 1
    else:
        schedule = build_schedule(nominal, prover_schedule(nominal, spec.seed, spec.quick))
        commanded = np.array([p.tensions for p in schedule.sequence])
        pose_ids = np.array([p.pose_id for p in schedule.sequence])
        step = schedule.step_duration / SAMPLES_PER_HOLD
    if spec.n_samples is not None:
        reps = math.ceil(spec.n_samples / (len(commanded) * repeats))
        commanded = np.tile(commanded, (reps, 1))
        pose_ids = np.tile(pose_ids, reps)
    use_physics = source == "physics" or (source == "auto" and _physics_available())
    if use_physics:
        from ..physics import PhysicsParams, reported_tensions, simulate_sequence

        physics = PhysicsParams.from_dict(simulated_block(truth), n_sections=nominal.n_sections)
        shapes = simulate_sequence(true_arm, commanded, physics=physics)
        markers = np.stack([s.markers(stations) for s in shapes])

        def report(true: np.ndarray, time: np.ndarray) -> np.ndarray:
            return reported_tensions(true_arm, true, physics, time)
        used = "physics"
    else:  # the doctor's own model as the generator (it reads the same block)
        model = AugmentedModel(true_arm, {k: v for k, v in truth.block.items()
                                          if effect(k).simulated and not effect(k).reading})
        sensors = terms_of({k: v for k, v in truth.block.items() if effect(k).reading},
                           nominal.n_sections)

        def report(true: np.ndarray, time: np.ndarray) -> np.ndarray:
            return sensors.report(true, time)
        markers = model.markers(commanded, stations)
        used = "augmented"
    if "coupling" in spec.effects:
        used += "+paper nominal"
    markers = np.repeat(markers, repeats, axis=0)
    markers = markers + rng.normal(0.0, spec.noise_m, markers.shape)
    commanded = np.repeat(commanded, repeats, axis=0)
    segment = np.repeat(pose_ids, repeats)
    if spec.n_samples is not None:
        markers, commanded, segment = (markers[:spec.n_samples], commanded[:spec.n_samples],
                                       segment[:spec.n_samples])
    t = np.arange(commanded.shape[0]) * step
    # what the sensors and the recording make of the true tensions (a time offset shifts
    # the recorded stream along t); a load cell cannot report much below zero (a slack
    # tendon reads its bias)
    reported = np.maximum(report(commanded, t), -5.0)
    rec = Recording(time=t, tensions=reported, marker_stations=stations,
                    markers=markers, segment=segment,
                    metadata={"generator": "tendon-arm prove", "trial": str(spec.index)},
                    source=f"trial_{spec.index}.csv")
    return rec, nominal_for_doctor, truth, used


@dataclass
class TrialResult:
    index: int
    truth: list[str]
    verdict: list[str]
    correct: bool
    source: str
    recovered: dict[str, bool] = field(default_factory=dict)
    baseline_heldout_m: float = math.nan
    final_heldout_m: float = math.nan
    seconds: float = 0.0
    generate_seconds: float = 0.0
    warnings: list[str] = field(default_factory=list)
    error: str = ""
    family: str = "single"
    status: str = ""
    noise_floor_m: float = math.nan
    #: per recovered parameter: [truth, estimate, interval low, interval high]
    checks: dict[str, list[float]] = field(default_factory=dict)
    pose_groups: int = 0

    @property
    def excess_reduction(self) -> float:
        """The share of the baseline's error above the noise floor that the final model
        removed, ``1 - e_final / e_baseline`` with ``e = sqrt(rms^2 - floor^2)``: the
        held-out RMS itself cannot fall below the floor, so an effect whose signature is
        near it cannot halve the RMS however well it is modelled.  NaN when the baseline
        is already within the floor."""
        floor = self.noise_floor_m if math.isfinite(self.noise_floor_m) else 0.0
        before = self.baseline_heldout_m ** 2 - floor ** 2
        if not (math.isfinite(before) and before > 0 and math.isfinite(self.final_heldout_m)):
            return math.nan
        after = max(self.final_heldout_m ** 2 - floor ** 2, 0.0)
        return 1.0 - math.sqrt(after / before)

    @property
    def truth_label(self) -> str:
        return "+".join(self.truth) or NULL

    @property
    def verdict_label(self) -> str:
        return "+".join(self.verdict) or NULL


def _as_list(verdict: str | list[str]) -> list[str]:
    if verdict == NULL:
        return []
    return [verdict] if isinstance(verdict, str) else list(verdict)


def run_trial(spec: TrialSpec, nominal_path: str | None = None, source: str = "auto"
              ) -> TrialResult:
    """Generate, write to files, diagnose blind from the files, and score."""
    from .doctor import diagnose_file

    nominal = load_arm(nominal_path)
    t0 = time.perf_counter()
    rec, nominal_for_doctor, truth, used = generate(spec, nominal, source)
    t_gen = time.perf_counter() - t0
    with tempfile.TemporaryDirectory(prefix="tendon_arm_prove_") as tmp:
        csv_path = write_csv(rec, Path(tmp) / "recording.csv")
        arm_path = Path(tmp) / "nominal_arm.yaml"
        nominal_for_doctor.save(arm_path)
        del rec  # the doctor reads the files, nothing else
        t1 = time.perf_counter()
        try:
            doc = diagnose_file(csv_path, arm_path, seed=spec.seed % 1000,
                                candidates=spec.candidates, search=spec.search)
        except Exception as exc:  # a crash is a failed trial, reported, not a failed run
            return TrialResult(spec.index, truth.effects, [], False, used,
                               error=f"{type(exc).__name__}: {exc}",
                               generate_seconds=t_gen, family=spec.family)
        seconds = time.perf_counter() - t1
    d = doc.diagnosis_.to_dict()
    verdict = _as_list(d["verdict"])
    correct = sorted(verdict) == sorted(truth.effects)
    recovered: dict[str, bool] = {}
    checks: dict[str, list[float]] = {}
    if correct and verdict:
        chosen = next(f for f in d["findings"] if f["accepted"])
        for name, value in truth.recover.items():
            lo, hi = chosen["intervals"].get(name, [math.nan, math.nan])
            recovered[name] = _inside(name, value, lo, hi)
            checks[name] = [float(value), float(chosen["parameters"].get(name, math.nan)),
                            float(lo), float(hi)]
    return TrialResult(spec.index, truth.effects, verdict, correct, used, recovered,
                       d["baseline"]["heldout_rms_m"], d["final_model"]["heldout_rms_m"],
                       seconds, t_gen, d["warnings"], family=spec.family,
                       status=d.get("status", ""),
                       noise_floor_m=float(d.get("noise_floor_m") or math.nan),
                       checks=checks, pose_groups=int(np.unique(doc.groups_).size))


def _inside(name: str, value: float, lo: float, hi: float) -> bool:
    """``value`` in ``[lo, hi]``; an azimuth interval may wrap through +-180 degrees
    (``lo > hi``)."""
    if name.startswith("azimuth") and lo > hi:
        return bool(value >= lo or value <= hi)
    return bool(lo <= value <= hi)


@dataclass
class ProofReport:
    results: list[TrialResult]
    seconds: float
    jobs: int
    backend: str

    def summary(self) -> dict[str, Any]:
        res = self.results
        labels = sorted({r.truth_label for r in res} | {r.verdict_label for r in res})
        confusion = {t: dict(Counter(r.verdict_label for r in res if r.truth_label == t))
                     for t in sorted({r.truth_label for r in res})}
        single = [r for r in res if len(r.truth) == 1]
        nulls = [r for r in res if not r.truth]
        present = [r for r in res if r.truth and r.error == ""]
        per_effect: dict[str, dict[str, Any]] = {}
        groups: dict[str, list[TrialResult]] = defaultdict(list)
        for r in res:
            groups[r.truth_label].append(r)
        for label, rs in sorted(groups.items()):
            rec = [v for r in rs for v in r.recovered.values()]
            trials_recovered = [all(r.recovered.values()) for r in rs if r.recovered]
            red = [1 - r.final_heldout_m / r.baseline_heldout_m for r in rs
                   if r.truth and math.isfinite(r.baseline_heldout_m) and r.baseline_heldout_m > 0]
            per_effect[label] = {
                "trials": len(rs), "correct": sum(r.correct for r in rs),
                "accuracy": sum(r.correct for r in rs) / len(rs),
                "parameters_in_interval": (sum(rec) / len(rec)) if rec else None,
                "trials_all_parameters_in_interval": (sum(trials_recovered)
                                                      / len(trials_recovered))
                if trials_recovered else None,
                "median_heldout_before_m": float(np.median([r.baseline_heldout_m for r in rs])),
                "median_heldout_after_m": float(np.median([r.final_heldout_m for r in rs])),
                "median_reduction": float(np.median(red)) if red else None,
                "sources": sorted({r.source for r in rs}),
            }
        per_family: dict[str, dict[str, Any]] = {}
        fam: dict[str, list[TrialResult]] = defaultdict(list)
        for r in res:
            fam[r.family].append(r)
        for name, rs in sorted(fam.items()):
            red = [1 - r.final_heldout_m / r.baseline_heldout_m for r in rs
                   if r.truth and math.isfinite(r.baseline_heldout_m) and r.baseline_heldout_m > 0]
            rec = [all(r.recovered.values()) for r in rs if r.recovered]
            per_family[name] = {
                "trials": len(rs), "correct": sum(r.correct for r in rs),
                "accuracy": sum(r.correct for r in rs) / len(rs),
                "trials_all_parameters_in_interval": (sum(rec) / len(rec)) if rec else None,
                "reduced_50pct_fraction": float(np.mean(np.array(red) >= 0.5)) if red else None,
                "partly_explained": sum(r.status == "partly_explained" for r in rs)}
        two = [r for r in res if len(r.truth) == 2]
        all_rec = [v for r in res if r.correct for v in r.recovered.values()]
        trial_rec = [all(r.recovered.values()) for r in res if r.correct and r.recovered]
        reductions = [1 - r.final_heldout_m / r.baseline_heldout_m for r in present
                      if r.baseline_heldout_m > 0]
        excess = [r.excess_reduction for r in present if math.isfinite(r.excess_reduction)]
        return {
            "trials": len(res), "seconds": self.seconds, "jobs": self.jobs,
            "backend": self.backend, "labels": labels,
            "top1_accuracy": sum(r.correct for r in res) / max(len(res), 1),
            "single_effect_accuracy": sum(r.correct for r in single) / max(len(single), 1),
            "two_effect_accuracy": sum(r.correct for r in two) / max(len(two), 1),
            "per_family": per_family,
            "null_trials": len(nulls),
            "null_false_positive_rate": (sum(bool(r.verdict) for r in nulls) / len(nulls))
            if nulls else None,
            "parameter_recovery": (sum(all_rec) / len(all_rec)) if all_rec else None,
            "trial_recovery": (sum(trial_rec) / len(trial_rec)) if trial_rec else None,
            "heldout_reduction_median": float(np.median(reductions)) if reductions else None,
            "heldout_reduced_50pct_fraction": (float(np.mean(np.array(reductions) >= 0.5))
                                               if reductions else None),
            # the same on the error above the noise floor (see TrialResult.excess_reduction)
            "excess_reduced_50pct_fraction": (float(np.mean(np.array(excess) >= 0.5))
                                              if excess else None),
            "excess_within_noise_trials": len(present) - len(excess),
            "diagnosis_seconds_median": float(np.median([r.seconds for r in res])) if res else 0,
            "diagnosis_seconds_max": float(max((r.seconds for r in res), default=0.0)),
            "generation_seconds_median": float(np.median([r.generate_seconds for r in res]))
            if res else 0,
            "errors": [f"trial {r.index}: {r.error}" for r in res if r.error],
            "confusion": confusion, "per_effect": per_effect,
            "sources": dict(Counter(r.source for r in res)),
        }

    def to_dict(self) -> dict[str, Any]:
        return {"summary": self.summary(), "trials": [asdict(r) | {
            "truth_label": r.truth_label, "verdict_label": r.verdict_label}
            for r in self.results]}

    def text(self) -> str:
        s = self.summary()

        def pct(v: float | None) -> str:
            return "-" if v is None else f"{100 * v:.1f} %"

        out = [f"tendon-arm prove: {s['trials']} trials in {s['seconds']:.0f} s "
               f"({s['jobs']} jobs, {s['backend']}); sources: "
               + ", ".join(f"{k} {v}" for k, v in s["sources"].items()), ""]
        truths = sorted(s["confusion"])
        cols = sorted({v for row in s["confusion"].values() for v in row})
        width = max(len(c) for c in [*truths, *cols, "truth \\ diagnosed"]) + 1
        abbrev = {c: c[:9] for c in cols}
        out.append("Confusion matrix (rows: hidden truth, columns: diagnosis)")
        out.append("truth \\ diagnosed".ljust(width) + " ".join(abbrev[c].rjust(9) for c in cols))
        for t in truths:
            row = s["confusion"][t]
            out.append(t.ljust(width) + " ".join(str(row.get(c, "")).rjust(9) for c in cols))
        out.append("")
        out.append(f"{'hidden effect':{width}} trials  top-1   params-in-95%  trials-all-in  "
                   "held-out before -> after (median)   reduction")
        for label, e in s["per_effect"].items():
            pin = "-" if e["parameters_in_interval"] is None else \
                f"{100 * e['parameters_in_interval']:.0f} %"
            tin = "-" if e["trials_all_parameters_in_interval"] is None else \
                f"{100 * e['trials_all_parameters_in_interval']:.0f} %"
            red = "-" if e["median_reduction"] is None else f"{100 * e['median_reduction']:.0f} %"
            out.append(f"{label:{width}} {e['trials']:6d}  {100 * e['accuracy']:4.0f} %  "
                       f"{pin:>13}  {tin:>13}  {e['median_heldout_before_m'] * 1e3:8.2f} mm -> "
                       f"{e['median_heldout_after_m'] * 1e3:6.2f} mm {red:>18}")
        out.append("")
        out.append(f"{'family':14s} trials  top-1  all-params-in-95%  reduced>=50%  partly")
        for name, e in s["per_family"].items():
            out.append(f"{name:14s} {e['trials']:6d}  {pct(e['accuracy']):>6}  "
                       f"{pct(e['trials_all_parameters_in_interval']):>17}  "
                       f"{pct(e['reduced_50pct_fraction']):>12}  {e['partly_explained']:6d}")
        out.append("")
        out += [f"top-1 correct (all trials): {pct(s['top1_accuracy'])}   "
                f"(single-effect trials: {pct(s['single_effect_accuracy'])}; two-effect "
                f"trials: {pct(s['two_effect_accuracy'])})",
                f"null false-positive rate: {pct(s['null_false_positive_rate'])} "
                f"of {s['null_trials']} null trials",
                f"parameter recovery (true value in the 95 % interval, correct diagnoses): "
                f"{pct(s['parameter_recovery'])} of parameters, {pct(s['trial_recovery'])} of "
                "trials with every parameter inside",
                f"held-out RMS reduction when an effect is present: median "
                f"{pct(s['heldout_reduction_median'])}; reduced >= 50 % in "
                f"{pct(s['heldout_reduced_50pct_fraction'])} of those trials; the error above "
                f"the noise floor reduced >= 50 % in {pct(s['excess_reduced_50pct_fraction'])} "
                f"({s['excess_within_noise_trials']} trials within the floor already)",
                f"diagnosis time per trial: median {s['diagnosis_seconds_median']:.1f} s, max "
                f"{s['diagnosis_seconds_max']:.1f} s; generation median "
                f"{s['generation_seconds_median']:.1f} s"]
        if s["errors"]:
            out += ["", "errors:", *s["errors"]]
        return "\n".join(out)


def prove(trials: int = 160, seed: int = 0, jobs: int | None = None, backend: str = "loky",
          scheduler: str | None = None, nominal_path: str | None = None, source: str = "auto",
          progress: Callable[[str], None] | None = None,
          specs: Sequence[TrialSpec] | None = None, search: Any = None) -> ProofReport:
    """Run the trials in parallel (joblib; Dask with ``backend='dask'``)."""
    import joblib

    specs = list(specs) if specs is not None else plan_trials(trials, seed, search)
    n_jobs = -1 if jobs is None else int(jobs)
    t0 = time.perf_counter()
    tasks = (joblib.delayed(run_trial)(s, nominal_path, source) for s in specs)
    if backend == "dask":
        if not scheduler:
            raise ValueError("--backend dask needs --scheduler ADDRESS (e.g. tcp://host:8786)")
        from dask.distributed import Client

        with Client(scheduler) as client, joblib.parallel_config(backend="dask"):
            n_jobs = sum(client.nthreads().values()) if jobs is None else n_jobs
            results = []
            for r in joblib.Parallel(n_jobs=n_jobs, return_as="generator")(tasks):
                results.append(r)
                if progress:
                    progress(f"trial {r.index}: {r.truth_label} -> {r.verdict_label} "
                             f"({'ok' if r.correct else 'WRONG'}; {r.seconds:.1f} s)")
    elif backend in ("loky", "threading", "sequential"):
        if backend == "sequential":
            results = [run_trial(s, nominal_path, source) for s in specs]
        else:
            results = []
            par = joblib.Parallel(n_jobs=n_jobs, backend=backend, return_as="generator")
            for r in par(tasks):
                results.append(r)
                if progress:
                    progress(f"trial {r.index}: {r.truth_label} -> {r.verdict_label} "
                             f"({'ok' if r.correct else 'WRONG'}; {r.seconds:.1f} s)")
    else:
        raise ValueError(f"unknown backend {backend!r} (loky, dask, threading, sequential)")
    results.sort(key=lambda r: r.index)
    used_jobs = joblib.effective_n_jobs(n_jobs) if backend != "dask" else n_jobs
    return ProofReport(results, time.perf_counter() - t0, used_jobs, backend)


def report_json(report: ProofReport) -> str:
    return json.dumps(report.to_dict(), indent=2, default=float)
