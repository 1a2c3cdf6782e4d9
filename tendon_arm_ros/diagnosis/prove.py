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

from ..model.augmented import EFFECT_NAMES, STANDARD_GRAVITY, AugmentedModel, play_operator
from ..model.params import ArmParams, load_arm
from .recordings import Recording, write_csv
from .schedule import ScheduleOptions, build_schedule

NULL = "none"
MARKER_STATIONS = np.array([[1, 1.0], [2, 1.0], [3, 0.5], [3, 1.0]])
NUISANCE = 0.001  # relative RMS error of B and r in the truth vs the nominal arm file
SAMPLES_PER_HOLD = 2  # repeated samples at a hold give the doctor its noise floor
PRIMARY_EFFECTS = EFFECT_NAMES  # all thirteen are drawn


def prover_schedule(arm: ArmParams, seed: int, quick: bool = False) -> ScheduleOptions:
    """The excitation the prover records: the recorder's default schedule, shortened
    (``quick``: shorter still, for the test suite)."""
    if quick:
        return ScheduleOptions(steps=2, sweep_angles=6, combined=4, cycles=2, seed=seed)
    return ScheduleOptions(steps=3, sweep_angles=8, combined=8, cycles=2, seed=seed)


@dataclass
class Truth:
    """The sealed answer of one trial."""

    effects: list[str]
    physics: dict[str, Any]  # physics: block the simulator gets
    effects_block: dict[str, Any]  # the same truth in the doctor's parameterisation
    arm_changes: dict[str, Any]  # stiffness / K scale, backlash, nominal variant
    recover: dict[str, float]  # doctor parameter name -> true value (checked in intervals)


def _loguniform(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(np.exp(rng.uniform(np.log(lo), np.log(hi))))


def _signs(rng: np.random.Generator, n: int) -> np.ndarray:
    return rng.choice([-1.0, 1.0], size=n)


def _some_sections(rng: np.random.Generator, n: int) -> np.ndarray:
    mask = np.zeros(n, dtype=bool)
    mask[rng.choice(n, size=rng.integers(1, n + 1), replace=False)] = True
    return mask


def draw_effect(name: str, arm: ArmParams, rng: np.random.Generator, truth: Truth) -> None:
    """Add one hidden effect at a random magnitude to ``truth``."""
    n = arm.n_sections
    if name == "gravity":
        if rng.random() < 0.5:
            tilt = np.zeros(2)
        else:
            angle = np.radians(rng.uniform(10.0, 80.0))
            az = rng.uniform(-np.pi, np.pi)
            tilt = np.tan(angle) * np.array([np.cos(az), np.sin(az)])
        d = np.array([tilt[0], tilt[1], -1.0])
        g = STANDARD_GRAVITY * d / np.linalg.norm(d)
        rho = _loguniform(rng, 0.004, 0.08) * np.array([1.0, 0.7, 0.4])[:n] \
            * rng.uniform(0.8, 1.2, n)
        truth.physics["gravity"] = {"vector": g.tolist(), "linear_density": rho.tolist()}
        truth.effects_block["gravity"] = {"vector": g.tolist(), "linear_density": rho.tolist()}
        truth.recover.update({f"linear_density_{i + 1}": float(rho[i]) for i in range(n)})
        truth.recover.update({"tilt_x": float(tilt[0]), "tilt_y": float(tilt[1])})
    elif name == "tip_load":
        d = rng.normal(size=3)
        f = _loguniform(rng, 0.004, 0.1) * d / np.linalg.norm(d)
        truth.physics["tip_wrench"] = {"force": f.tolist()}
        truth.effects_block["tip_load"] = {"force": f.tolist()}
        truth.recover.update({f"force_{a}": float(v) for a, v in zip("xyz", f, strict=True)})
    elif name == "friction":
        mu = _loguniform(rng, 0.02, 0.3)
        truth.physics["friction"] = {"coefficient": mu}
        truth.effects_block["friction"] = {"coefficient": mu}
        truth.recover["coefficient"] = mu
    elif name == "torsion":
        rate = np.where(_some_sections(rng, n), _signs(rng, n) * np.array(
            [_loguniform(rng, 0.1, 1.5) for _ in range(n)]), 0.0)
        truth.physics["helix_rate"] = rate.tolist()
        truth.physics["torsion"] = {"enabled": True}
        truth.effects_block["torsion"] = {"helix_rate": rate.tolist()}
        truth.recover.update({f"helix_rate_{i + 1}": float(rate[i]) for i in range(n)})
    elif name == "plane_offset":
        off = np.where(_some_sections(rng, n), _signs(rng, n) * np.array(
            [_loguniform(rng, 0.01, 0.25) for _ in range(n)]), 0.0)
        truth.physics["plane_offset"] = off.tolist()
        truth.effects_block["plane_offset"] = {"offset": off.tolist()}
        truth.recover.update({f"offset_{i + 1}": float(off[i]) for i in range(n)})
    elif name == "nonconstant_curvature":
        g = np.where(_some_sections(rng, n), _signs(rng, n) * np.array(
            [_loguniform(rng, 0.1, 1.2) for _ in range(n)]), 0.0)
        truth.physics["ei_profile"] = [[1.0 + gi / 2, 1.0 - gi / 2] for gi in g]
        truth.effects_block["nonconstant_curvature"] = {"ei_gradient": g.tolist()}
        truth.recover.update({f"ei_gradient_{i + 1}": float(g[i]) for i in range(n)})
    elif name == "routing_radius":
        scale = np.where(_some_sections(rng, n), 1.0 + _signs(rng, n) * np.array(
            [_loguniform(rng, 0.02, 0.3) for _ in range(n)]), 1.0)
        err = arm.tendon_radii * (scale[:, None] - 1.0)
        truth.physics["tendon_radius_error"] = err.tolist()
        truth.effects_block["routing_radius"] = {"scale": scale.tolist()}
        truth.recover.update({f"scale_{i + 1}": float(scale[i]) for i in range(n)})
    elif name in ("load_cell_bias", "load_cell_gain"):
        nt = arm.n_tendons
        chosen = np.zeros(nt, dtype=bool)
        chosen[rng.choice(nt, size=rng.integers(2, nt + 1), replace=False)] = True
        lc = truth.physics.setdefault("load_cell", {})
        names = [j[len("tendon_"):] for j in arm.joint_names]
        if name == "load_cell_bias":
            # a negative bias below the pretension would clip the reported tension at 0
            bias = np.where(chosen, _signs(rng, nt) * np.array(
                [_loguniform(rng, 0.3, 6.0) for _ in range(nt)]), 0.0)
            bias = np.maximum(bias, -0.75 * prover_schedule(arm, 0).pretension)
            lc["bias"] = bias.tolist()
            truth.effects_block["load_cell_bias"] = {"bias": bias.tolist()}
            truth.recover.update({f"bias_{k}": float(b) for k, b in zip(names, bias,
                                                                          strict=True)})
        else:
            gain = np.where(chosen, 1.0 + _signs(rng, nt) * np.array(
                [_loguniform(rng, 0.01, 0.15) for _ in range(nt)]), 1.0)
            lc["gain"] = gain.tolist()
            truth.effects_block["load_cell_gain"] = {"gain": gain.tolist()}
            truth.recover.update({f"gain_{k}": float(v) for k, v in zip(names, gain,
                                                                          strict=True)})
    elif name == "stiffness":
        scale = np.where(_some_sections(rng, n), np.exp(_signs(rng, n) * np.array(
            [_loguniform(rng, 0.02, 0.3) for _ in range(n)])), 1.0)
        truth.arm_changes["bending_scale"] = scale.tolist()
        truth.effects_block["stiffness"] = {"scale": scale.tolist()}
        truth.recover.update({f"scale_{i + 1}": float(scale[i]) for i in range(n)})
    elif name == "axial_compliance":
        from .effects import _axial_sections

        secs = _axial_sections(arm)
        scale = np.ones(n)
        for i in secs:
            scale[i] = float(np.exp(rng.choice([-1, 1]) * rng.uniform(0.1, 0.7)))
        truth.arm_changes["axial_scale"] = scale.tolist()
        truth.effects_block["axial_compliance"] = {"scale": scale.tolist()}
        truth.recover.update({f"scale_{i + 1}": float(scale[i]) for i in secs})
    elif name == "backlash":
        width = _loguniform(rng, 0.5, 10.0)
        truth.arm_changes["backlash"] = width
        truth.effects_block["backlash"] = {"width": width}
        truth.recover["width"] = width
    elif name == "coupling":
        truth.arm_changes["nominal_variant"] = "paper"
        truth.effects_block["coupling"] = {"exponent": 1.0}
        truth.recover["exponent"] = 1.0
    else:
        raise ValueError(f"unknown effect {name!r}")


@dataclass(frozen=True)
class TrialSpec:
    index: int
    seed: int
    effects: tuple[str, ...]
    noise_m: float
    n_samples: int | None = None  # None: the prover schedule's length
    quick: bool = False  # the short schedule (tests)
    candidates: tuple[str, ...] | None = None  # the doctor's candidate list (None: all)


def plan_trials(n_trials: int, seed: int, pair_fraction: float = 0.1,
                null_fraction: float = 0.12) -> list[TrialSpec]:
    """Trials cycling through every effect, with null and two-effect trials mixed in."""
    rng = np.random.default_rng(seed)
    specs = []
    effects = list(PRIMARY_EFFECTS)
    order = []
    n_null = max(1, round(null_fraction * n_trials))
    n_pair = round(pair_fraction * n_trials)
    n_single = n_trials - n_null - n_pair
    while len(order) < n_single:
        order.extend(rng.permutation(effects).tolist())
    kinds: list[tuple[str, ...]] = [(e,) for e in order[:n_single]]
    kinds += [()] * n_null
    pairable = [e for e in effects if e not in ("coupling",)]
    for _ in range(n_pair):
        a, b = rng.choice(pairable, size=2, replace=False)
        kinds.append((str(a), str(b)))
    kinds = [kinds[i] for i in rng.permutation(len(kinds))]
    for i, k in enumerate(kinds):
        specs.append(TrialSpec(i, int(rng.integers(2**31)), k,
                               float(rng.uniform(2e-4, 5e-4))))
    return specs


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
    truth = Truth(list(spec.effects), {}, {}, {}, {})
    for name in spec.effects:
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
    if "bending_scale" in truth.arm_changes:
        b = true_arm.bending_stiffness * np.asarray(truth.arm_changes["bending_scale"])
        true_arm = true_arm.replace(bending_stiffness=b,
                                    segment_stiffness=tuple(np.array([v]) for v in b))
    if "axial_scale" in truth.arm_changes:
        true_arm = true_arm.replace(axial_stiffness=true_arm.axial_stiffness
                                    * np.asarray(truth.arm_changes["axial_scale"]))
    nominal_for_doctor = nominal.with_variant(truth.arm_changes.get("nominal_variant",
                                                                    "consistent"))
    schedule = build_schedule(nominal, prover_schedule(nominal, spec.seed, spec.quick))
    commanded = np.array([p.tensions for p in schedule.sequence])
    pose_ids = np.array([p.pose_id for p in schedule.sequence])
    if spec.n_samples is not None:
        reps = math.ceil(spec.n_samples / (len(commanded) * SAMPLES_PER_HOLD))
        commanded = np.tile(commanded, (reps, 1))
        pose_ids = np.tile(pose_ids, reps)
    # what the rod feels: the commanded tension, through any backlash
    felt = commanded
    if "backlash" in truth.arm_changes:
        felt = play_operator(commanded, np.full(nominal.n_tendons, truth.arm_changes["backlash"]))
    use_physics = source == "physics" or (source == "auto" and _physics_available())
    if use_physics:
        from ..physics import PhysicsParams, reported_tensions, simulate_sequence

        phys_arm = true_arm.replace(physics=truth.physics)
        physics = PhysicsParams.from_dict(truth.physics, n_sections=nominal.n_sections)
        shapes = simulate_sequence(phys_arm, felt, physics=physics)
        markers = np.stack([s.markers(MARKER_STATIONS) for s in shapes])
        reported = reported_tensions(phys_arm, commanded, physics)
        used = "physics"
    else:
        block = {k: v for k, v in truth.effects_block.items()
                 if k not in ("stiffness", "axial_compliance", "backlash", "coupling",
                              "load_cell_bias", "load_cell_gain")}
        model = AugmentedModel(true_arm, block)
        markers = model.markers(felt, MARKER_STATIONS)
        lc = truth.physics.get("load_cell", {})
        gain = np.asarray(lc.get("gain", np.ones(nominal.n_tendons)))
        bias = np.asarray(lc.get("bias", np.zeros(nominal.n_tendons)))
        reported = gain * commanded + bias
        used = "augmented"
    if "backlash" in spec.effects or "coupling" in spec.effects or "stiffness" in spec.effects \
            or "axial_compliance" in spec.effects:
        used += "+perturbed"
    reported = np.maximum(reported, 0.0)
    markers = np.repeat(markers, SAMPLES_PER_HOLD, axis=0)
    markers = markers + rng.normal(0.0, spec.noise_m, markers.shape)
    reported = np.repeat(reported, SAMPLES_PER_HOLD, axis=0)
    segment = np.repeat(pose_ids, SAMPLES_PER_HOLD)
    if spec.n_samples is not None:
        markers, reported, segment = (markers[:spec.n_samples], reported[:spec.n_samples],
                                      segment[:spec.n_samples])
    t = np.arange(reported.shape[0]) * (schedule.step_duration / SAMPLES_PER_HOLD)
    rec = Recording(time=t, tensions=reported, marker_stations=MARKER_STATIONS,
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
                                candidates=spec.candidates)
        except Exception as exc:  # a crash is a failed trial, reported, not a failed run
            return TrialResult(spec.index, truth.effects, [], False, used,
                               error=f"{type(exc).__name__}: {exc}",
                               generate_seconds=t_gen)
        seconds = time.perf_counter() - t1
    d = doc.diagnosis_.to_dict()
    verdict = _as_list(d["verdict"])
    correct = sorted(verdict) == sorted(truth.effects)
    recovered: dict[str, bool] = {}
    if correct and verdict:
        chosen = next(f for f in d["findings"] if f["accepted"])
        for name, value in truth.recover.items():
            lo, hi = chosen["intervals"].get(name, [math.nan, math.nan])
            recovered[name] = bool(lo <= value <= hi)
    return TrialResult(spec.index, truth.effects, verdict, correct, used, recovered,
                       d["baseline"]["heldout_rms_m"], d["final_model"]["heldout_rms_m"],
                       seconds, t_gen, d["warnings"])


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
        all_rec = [v for r in res if r.correct for v in r.recovered.values()]
        trial_rec = [all(r.recovered.values()) for r in res if r.correct and r.recovered]
        reductions = [1 - r.final_heldout_m / r.baseline_heldout_m for r in present
                      if r.baseline_heldout_m > 0]
        return {
            "trials": len(res), "seconds": self.seconds, "jobs": self.jobs,
            "backend": self.backend, "labels": labels,
            "top1_accuracy": sum(r.correct for r in res) / max(len(res), 1),
            "single_effect_accuracy": sum(r.correct for r in single) / max(len(single), 1),
            "null_trials": len(nulls),
            "null_false_positive_rate": (sum(bool(r.verdict) for r in nulls) / len(nulls))
            if nulls else None,
            "parameter_recovery": (sum(all_rec) / len(all_rec)) if all_rec else None,
            "trial_recovery": (sum(trial_rec) / len(trial_rec)) if trial_rec else None,
            "heldout_reduction_median": float(np.median(reductions)) if reductions else None,
            "heldout_reduced_50pct_fraction": (float(np.mean(np.array(reductions) >= 0.5))
                                               if reductions else None),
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

        def pct(v: float | None) -> str:
            return "-" if v is None else f"{100 * v:.1f} %"

        out += [f"top-1 correct (all trials): {pct(s['top1_accuracy'])}   "
                f"(single-effect trials: {pct(s['single_effect_accuracy'])})",
                f"null false-positive rate: {pct(s['null_false_positive_rate'])} "
                f"of {s['null_trials']} null trials",
                f"parameter recovery (true value in the 95 % interval, correct diagnoses): "
                f"{pct(s['parameter_recovery'])} of parameters, {pct(s['trial_recovery'])} of "
                "trials with every parameter inside",
                f"held-out RMS reduction when an effect is present: median "
                f"{pct(s['heldout_reduction_median'])}; reduced >= 50 % in "
                f"{pct(s['heldout_reduced_50pct_fraction'])} of those trials",
                f"diagnosis time per trial: median {s['diagnosis_seconds_median']:.1f} s, max "
                f"{s['diagnosis_seconds_max']:.1f} s; generation median "
                f"{s['generation_seconds_median']:.1f} s"]
        if s["errors"]:
            out += ["", "errors:", *s["errors"]]
        return "\n".join(out)


def prove(trials: int = 104, seed: int = 0, jobs: int | None = None, backend: str = "loky",
          scheduler: str | None = None, nominal_path: str | None = None, source: str = "auto",
          progress: Callable[[str], None] | None = None,
          specs: Sequence[TrialSpec] | None = None) -> ProofReport:
    """Run the trials in parallel (joblib; Dask with ``backend='dask'``)."""
    import joblib

    specs = list(specs) if specs is not None else plan_trials(trials, seed)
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
