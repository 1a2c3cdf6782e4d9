"""The whole chain on a real robot's recordings: convert, calibrate, diagnose, export.

``tendon-arm real-chain`` (``docs/real_data.md``) runs it; :func:`run_chain` is
the pure function behind it::

    report = run_chain(train_csv, val_csv, mapping_yaml, arm_yaml, out_dir)

1. both recordings are read through the mapping (``recordings/third_party.py``);
2. the nominal arm is scored on ``val``;
3. the arm fit (``calibration/arm_fit.py``, :class:`Calibrator`) fits the arm
   (stiffnesses, offsets, the series springs and the registration to the measuring
   frame) on ``train`` and is scored on ``val``;
4. the noise floor of the markers is measured from ``train`` itself (the scatter of
   the calibrated model's residual about a local quadratic along time within each
   pattern, :func:`measure_noise_floor`) and given to the doctor for every gate;
5. the mismatch doctor (:class:`Doctor`, public API) looks for the physics the
   calibrated arm leaves out on ``train`` only: it fits on some of train's patterns and
   selects on the others (grouped folds, a pattern = a group: :func:`selection_mask`);
   it never sees ``val``.  It works in the arm's base frame: the markers are mapped back
   through the fitted registration, and the tensions it reads are the ones the
   calibrated model solves for (the robot has no load cells);
6. only then is ``val`` read again: the exported arm file (effects plus the
   registration) is scored on it, in total and per pattern family.

Every score is the authors' measure (:func:`offset_free_rmse`): the Euclidean tip
RMSE after removing the mean offset between measured and predicted tips over the
scored recording; the RMS without that shift (the fitted registration alone) is
reported beside it.
"""

from __future__ import annotations

import json
import math
import os
import re
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..calibration.arm_fit import Calibrator, grouped_folds, unusable_samples, unused_summary
from ..diagnosis.doctor import Doctor
from ..diagnosis.doctor.fit_result import Fit
from ..diagnosis.doctor.fitting import EffectFitter
from ..diagnosis.doctor.noise import NoiseFloor, local_fit_noise_floor
from ..diagnosis.doctor.problem import FittingProblem
from ..model.arm_file import load_arm
from ..model.displacement import DisplacementModel
from ..model.factory import model_from_params
from ..model.measurement import Measurement, measurement_block, parse_measurement, to_base_frame
from ..model.params import ArmParams
from ..model.protocol import ArmModel
from ..recordings import Recording, RecordingError
from ..recordings.third_party import load_mapping, read_third_party

DEFAULT_FIT = ("registration,stiffness,pretension,B,radius,plane_offset2,plane_offset3,"
               "marker_offset")


def default_fit(n_sections: int) -> str:
    """The calibration's parameters for an arm of ``n_sections``: :data:`DEFAULT_FIT`
    with the plane offsets of sections 2 … n (section 1's is the registration's turn
    about the arm)."""
    offsets = [f"plane_offset{i}" for i in range(2, int(n_sections) + 1)]
    return ",".join(["registration", "stiffness", "pretension", "B", "radius", *offsets,
                     "marker_offset"])
ASSUMED_NOISE_FLOOR_M = 5e-4  # only when the recording cannot tell (too few windows)
#: train's patterns are dealt into this many grouped folds; the doctor fits on all but
#: one and selects on that one (``SELECTION_FOLD``)
SELECTION_FOLDS = 3
SELECTION_FOLD = 0
# The doctor's default candidates on a servo-driven arm without load cells (bias and
# gain model the sensor; backlash is the tension-driven arms' play, servo_play the
# servos'): the effects of real servo-driven arms (issue 22: a play in the
# transmission, the servos' zeros and drum radii, the actuation stream against the
# capture's clock, a pre-bent backbone), the arm's weight in any direction and B.
# The mechanical effects that need no load cell (taper, torsion, coupling, axial
# compliance, routing radius, plane offset, tip load; capstan friction) are not tried by
# default: on a calibrated servo-driven arm calibration has absorbed what they explain
# (v4: each changed the held-out error by less than 1 %, docs/real_data.md), and with
# them the search costs minutes of CPU (v4 with all fifteen on 400 rows: over 4 min of
# CPU, not finished after 30 min wall on the loaded host; friction alone 288 s wall);
# ask for them with doctor_options={"candidates": [...]} (EXTRA_CANDIDATES).
DISPLACEMENT_CANDIDATES = ("servo_play", "zero_offset", "spool_gain", "time_offset",
                           "rest_curvature", "gravity", "stiffness")
EXTRA_CANDIDATES = ("nonconstant_curvature", "torsion", "coupling", "axial_compliance",
                    "routing_radius", "plane_offset", "tip_load", "friction")
#: the gates on a real arm.  The doctor's defaults (an effect must lower the held-out
#: error by 10 % and explain 30 % of it above the noise) are set for one concealed effect
#: on a simulated arm; a real arm's residual is several effects at once, and those gates
#: refused the hysteresis the v4 recordings show.  Every addition must still lower the
#: error on train's held-out patterns by 3 %, explain 5 % of it above the measured floor
#: and lower the information criterion by more than 10.
REAL_ARM_RULES = {"min_gain": 0.03, "min_explained": 0.05}
#: the search on a real arm: combinations of up to three effects, following the best
#: first pick only (a beam of three took the v4 diagnosis to 1083 s wall for the same
#: verdict), every candidate fitted on the doctor's 200 training rows
REAL_ARM_SEARCH = {"max_effects": 3, "beam_width": 1}


@dataclass
class ChainReport:
    rows: list[dict[str, Any]] = field(default_factory=list)
    calibration: dict[str, Any] = field(default_factory=dict)
    diagnosis: dict[str, Any] = field(default_factory=dict)
    registration: dict[str, Any] = field(default_factory=dict)
    timing_s: dict[str, float] = field(default_factory=dict)
    files: dict[str, str] = field(default_factory=dict)
    # per recording: rows read, rows the reader skipped, samples not used (named)
    samples: dict[str, dict[str, Any]] = field(default_factory=dict)
    # how the marker noise floor was measured, and its value (every gate uses it)
    noise_floor: dict[str, Any] = field(default_factory=dict)
    # what the doctor selected on (grouped folds of train) and what it never saw (val)
    selection: dict[str, Any] = field(default_factory=dict)
    # val's RMSE (mean offset removed) per pattern family, per model
    patterns: list[dict[str, Any]] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {"table": self.rows, "samples": self.samples, "calibration": self.calibration,
                "noise_floor": self.noise_floor, "selection": self.selection,
                "diagnosis": self.diagnosis, "patterns": self.patterns,
                "registration": self.registration, "timing_s": self.timing_s,
                "files": self.files}

    def noise_line(self) -> str:
        n = self.noise_floor
        return (f"noise floor: {1e3 * n['floor_m']:.2f} mm (3-D) measured on {n['measured_on']}: "
                f"{n['method']}")

    def patterns_table(self) -> str:
        """val's RMSE per pattern family, one column per model."""
        if not self.patterns:
            return ""
        models = [r["model"] for r in self.rows]
        lines = ["| val pattern family | samples | " + " | ".join(models) + " |",
                 "|---|---|" + "---|" * len(models)]
        for p in self.patterns:
            lines.append(f"| {p['family']} | {p['samples']} | "
                         + " | ".join(f"{p['rmse_mm'][m]:.2f}" for m in models) + " |")
        return "\n".join(lines)

    def samples_line(self) -> str:
        """One line per recording: how many samples were read, skipped and not used."""
        parts = []
        for name, s in self.samples.items():
            text = f"{name}: {s['used']} of {s['read'] + s['skipped_reading']} rows used"
            if s["skipped_reading"]:
                text += f"; {s['reader']}"
            if s["not_used"]:
                text += "; " + unused_summary(s["not_used"], s["read"])
            parts.append(text)
        return "samples: " + " | ".join(parts)

    def table(self) -> str:
        lines = ["| model | val RMSE, mean offset removed (mm) | val RMS, own registration (mm) |",
                 "|---|---|---|"]
        for r in self.rows:
            lines.append(f"| {r['model']} | {r['val_rmse_offset_free_mm']:.2f} | "
                         f"{r['val_rms_registered_mm']:.2f} |")
        return "\n".join(lines)


def offset_free_rmse(measured: np.ndarray, predicted: np.ndarray) -> float:
    """Euclidean RMSE (m) after removing the mean offset between the measured and the
    predicted points (three translations, nothing else), over the visible samples."""
    d = np.asarray(measured, dtype=float) - np.asarray(predicted, dtype=float)
    d = d.reshape(-1, 3)
    d = d[np.all(np.isfinite(d), axis=1)]
    if d.shape[0] == 0:
        return math.nan
    d = d - d.mean(axis=0)
    return float(np.sqrt(np.mean(np.sum(d ** 2, axis=1))))


def plain_rms(measured: np.ndarray, predicted: np.ndarray) -> float:
    d = (np.asarray(measured, dtype=float) - np.asarray(predicted, dtype=float)).reshape(-1, 3)
    d = d[np.all(np.isfinite(d), axis=1)]
    return float(np.sqrt(np.mean(np.sum(d ** 2, axis=1)))) if d.size else math.nan


def chain_model(arm: ArmParams) -> ArmModel:
    """The arm's model; for a displacement-driven arm one that gives NaN for a sample
    (D1) cannot be solved for instead of raising (the chain counts such samples)."""
    if arm.displacement_driven and not arm.effects:
        return DisplacementModel(arm, strict=False)
    return model_from_params(arm)


def predict(arm: ArmParams, rec: Recording) -> np.ndarray:
    """Marker predictions (T, K, 3); NaN for a sample the model could not solve."""
    model = chain_model(arm)
    if arm.effects:  # the augmented model: history and time effects read the times
        pred = model.markers(rec.model_inputs(arm), rec.marker_stations, time=rec.time)
    else:
        pred = model.markers(rec.model_inputs(arm), rec.marker_stations)
    for row, _why in getattr(model, "unsolved_", []):
        pred[row] = np.nan  # the augmented model keeps its best iterate there
    return pred


def usable(arm: ArmParams, rec: Recording, stage: str) -> tuple[Recording, list[dict[str, Any]]]:
    """The samples of ``rec`` the arm's model can use, and the others, named (row of
    ``rec``, time, pattern, reason) with ``stage``."""
    unused = unusable_samples(chain_model(arm), rec)
    if not unused:
        return rec, []
    drop = [u["row"] for u in unused]
    return (rec.select(np.setdiff1d(np.arange(rec.n_samples), drop)),
            [{**u, "stage": stage} for u in unused])


def center_registration(arm: ArmParams, rec: Recording) -> ArmParams:
    """The arm with the registration's translation set to the mean offset between the
    recording and the model (closed form, the rotation kept): a start for calibration."""
    m = parse_measurement(arm.measurement, arm.source)
    pred = predict(arm, rec)
    shift = np.nanmean((rec.markers - pred).reshape(-1, 3), axis=0)
    return arm.replace(measurement=measurement_block(Measurement(
        m.frame, m.tip_marker_offset, m.translation + shift, m.rotation_vector)))


def in_base_frame(arm: ArmParams, rec: Recording) -> tuple[ArmParams, Recording]:
    """The recording's markers mapped into ``tendon_arm_base`` through the arm's
    registration, and the arm without it (the tip marker offset kept)."""
    m = parse_measurement(arm.measurement, arm.source)
    base_arm = arm.replace(measurement={"frame": "tendon_arm_base",
                                        "tip_marker_offset": m.tip_marker_offset})
    out = rec.select(np.arange(rec.n_samples))
    out.markers = to_base_frame(m, rec.markers)
    out.metadata["frame"] = "tendon_arm_base"
    return base_arm, out


def with_model_tensions(arm: ArmParams, rec: Recording) -> Recording:
    """The recording with ``tensions`` filled by the model's solution of (D1)
    (docs/real_data.md: a displacement-driven robot has no load cells)."""
    out = rec.select(np.arange(rec.n_samples))
    out.tensions = DisplacementModel(arm).tensions(rec.displacements)  # screened: all solve
    out.metadata["tensions"] = f"solved by the calibrated model of {Path(arm.source).name}"
    return out


def concatenate(first: Recording, second: Recording) -> tuple[Recording, np.ndarray]:
    """``second`` appended to ``first`` (its time shifted after ``first`` if needed,
    its pose groups renumbered); returns the recording and the mask of ``second``."""
    shift = 0.0
    if second.time[0] <= first.time[-1]:
        shift = first.time[-1] - second.time[0] + 1.0
    seg_a = first.segment if first.segment is not None else first.pose_groups()
    seg_b = second.segment if second.segment is not None else second.pose_groups()
    disp = None
    if first.displacements is not None and second.displacements is not None:
        disp = np.vstack([first.displacements, second.displacements])
    rec = Recording(
        time=np.concatenate([first.time, second.time + shift]),
        tensions=np.vstack([first.tensions, second.tensions]),
        marker_stations=first.marker_stations,
        markers=np.concatenate([first.markers, second.markers]),
        metadata={**first.metadata, "appended": second.source}, source=first.source,
        segment=np.concatenate([seg_a, seg_b + int(seg_a.max()) + 1]),
        displacements=disp)
    mask = np.zeros(rec.n_samples, dtype=bool)
    mask[first.n_samples:] = True
    return rec, mask


def measure_noise_floor(arm: ArmParams, rec: Recording) -> NoiseFloor | None:
    """The marker noise floor of ``rec`` measured from the recording itself: the scatter
    of ``arm``'s residual about a local quadratic along time within each pattern
    (:func:`~..diagnosis.doctor.noise.local_fit_noise_floor`).  None when the recording
    has too few runs of five samples of one pattern."""
    pred = predict(arm, rec)
    groups = rec.segment if rec.segment is not None else None
    return local_fit_noise_floor(rec.markers - pred, groups)


def selection_mask(rec: Recording, n_folds: int = SELECTION_FOLDS,
                   fold: int = SELECTION_FOLD, seed: int = 0) -> np.ndarray:
    """(T,) mask of the samples the doctor selects its model on: one of ``n_folds``
    grouped folds of ``rec``'s pose groups (a pattern and its hold are one group,
    ``recordings/third_party.py``), so no pattern is both fitted and scored."""
    folds = grouped_folds(rec.pose_groups(), n_folds, seed)
    if not folds:
        raise RecordingError(f"{rec.source}: fewer than two pose groups; the doctor needs "
                             "patterns to hold out (a group column in the mapping)")
    return folds[fold % len(folds)]


def diagnose_own(base_arm: ArmParams, train: Recording, floor: float,
                 select_on: np.ndarray | None = None,
                 doctor_options: dict[str, Any] | None = None,
                 progress: Callable[[str], None] | None = None) -> Doctor:
    """The chain's doctor on a real arm's training recording in the base frame: the
    servo-driven arms' candidates, the real arm's search and gates, the measured floor,
    fitted on some of the recording's patterns and selected on the others
    (``select_on``, default :func:`selection_mask`)."""
    select_on = selection_mask(train) if select_on is None else select_on
    options = {"candidates": list(DISPLACEMENT_CANDIDATES), "settle": False,
               "noise_floor_m": floor, **REAL_ARM_SEARCH, **REAL_ARM_RULES,
               "progress": progress, **(doctor_options or {})}
    return Doctor(**options).fit(with_model_tensions(base_arm, train), base_arm,
                                 heldout=select_on)


def every_pattern_rows(rec: Recording, max_samples: int) -> np.ndarray:
    """At most ``max_samples`` rows of ``rec``, evenly along it: every pattern keeps its
    share."""
    return np.arange(0, rec.n_samples, max(1, math.ceil(rec.n_samples / max_samples)))


def fit_on_every_pattern(arm: ArmParams, rec: Recording, floor: float,
                         names: Sequence[str], max_samples: int = 1000, *,
                         loss: str = "linear", reversal_dead_band: float = 0.0,
                         arm_tolerance: float = 0.0, start: np.ndarray | None = None,
                         choices: dict[str, Any] | None = None) -> Fit:
    """The effects ``names`` fitted on top of ``arm`` on every pattern of ``rec``
    (:func:`every_pattern_rows`), from ``start`` when it has their parameters' size
    (else their null values); scored on the chain's selection fold."""
    problem = FittingProblem(rec, arm, loss=loss, reversal_dead_band=reversal_dead_band)
    n_params = sum(len(problem.parameters(n)) for n in names)
    starts = [start] if start is not None and start.size == n_params else None
    fitter = EffectFitter(problem, np.flatnonzero(selection_mask(rec)), rec.pose_groups(),
                          floor, arm_tolerance)
    return fitter.fit(names, every_pattern_rows(rec, max_samples), starts=starts,
                      choices=choices)


def refit_on_train(doctor: Doctor, base_arm: ArmParams, train: Recording, floor: float,
                   max_samples: int = 1000) -> tuple[dict[str, Any], dict[str, Any]]:
    """The effects the doctor chose, refitted on every pattern of ``train``.

    The doctor fits each candidate on a couple of hundred rows of two of train's folds so
    that it can compare them on the third; once the model is chosen, all of train
    estimates its parameters (at most ``max_samples`` rows, every pattern keeping its
    share), from the doctor's values.  Returns the effects block and what was done ({}
    when the doctor chose nothing; the doctor's own block when the refit fails)."""
    chosen = doctor.chosen_fit_
    if chosen is None or not chosen.block:
        return {}, {}
    rec = with_model_tensions(base_arm, train)
    rows = every_pattern_rows(rec, max_samples)
    try:
        refit = fit_on_every_pattern(base_arm, rec, floor, chosen.names, max_samples,
                                     loss=doctor.settings.loss,
                                     reversal_dead_band=doctor.dead_band_,
                                     arm_tolerance=doctor.settings.arm_tolerance,
                                     start=chosen.x, choices=chosen.choices)
    except (ValueError, ArithmeticError, RuntimeError, np.linalg.LinAlgError) as exc:
        # the doctor's own fit stands; the report says why
        return dict(chosen.block), {"rows": int(rows.size), "failed": True,
                                    "error": f"{type(exc).__name__}: {exc}"}
    if refit.failed or not math.isfinite(refit.train_rms_m):
        return dict(chosen.block), {"rows": int(rows.size), "failed": True,
                                    "error": refit.note or "the fit did not converge"}
    return dict(refit.block), {"rows": int(rows.size), "failed": False,
                               "parameters": refit.parameters,
                               "train_rms_m": refit.train_rms_m}


FAMILY_SUFFIX = re.compile(r"(_(dir|deg|angle|plane)?-?\d+(\.\d+)?)+$")
FAMILY_PREFIX = re.compile(r"^(rep|run|trial)\d+_")


def pattern_family(label: str) -> str:
    """A pattern's family: its label without a repetition prefix (``rep1_``) or a
    trailing direction or number (``_dir60``): ``rep1_all3_same_dir60`` ->
    ``all3_same``."""
    out = FAMILY_PREFIX.sub("", label)
    return FAMILY_SUFFIX.sub("", out) or label


def pattern_labels(rec: Recording) -> np.ndarray:
    """(T,) the label of every sample's pattern (the mapping's group column), or its
    pose-group number when the recording has no labels."""
    groups = rec.segment if rec.segment is not None else rec.pose_groups()
    text = rec.metadata.get("groups", "")
    names = {}
    for kv in str(text).split():
        key, _, value = kv.partition("=")
        if value:
            names[int(key)] = value
    return np.array([names.get(int(g), f"group{int(g)}") for g in groups])


def per_family_rmse(rec: Recording, preds: dict[str, np.ndarray]) -> list[dict[str, Any]]:
    """Per pattern family of ``rec``: samples and each model's tip RMSE (mm) with the
    mean offset over the whole recording removed (the same shift as the total)."""
    fam = np.array([pattern_family(str(lab)) for lab in pattern_labels(rec)])
    errs = {}
    for name, pred in preds.items():
        d = (rec.markers - pred).reshape(rec.n_samples, -1, 3)
        ok = np.all(np.isfinite(d), axis=2)
        shift = np.mean(d[ok], axis=0) if ok.any() else np.zeros(3)
        e2 = np.where(ok, np.sum((d - shift) ** 2, axis=2), np.nan)
        errs[name] = e2
    rows = []
    for f in dict.fromkeys(fam):
        sel = fam == f
        rows.append({"family": str(f), "samples": int(sel.sum()),
                     "rmse_mm": {name: float(1e3 * np.sqrt(np.nanmean(e2[sel])))
                                 for name, e2 in errs.items()}})
    return rows


def _row(name: str, arm: ArmParams, val: Recording) -> dict[str, Any]:
    pred = predict(arm, val)
    missing = np.any(val.visible() & ~np.all(np.isfinite(pred), axis=2), axis=1)
    return {"model": name, "val_rmse_offset_free_mm": 1e3 * offset_free_rmse(val.markers, pred),
            "val_rms_registered_mm": 1e3 * plain_rms(val.markers, pred),
            "val_samples_scored": int(val.n_samples - missing.sum())}


def run_chain(train_path: str | os.PathLike[str], val_path: str | os.PathLike[str],
              mapping_path: str | os.PathLike[str], arm_path: str | os.PathLike[str],
              out_dir: str | os.PathLike[str], *, fit: str | None = None,
              max_fit_samples: int = 1000, doctor_options: dict[str, Any] | None = None,
              figures: bool = True, progress=None) -> ChainReport:
    """Run the chain (module docstring); writes ``calibrated_arm.yaml``,
    ``diagnosed_arm.yaml``, ``report.json`` and figures into ``out_dir``."""
    say = progress or (lambda msg: None)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    report = ChainReport()
    t0 = time.perf_counter()
    mapping = load_mapping(mapping_path)
    recs = {"train": read_third_party(train_path, mapping),
            "val": read_third_party(val_path, mapping)}
    nominal = center_registration(load_arm(arm_path), recs["train"])
    if fit is None or (fit == DEFAULT_FIT and nominal.n_sections != 3):
        fit = default_fit(nominal.n_sections)  # the defaults follow the arm's sections
    # a sample the nominal model cannot use (a non-finite input, no solution of (D1)) is
    # set aside, named, and the chain goes on with the others
    for name, rec in recs.items():
        recs[name], unused = usable(nominal, rec, "nominal arm")
        report.samples[name] = {"file": str(rec.source), "read": rec.n_samples,
                                "skipped_reading": rec.skipped.total,
                                "reader": rec.skipped.summary(), "not_used": unused,
                                "used": recs[name].n_samples}
        if recs[name].n_samples == 0:
            raise RecordingError(f"{rec.source}: no usable samples: "
                                 + unused_summary(unused, rec.n_samples))
    train, val = recs["train"], recs["val"]
    if any(s["not_used"] or s["skipped_reading"] for s in report.samples.values()):
        say(report.samples_line())
    report.timing_s["read"] = time.perf_counter() - t0
    report.rows.append(_row("nominal arm file", nominal, val))
    say(f"nominal: val {report.rows[-1]['val_rmse_offset_free_mm']:.2f} mm")

    t1 = time.perf_counter()
    fit_rec = train
    if train.n_samples > max_fit_samples:  # every pose group keeps its share
        fit_rec = train.select(np.arange(0, train.n_samples,
                                         math.ceil(train.n_samples / max_fit_samples)))
    cal = Calibrator(nominal, fit, n_folds=0, max_nfev=60).fit(fit_rec)
    calibrated = cal.arm_
    report.timing_s["calibrate"] = time.perf_counter() - t1
    # and the samples the calibrated model cannot use (the table then compares every
    # model on the same samples of val)
    for name, rec in (("train", train), ("val", val)):
        kept, unused = usable(calibrated, rec, "calibrated arm")
        if unused:
            # rows of the recording as read: after the first screen they are shifted
            earlier = list(report.samples[name]["not_used"])
            report.samples[name]["not_used"].extend(
                [{**u, "row": _row_as_read(earlier, u["row"])} for u in unused])
            report.samples[name]["used"] = kept.n_samples
            if name == "val":
                val = kept
                report.rows[0] = _row("nominal arm file", nominal, val)
            else:
                train = kept
        if kept.n_samples == 0:
            raise RecordingError(f"{rec.source}: no sample is usable with the calibrated arm")
    report.rows.append(_row("after calibration", calibrated, val))
    say(f"calibrated: val {report.rows[-1]['val_rmse_offset_free_mm']:.2f} mm "
        f"({report.timing_s['calibrate']:.1f} s)")
    cal_path = out / "calibrated_arm.yaml"
    calibrated.save(cal_path)
    res = cal.result_
    report.calibration = {
        "fit": fit, "samples": fit_rec.n_samples, "train_rms_mm": 1e3 * res.after.rms,
        "parameters": {p.name: p.value for p in res.parameters},
        # the calibrator's own grouped folds are off: val is the held-out recording
        "warnings": [w for w in res.warnings if not w.startswith("fewer than two pose groups")],
        "file": str(cal_path)}
    meas = parse_measurement(calibrated.measurement, calibrated.source)
    report.registration = {
        "translation_m": meas.translation.tolist(), "rotation_vector_rad": meas.rotation_vector
        .tolist(), "rotation_deg": float(np.degrees(np.linalg.norm(meas.rotation_vector))),
        "tip_marker_offset_m": meas.tip_marker_offset,
        "val_rms_registered_mm": report.rows[-1]["val_rms_registered_mm"]}

    t2 = time.perf_counter()
    # the noise floor, from train itself (the calibrated model's residual is smooth along
    # a pattern's motion; what scatters about a local quadratic is the capture's noise)
    noise = measure_noise_floor(calibrated, train)
    if noise is not None:
        floor = noise.floor_m
        report.noise_floor = {**noise.to_dict(), "measured_on": "train",
                              "model": "the calibrated arm"}
    else:
        floor = ASSUMED_NOISE_FLOOR_M
        report.noise_floor = {"floor_m": floor, "method": "assumed (train has too few runs "
                              "of five samples of one pattern to measure it)",
                              "measured_on": "nothing", "windows": 0}
    say(report.noise_line())
    base_arm, train_b = in_base_frame(calibrated, train)
    # the doctor sees train only: it fits on some of its patterns and selects on the
    # others; val is read again only to score the model it chose
    select_on = selection_mask(train_b)
    report.selection = {
        "recording": "train", "folds": SELECTION_FOLDS, "fold": SELECTION_FOLD,
        "selected_on_groups": int(np.unique(train_b.pose_groups()[select_on]).size),
        "selected_on_samples": int(select_on.sum()),
        "fitted_on_groups": int(np.unique(train_b.pose_groups()[~select_on]).size),
        "val_seen_by_doctor": False}
    doctor = diagnose_own(base_arm, train_b, floor, select_on, doctor_options, progress)
    report.timing_s["diagnose"] = time.perf_counter() - t2
    diag = doctor.diagnosis_
    t3 = time.perf_counter()
    effects, refit = refit_on_train(doctor, base_arm, train_b, floor, max_fit_samples)
    if refit:
        report.timing_s["refit"] = time.perf_counter() - t3
        refit["val_rmse_fitted_on_folds_mm"] = _row(
            "", calibrated.replace(effects={**dict(calibrated.effects),
                                            **doctor.final_effects_}), val
        )["val_rmse_offset_free_mm"]
    diagnosed = calibrated.replace(effects={**dict(calibrated.effects), **effects}) \
        if effects else calibrated
    diag_path = out / "diagnosed_arm.yaml"
    diagnosed.save(diag_path)
    report.rows.append(_row("after the doctor", diagnosed, val))
    if not refit:
        how = ""
    elif refit["failed"]:
        how = f"; the refit on all of train failed ({refit['error']}): the doctor's fit stands"
    else:
        how = (f"; its effects refitted on {refit['rows']} rows of every train pattern "
               f"({report.timing_s['refit']:.1f} s; as fitted on the doctor's folds: val "
               f"{refit['val_rmse_fitted_on_folds_mm']:.2f} mm)")
    say(f"doctor: verdict {diag.verdict}, val {report.rows[-1]['val_rmse_offset_free_mm']:.2f}"
        f" mm ({report.timing_s['diagnose']:.1f} s){how}")
    report.patterns = per_family_rmse(val, {
        r["model"]: predict(a, val) for r, a in zip(report.rows, (nominal, calibrated,
                                                                  diagnosed), strict=True)})
    val_noise = measure_noise_floor(calibrated, val)
    if val_noise is not None:  # a check only, after the doctor
        report.noise_floor["val_check_m"] = val_noise.floor_m
    report.diagnosis = {**diag.to_dict(), "file": str(diag_path), "refit": refit}
    report.timing_s["total"] = time.perf_counter() - t0
    for s in report.samples.values():
        s["not_used"].sort(key=lambda u: u["row"])
        s["summary"] = (unused_summary(s["not_used"], s["read"]) if s["not_used"]
                        else f"all {s['read']} samples used")
    report.files = {"calibrated_arm": str(cal_path), "diagnosed_arm": str(diag_path)}
    if figures:
        report.files.update(_figures(out, val, {r["model"]: a for r, a in
                                                zip(report.rows, (nominal, calibrated, diagnosed),
                                                    strict=True)}))
    (out / "report.json").write_text(json.dumps(report.to_dict(), indent=2, default=_json))
    report.files["report"] = str(out / "report.json")
    return report


def _row_as_read(earlier: list[dict[str, Any]], row: int) -> int:
    """The row in the recording as read of ``row`` in it with ``earlier``'s rows removed."""
    for r in sorted(u["row"] for u in earlier):
        if r <= row:
            row += 1
    return row


def _json(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    return str(obj)


def _figures(out: Path, val: Recording, arms: dict[str, ArmParams]) -> dict[str, str]:
    """Tip error along ``val`` per model, and measured vs predicted tip paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = {}
    fig, ax = plt.subplots(figsize=(9, 3.5))
    paths = {}
    for name, arm in arms.items():
        pred = predict(arm, val)[:, 0]
        d = val.markers[:, 0] - pred
        d = d - np.nanmean(d, axis=0)
        err = 1e3 * np.linalg.norm(d, axis=1)
        ax.plot(err, lw=0.8, label=f"{name} (RMSE {np.sqrt(np.nanmean(err ** 2)):.1f} mm)")
        paths[name] = pred + np.nanmean(val.markers[:, 0] - pred, axis=0)
    ax.set_xlabel("val sample")
    ax.set_ylabel("tip error, mean offset removed (mm)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    p = out / "val_tip_error.png"
    fig.savefig(p, dpi=120)
    plt.close(fig)
    files["val_tip_error"] = str(p)
    fig, axes = plt.subplots(1, 2, figsize=(9, 4))
    meas = 1e3 * val.markers[:, 0]
    for ax, (i, j) in zip(axes, ((0, 1), (0, 2)), strict=True):
        ax.plot(meas[:, i], meas[:, j], "k.", ms=2, label="measured")
        for name, pr in paths.items():
            ax.plot(1e3 * pr[:, i], 1e3 * pr[:, j], lw=0.7, label=name)
        ax.set_xlabel("xyz"[i] + " (mm)")
        ax.set_ylabel("xyz"[j] + " (mm)")
        ax.set_aspect("equal", adjustable="datalim")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    p = out / "val_tip_paths.png"
    fig.savefig(p, dpi=120)
    plt.close(fig)
    files["val_tip_paths"] = str(p)
    return files
