"""Fit arm parameters to a recording (the paper's Section V workflow, with uncertainties).

:class:`Calibrator` is an estimator in the scikit-learn style: configure it with
the initial arm and the parameters to fit, call :meth:`Calibrator.fit` with a
:class:`~tendon_arm_ros.recordings.Recording`, then read
``result_`` (a :class:`CalibrationResult`) or call :meth:`Calibrator.predict`.

Fittable parameters, per section (``B``/``K``/``plane_offset``/``radius``, or
with a section number: ``B1``, ``plane_offset3``):

* ``B`` bending stiffness (N m^2); with ``segments={section: k}`` the section is
  split into ``k`` equal constant-curvature segments that share the section's
  bending moment but each have their own B (the paper's multi-segment option,
  Section V), and ``B`` of that section becomes ``k`` parameters.
* ``K`` axial stiffness (N/m), eq. (6) with 3K.
* ``plane_offset`` (rad): a rotation of the section's tendon angles about its
  axis, i.e. an offset of the bending plane (eq. (18)).
* ``radius`` (m): the routing radius of the section's three tendons (one scale).

Displacement-driven arms (an ``actuation:`` block, ``model/displacement.py``) add, per
section, ``stiffness`` (the tendons' series stiffness, N/m) and ``pretension`` (N); the
``measurement:`` block (``model/measurement.py``) adds ``registration`` (the rigid map
from the base to the measuring frame: three translations and a rotation applied on top
of the file's, six scalars) and ``marker_offset`` (how far beyond the tip the tip
marker sits).  The model inputs are the recording's displacements for such arms.

Positive quantities are fitted as logarithms (so bounds are ratios and the
intervals are asymmetric in the natural unit).  The residual is model minus
measured marker position, every visible marker coordinate of every sample.
Uncertainty: 95 % intervals from the Jacobian at the solution
(``cov = s^2 (J^T J)^-1``, ``s^2`` = residual variance) and, optionally, from a
bootstrap that resamples whole pose groups.  Generalisation: grouped k-fold
held-out RMS (every fold leaves out whole pose groups).
"""

from __future__ import annotations

import math
import re
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..model.displacement import actuation_of
from ..model.factory import model_from_params
from ..model.measurement import Measurement, measurement_block, parse_measurement
from ..model.params import ArmParams
from ..model.protocol import ArmModel
from ..recordings import Recording
from .uncertainty import PERCENTILES95, Z95, parameter_covariance

KINDS = ("B", "K", "plane_offset", "radius", "stiffness", "pretension", "registration",
         "marker_offset")
UNITS = {"B": "N m^2", "K": "N/m", "plane_offset": "rad", "radius": "m", "stiffness": "N/m",
         "pretension": "N", "registration": "m or rad", "marker_offset": "m"}
LOG_KINDS = {"B", "K", "radius", "stiffness"}
GLOBAL_KINDS = {"registration": ("x", "y", "z", "rx", "ry", "rz"), "marker_offset": ("",)}
# bounds of the linear kinds around their initial value (log kinds: log_bound)
LINEAR_BOUNDS = {"pretension": (0.0, 50.0), "marker_offset": (-0.05, 0.05)}
REGISTRATION_BOUNDS = (0.2, math.pi)  # m for the translations, rad for the rotation
CORRELATION_WARNING = 0.95
_SPEC_RE = re.compile(r"^(B|K|plane_offset|radius|stiffness|pretension|registration"
                      r"|marker_offset)(\d*)$")


class CalibrationError(ValueError):
    """A calibration request that cannot be carried out (bad spec, too little data)."""


@dataclass(frozen=True)
class ParameterSpec:
    """One scalar parameter: ``kind`` of ``section`` (1-based), ``segment`` (0-based) for B."""

    kind: str
    section: int
    segment: int | None = None

    @property
    def name(self) -> str:
        if self.kind in GLOBAL_KINDS:
            label = GLOBAL_KINDS[self.kind][self.section - 1]
            return f"{self.kind}_{label}" if label else self.kind
        base = f"{self.kind}{self.section}"
        return base if self.segment is None else f"{base}.{self.segment + 1}"

    @property
    def log(self) -> bool:
        return self.kind in LOG_KINDS


@dataclass
class ParameterEstimate:
    name: str
    kind: str
    section: int
    segment: int | None
    unit: str
    initial: float
    value: float
    std_error: float          # in the natural unit (delta method; log-space sigma * value)
    ci95_jacobian: tuple[float, float]
    ci95_bootstrap: tuple[float, float] | None = None

    def contains(self, value: float, method: str = "jacobian") -> bool:
        ci = self.ci95_jacobian if method == "jacobian" else self.ci95_bootstrap
        return ci is not None and ci[0] <= value <= ci[1]

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name, "kind": self.kind, "section": self.section,
            "segment": None if self.segment is None else self.segment + 1, "unit": self.unit,
            "initial": self.initial, "value": self.value, "std_error": self.std_error,
            "ci95_jacobian": list(self.ci95_jacobian),
            "ci95_bootstrap": None if self.ci95_bootstrap is None else list(self.ci95_bootstrap),
        }


@dataclass
class ErrorSummary:
    """RMS of the 3-D marker error (m): overall, per marker and per section."""

    rms: float
    per_marker: dict[str, float]
    per_section: dict[str, float]
    n_points: int
    median: float = math.nan  # median 3-D error: robust to the few outliers that dominate RMS

    def to_dict(self) -> dict[str, Any]:
        return {"rms_m": self.rms, "median_m": self.median, "per_marker_m": self.per_marker,
                "per_section_m": self.per_section, "n_points": self.n_points}


@dataclass
class CalibrationResult:
    parameters: list[ParameterEstimate]
    before: ErrorSummary
    after: ErrorSummary
    heldout_rms_before: float | None
    heldout_rms: float | None
    heldout_folds: int
    correlation: np.ndarray
    warnings: list[str]
    initial_arm: ArmParams
    arm: ArmParams
    n_samples: int
    n_groups: int
    loss: str
    success: bool
    message: str
    nfev: int
    n_bootstrap: int
    fit_seconds: float
    segments: dict[int, int] = field(default_factory=dict)
    source: str = ""
    # samples not used, named: row (of the recording given), time_s, pattern, reason,
    # stage ('start': set aside before the fit; 'fitted': the fitted model cannot use it)
    unused_samples: list[dict[str, Any]] = field(default_factory=list)

    @property
    def train_rms(self) -> float:
        return self.after.rms

    def parameter(self, name: str) -> ParameterEstimate:
        for p in self.parameters:
            if p.name == name:
                return p
        raise KeyError(f"no fitted parameter {name!r}; have {[p.name for p in self.parameters]}")

    def to_dict(self) -> dict[str, Any]:
        return {
            "source": self.source,
            "n_samples": self.n_samples,
            "n_pose_groups": self.n_groups,
            "loss": self.loss,
            "success": self.success,
            "message": self.message,
            "nfev": self.nfev,
            "fit_seconds": self.fit_seconds,
            "segments": {str(k): v for k, v in self.segments.items()},
            "parameters": [p.to_dict() for p in self.parameters],
            "rms_before_m": self.before.rms,
            "rms_train_m": self.after.rms,
            "heldout_rms_before_m": self.heldout_rms_before,
            "heldout_rms_m": self.heldout_rms,
            "heldout_folds": self.heldout_folds,
            "before": self.before.to_dict(),
            "after": self.after.to_dict(),
            "correlation": {"names": [p.name for p in self.parameters],
                            "matrix": np.round(self.correlation, 6).tolist()},
            "n_bootstrap": self.n_bootstrap,
            "unused_samples": list(self.unused_samples),
            "warnings": list(self.warnings),
            "initial_arm_source": self.initial_arm.source,
            "fitted_arm": self.arm.to_dict(),
        }


def parse_fit_spec(spec: str | Sequence[str], n_sections: int) -> list[tuple[str, int]]:
    """``"B,plane_offset3"`` → [(kind, section), ...] (a bare kind means every section)."""
    tokens = [t.strip() for t in (spec.split(",") if isinstance(spec, str) else spec)]
    out: list[tuple[str, int]] = []
    for tok in tokens:
        if not tok:
            continue
        m = _SPEC_RE.match(tok)
        if not m:
            raise CalibrationError(f"unknown parameter {tok!r} in --fit; use {', '.join(KINDS)}, "
                                   "optionally with a section number (e.g. B1, plane_offset3)")
        kind, sec = m.group(1), m.group(2)
        if kind in GLOBAL_KINDS:
            if sec:
                raise CalibrationError(f"{tok!r}: {kind} is one set for the whole arm; "
                                       "no section number")
            out.extend((kind, j + 1) for j in range(len(GLOBAL_KINDS[kind]))
                       if (kind, j + 1) not in out)
            continue
        sections = [int(sec)] if sec else list(range(1, n_sections + 1))
        for s in sections:
            if not 1 <= s <= n_sections:
                raise CalibrationError(f"{tok!r}: section {s} does not exist "
                                       f"(the arm has {n_sections})")
            if (kind, s) not in out:
                out.append((kind, s))
    if not out:
        raise CalibrationError("nothing to fit: --fit is empty")
    return out


def parse_segments(spec: str | Sequence[str] | Mapping[int, int] | None,
                   n_sections: int) -> dict[int, int]:
    """``"1:2"`` or ``["1:2", "2:3"]`` or ``{1: 2}`` → {section: number of segments}."""
    if spec is None:
        return {}
    if isinstance(spec, Mapping):
        items = [(int(k), int(v)) for k, v in spec.items()]
    else:
        toks = spec.split(",") if isinstance(spec, str) else list(spec)
        items = []
        for tok in toks:
            sec, sep, k = str(tok).partition(":")
            try:
                items.append((int(sec), int(k)))
            except ValueError:
                raise CalibrationError(f"--segments {tok!r}: expected SECTION:K, "
                                       "e.g. 1:2") from None
            if not sep:
                raise CalibrationError(f"--segments {tok!r}: expected SECTION:K, e.g. 1:2")
    out = {}
    for sec, k in items:
        if not 1 <= sec <= n_sections:
            raise CalibrationError(f"--segments: section {sec} does not exist "
                                   f"(the arm has {n_sections})")
        if not 1 <= k <= 20:
            raise CalibrationError(f"--segments {sec}:{k}: need 1 to 20 segments")
        out[sec] = k
    return out


def split_sections(arm: ArmParams, segments: Mapping[int, int]) -> ArmParams:
    """The arm with section ``s`` split into ``k`` equal segments, each with the section's
    effective B (so the shape is unchanged until the segment stiffnesses are fitted)."""
    if not segments:
        return arm
    fr = list(arm.segment_fractions)
    sb = list(arm.segment_stiffness)
    eff = arm.effective_bending_stiffness
    for sec, k in segments.items():
        fr[sec - 1] = np.full(k, 1.0 / k)
        sb[sec - 1] = np.full(k, eff[sec - 1])
    return arm.replace(segment_fractions=tuple(fr), segment_stiffness=tuple(sb))


def _specs_for(arm: ArmParams, kinds: list[tuple[str, int]]) -> list[ParameterSpec]:
    specs = []
    for kind, sec in kinds:
        if kind in ("stiffness", "pretension") and not arm.displacement_driven:
            raise CalibrationError(f"{kind}: the arm {arm.source} is driven by tension (no "
                                   "actuation block with mode: displacement)")
        if kind in GLOBAL_KINDS:
            specs.append(ParameterSpec(kind, sec))
            continue
        k = len(arm.segment_fractions[sec - 1])
        if kind == "B" and k > 1:
            specs.extend(ParameterSpec("B", sec, j) for j in range(k))
        else:
            specs.append(ParameterSpec(kind, sec))
    return specs


def get_value(arm: ArmParams, spec: ParameterSpec) -> float:
    i = spec.section - 1
    if spec.kind in ("stiffness", "pretension"):
        act = actuation_of(arm)
        per = act.series_stiffness if spec.kind == "stiffness" else act.pretension
        return float(np.mean(per[3 * i:3 * i + 3]))
    if spec.kind == "registration":
        m = parse_measurement(arm.measurement, arm.source)
        # translations absolute; the rotation is fitted as a change on top of the file's
        return float(m.translation[i]) if i < 3 else 0.0
    if spec.kind == "marker_offset":
        return float(parse_measurement(arm.measurement, arm.source).tip_marker_offset)
    if spec.kind == "B":
        if spec.segment is None:
            return float(arm.effective_bending_stiffness[i])
        return float(arm.segment_stiffness[i][spec.segment])
    if spec.kind == "K":
        return float(arm.axial_stiffness[i])
    if spec.kind == "plane_offset":
        return float(arm.plane_offsets[i])
    return float(np.mean(arm.tendon_radii[i]))


def apply_values(arm: ArmParams, specs: Sequence[ParameterSpec],
                 values: np.ndarray) -> ArmParams:
    """A copy of ``arm`` with the natural-unit ``values`` of ``specs`` set."""
    B = arm.bending_stiffness.copy()
    K = arm.axial_stiffness.copy()
    off = arm.plane_offsets.copy()
    radii = arm.tendon_radii.copy()
    seg_b = [b.copy() for b in arm.segment_stiffness]
    actuation = dict(arm.actuation)
    measurement = dict(arm.measurement)
    act = actuation_of(arm) if arm.displacement_driven else None
    stiffness = None if act is None else act.series_stiffness.copy()
    pretension = None if act is None else act.pretension.copy()
    meas = parse_measurement(arm.measurement, arm.source)
    translation, delta, offset = meas.translation.copy(), np.zeros(3), meas.tip_marker_offset
    touched_measurement = False
    for spec, v in zip(specs, values, strict=True):
        i = spec.section - 1
        if spec.kind in ("stiffness", "pretension"):
            target = stiffness if spec.kind == "stiffness" else pretension
            cols = slice(3 * i, 3 * i + 3)
            mean = float(np.mean(target[cols]))
            target[cols] = target[cols] * (v / mean) if mean > 0 else v
            continue
        if spec.kind in GLOBAL_KINDS:
            touched_measurement = True
            if spec.kind == "marker_offset":
                offset = float(v)
            elif i < 3:
                translation[i] = v
            else:
                delta[i - 3] = v
            continue
        if spec.kind == "B":
            if spec.segment is None:
                seg_b[i] = np.full(len(seg_b[i]), float(v))
            else:
                seg_b[i][spec.segment] = float(v)
        elif spec.kind == "K":
            K[i] = v
        elif spec.kind == "plane_offset":
            off[i] = v
        else:
            radii[i] = arm.tendon_radii[i] * (v / np.mean(arm.tendon_radii[i]))
    for i, (f, b) in enumerate(zip(arm.segment_fractions, seg_b, strict=True)):
        B[i] = 1.0 / float(np.sum(f / b))  # the section's series stiffness, for the YAML
    if act is not None:
        actuation["series_stiffness"] = [float(v) for v in stiffness]
        actuation["pretension"] = [float(v) for v in pretension]
    if touched_measurement:
        from scipy.spatial.transform import Rotation

        rot = Rotation.from_rotvec(delta) * Rotation.from_rotvec(meas.rotation_vector)
        measurement = measurement_block(Measurement(
            frame=meas.frame, tip_marker_offset=offset, translation=translation,
            rotation_vector=rot.as_rotvec()))
    return arm.replace(bending_stiffness=B, axial_stiffness=K, plane_offsets=off,
                       tendon_radii=radii, segment_stiffness=tuple(seg_b),
                       actuation=actuation, measurement=measurement)


def error_summary(model: ArmModel, rec: Recording) -> ErrorSummary:
    """RMS of the 3-D error per marker and per section, over the visible markers."""
    pred = model.markers(rec.model_inputs(model.arm), rec.marker_stations)
    err2 = np.sum((pred - rec.markers) ** 2, axis=2)  # (T, K), NaN where not seen
    seen = np.isfinite(err2)
    per_marker = {}
    for k, name in enumerate(rec.marker_names):
        e = err2[seen[:, k], k]
        per_marker[name] = float(np.sqrt(e.mean())) if e.size else math.nan
    per_section = {}
    for sec in sorted({int(s) for s in rec.marker_stations[:, 0]}):
        cols = rec.marker_stations[:, 0] == sec
        e = err2[:, cols][seen[:, cols]]
        per_section[str(sec)] = float(np.sqrt(e.mean())) if e.size else math.nan
    total = err2[seen]
    return ErrorSummary(rms=float(np.sqrt(total.mean())) if total.size else math.nan,
                        per_marker=per_marker, per_section=per_section, n_points=int(total.size),
                        median=float(np.sqrt(np.median(total))) if total.size else math.nan)


def sample_label(rec: Recording, row: int) -> dict[str, Any]:
    """Where a sample is: its row in ``rec``, its time and its pose group's label (the
    pattern of a third-party recording) when the recording has them."""
    out: dict[str, Any] = {"row": int(row), "time_s": float(rec.time[row])}
    if rec.segment is not None:
        gid = int(rec.segment[row])
        labels = dict(re.findall(r"(\d+)=(.*?)(?= \d+=|$)", rec.metadata.get("groups", "")))
        out["pattern"] = labels.get(str(gid), str(gid))
    return out


def unusable_samples(model: ArmModel, rec: Recording) -> list[dict[str, Any]]:
    """The samples a model cannot use, each named (:func:`sample_label`) with the reason:
    a non-finite input, a sample whose tensions the model could not solve for (a
    displacement-driven arm, (D1); the model's ``unsolved_``), or another non-finite
    prediction of a marker that was seen."""
    inputs = rec.model_inputs(model.arm)
    kind = "displacement" if inputs is rec.displacements else "tension"
    bad_input = ~np.all(np.isfinite(inputs), axis=1)
    reasons: dict[int, str] = {}
    for row in np.flatnonzero(bad_input):
        col = int(np.flatnonzero(~np.isfinite(inputs[row]))[0])
        reasons[int(row)] = f"{kind} {model.arm.joint_names[col]} is not finite"
    rows = np.flatnonzero(~bad_input)
    if rows.size:
        pred = model.markers(inputs[rows], rec.marker_stations)
        for r, why in getattr(model, "unsolved_", []):
            reasons.setdefault(int(rows[r]), why)
        seen = rec.visible()[rows]
        lost = np.any(seen & ~np.all(np.isfinite(pred), axis=2), axis=1)
        for r in np.flatnonzero(lost):
            reasons.setdefault(int(rows[r]), "the model's prediction is not finite")
    return [{**sample_label(rec, row), "reason": why} for row, why in sorted(reasons.items())]


def unused_summary(unused: Sequence[Mapping[str, Any]], total: int) -> str:
    """``"2 of 810 samples not used (sample 12, t = 3.4 s, pattern x: reason; ...)"``."""
    def one(u: Mapping[str, Any]) -> str:
        where = f"sample {u['row']}, t = {u['time_s']:.3f} s"
        if "pattern" in u:
            where += f", pattern {u['pattern']!r}"
        return f"{where}: {u['reason']}"

    shown = "; ".join(one(u) for u in list(unused)[:3])
    more = f"; and {len(unused) - 3} more" if len(unused) > 3 else ""
    return f"{len(unused)} of {total} samples not used ({shown}{more})"


def correlation_warnings(names: Sequence[str], corr: np.ndarray,
                         threshold: float = CORRELATION_WARNING) -> list[str]:
    """One warning per cluster of parameters linked by |correlation| >= threshold."""
    p = len(names)
    linked = np.abs(corr) >= threshold
    seen: set[int] = set()
    out = []
    for a in range(p):
        if a in seen:
            continue
        cluster, stack = set(), [a]
        while stack:  # connected component of the "linked" graph
            i = stack.pop()
            if i not in cluster:
                cluster.add(i)
                stack.extend(int(j) for j in np.flatnonzero(linked[i]) if j not in cluster)
        seen |= cluster
        if len(cluster) < 2:
            continue
        idx = sorted(cluster)
        sub = corr[np.ix_(idx, idx)]
        worst = sub[~np.eye(len(idx), dtype=bool)]
        worst_value = worst[np.argmax(np.abs(worst))]
        who = " and ".join([", ".join(names[i] for i in idx[:-1]), names[idx[-1]]])
        out.append(f"{who} are not separable on this data (correlation up to "
                   f"{worst_value:+.3f}); fit fewer of them or add poses that move them "
                   "differently")
    return out


def grouped_folds(groups: np.ndarray, n_folds: int, seed: int = 0) -> list[np.ndarray]:
    """Boolean held-out masks: whole groups, shuffled, dealt round-robin into folds."""
    ids = np.unique(groups)
    n = min(int(n_folds), ids.size)
    if n < 2:
        return []
    order = np.random.default_rng(seed).permutation(ids)
    return [np.isin(groups, order[f::n]) for f in range(n)]


class Calibrator:
    """Bounded (optionally robust) least-squares fit of arm parameters to a recording.

    Parameters
    ----------
    arm: the initial arm (also fixes everything that is not fitted).
    fit: parameters to fit, e.g. ``"B,plane_offset"`` or ``["B1", "K2"]``.
    segments: ``{section: k}`` splits sections into k segments with their own B.
    loss, f_scale: scipy ``least_squares`` loss ('linear', 'soft_l1', 'huber', 'cauchy')
        and its scale in metres.
    log_bound: positive parameters stay within ``initial / log_bound … initial * log_bound``;
        plane offsets within ``±plane_offset_bound`` rad of the initial value.
    n_bootstrap: bootstrap refits over resampled pose groups (0 = Jacobian intervals only).
    n_folds: grouped k-fold for the held-out RMS (0 = skip).
    tolerance: ``ftol``/``xtol``/``gtol`` of ``least_squares``.
    model_factory: builds the model from an ``ArmParams`` (default: the constant-curvature
        model, or the augmented model when the arm has ``effects``).
    """

    def __init__(self, arm: ArmParams, fit: str | Sequence[str] = "B,plane_offset", *,
                 segments: str | Sequence[str] | Mapping[int, int] | None = None,
                 loss: str = "linear", f_scale: float = 0.005, log_bound: float = 20.0,
                 plane_offset_bound: float = math.pi, n_bootstrap: int = 0, n_folds: int = 5,
                 max_nfev: int | None = 200, tolerance: float = 1e-10, random_state: int = 0,
                 progress: bool = False,
                 model_factory: Callable[[ArmParams], ArmModel] = model_from_params) -> None:
        if loss not in ("linear", "soft_l1", "huber", "cauchy", "arctan"):
            raise CalibrationError(f"unknown loss {loss!r}")
        if not (f_scale > 0 and log_bound > 1 and plane_offset_bound > 0):
            raise CalibrationError("need f_scale > 0, log_bound > 1, plane_offset_bound > 0")
        self.arm = arm
        self.fit_spec = fit
        self.segments = parse_segments(segments, arm.n_sections)
        self.loss = loss
        self.f_scale = float(f_scale)
        self.log_bound = float(log_bound)
        self.plane_offset_bound = float(plane_offset_bound)
        self.n_bootstrap = int(n_bootstrap)
        self.n_folds = int(n_folds)
        self.max_nfev = max_nfev
        # Tight: refits for the bootstrap and the folds start at the full-data optimum, and a
        # loose ftol would stop them there at once (intervals too narrow).
        self.tolerance = float(tolerance)
        self.random_state = int(random_state)
        self.progress = progress
        if model_factory is model_from_params and arm.displacement_driven and not arm.effects:
            warm: dict = {}  # the same displacements at nearby parameters: warm Newton

            def model_factory(a: ArmParams, warm: dict = warm) -> ArmModel:
                from ..model.displacement import DisplacementModel

                # a sample (D1) cannot be solved for is a NaN prediction (a finite
                # penalty in the residuals), not the end of the fit
                return DisplacementModel(a, warm_start=warm, strict=False)
        self.model_factory = model_factory
        self.start_arm_ = split_sections(arm, self.segments)
        self.specs_ = _specs_for(self.start_arm_, parse_fit_spec(fit, arm.n_sections))

    # -- transformed parameter vector ------------------------------------------------------
    def _to_x(self, values: np.ndarray) -> np.ndarray:
        return np.array([math.log(v) if s.log else v for s, v in zip(self.specs_, values,
                                                                       strict=True)])

    def _from_x(self, x: np.ndarray) -> np.ndarray:
        return np.array([math.exp(v) if s.log else v for s, v in zip(self.specs_, x,
                                                                       strict=True)])

    def _bounds(self, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = np.empty_like(x0), np.empty_like(x0)
        for j, s in enumerate(self.specs_):
            if s.kind in LINEAR_BOUNDS:
                lo[j], hi[j] = LINEAR_BOUNDS[s.kind]
                continue
            if s.kind == "registration":
                w = REGISTRATION_BOUNDS[0 if s.section <= 3 else 1]
            else:
                w = math.log(self.log_bound) if s.log else self.plane_offset_bound
            lo[j], hi[j] = x0[j] - w, x0[j] + w
        return lo, hi

    def _residual_fn(self, rec: Recording) -> Callable[[np.ndarray], np.ndarray]:
        seen = np.repeat(rec.visible()[..., None], 3, axis=2)
        target = rec.markers[seen]
        tensions, stations = rec.model_inputs(self.arm), rec.marker_stations

        def residuals(x: np.ndarray) -> np.ndarray:
            arm = apply_values(self.start_arm_, self.specs_, self._from_x(x))
            pred = self.model_factory(arm).markers(tensions, stations)
            r = pred[seen] - target
            # A non-finite prediction (an unphysical corner of the bounds) is a big residual,
            # not a crash of the optimiser.
            return np.where(np.isfinite(r), r, 1.0)

        return residuals

    def _solve(self, rec: Recording, x0: np.ndarray):
        from scipy.optimize import least_squares

        lo, hi = self._bounds(self._to_x(self._initial_values()))
        x0 = np.clip(x0, lo + 1e-12, hi - 1e-12)
        return least_squares(self._residual_fn(rec), x0, bounds=(lo, hi), loss=self.loss,
                             f_scale=self.f_scale, x_scale="jac", max_nfev=self.max_nfev,
                             method="trf", ftol=self.tolerance, xtol=self.tolerance,
                             gtol=self.tolerance)

    def _initial_values(self) -> np.ndarray:
        return np.array([get_value(self.start_arm_, s) for s in self.specs_])

    # -- public API ------------------------------------------------------------------------
    def fit(self, recording: Recording) -> Calibrator:
        from tqdm.auto import tqdm

        t_start = time.perf_counter()
        rec = recording
        # samples the start model cannot use (a non-finite input, tensions (D1) has no
        # solution for) are set aside, named, before the fit: they would only add a
        # constant penalty
        unused = [{**u, "stage": "start"}
                  for u in unusable_samples(self.model_factory(self.start_arm_), rec)]
        if unused:
            rec = rec.select(np.setdiff1d(np.arange(rec.n_samples), [u["row"] for u in unused]))
            if rec.n_samples == 0:
                raise CalibrationError(f"{recording.source}: no usable samples: "
                                       + unused_summary(unused, recording.n_samples))
        kept = np.setdiff1d(np.arange(recording.n_samples), [u["row"] for u in unused])
        seen_points = int(rec.visible().sum()) * 3
        p = len(self.specs_)
        if seen_points <= p:
            raise CalibrationError(f"{rec.source}: {seen_points} measured coordinates cannot "
                                   f"determine {p} parameters")
        warnings: list[str] = []
        x_init = self._to_x(self._initial_values())
        groups = rec.pose_groups()
        folds = grouped_folds(groups, self.n_folds, self.random_state) if self.n_folds else []
        total = 1 + len(folds) + self.n_bootstrap
        bar = tqdm(total=total, desc="calibrate", disable=not self.progress, leave=False)

        sol = self._solve(rec, x_init)
        bar.update()
        x_hat = sol.x
        values = self._from_x(x_hat)
        arm_fit = apply_values(self.start_arm_, self.specs_, values)

        # Jacobian intervals (in x space, then mapped to natural units).
        J = sol.jac
        dof = max(sol.fun.size - p, 1)
        s2 = 2.0 * sol.cost / dof
        cov = parameter_covariance(J, s2)
        rank = np.linalg.matrix_rank(J.T @ J)
        if rank < p:
            warnings.append(f"the data determine only {rank} of the {p} parameters "
                            "(singular J^T J): some combinations are not identifiable")
        sd = np.sqrt(np.clip(np.diag(cov), 0.0, None))
        with np.errstate(invalid="ignore", divide="ignore"):
            corr = cov / np.outer(sd, sd)
        corr = np.where(np.isfinite(corr), corr, 0.0)
        np.fill_diagonal(corr, 1.0)
        warnings.extend(correlation_warnings([s.name for s in self.specs_], corr))
        lo, hi = self._bounds(x_init)
        for j, s in enumerate(self.specs_):
            if s.log and sd[j] > 0.5:
                span = 2 * Z95 * sd[j]
                factor = f"a factor {math.exp(span):.3g}" if span < 50 else "many decades"
                warnings.append(f"{s.name} is barely constrained by this data (its 95 % "
                                f"interval spans {factor}; clipped to the fit bounds)")
            if abs(x_hat[j] - lo[j]) < 1e-6 or abs(x_hat[j] - hi[j]) < 1e-6:
                warnings.append(f"{s.name} ended at its bound ({values[j]:.6g} "
                                f"{UNITS[s.kind]}); its interval is not meaningful")

        # Grouped held-out error: refit without each fold, measure on it.
        heldout_rms = heldout_before = None
        if folds:
            err_fit, err_init = [], []
            init_model = self.model_factory(self.start_arm_)
            for mask in folds:
                train, test = rec.select(~mask), rec.select(mask)
                sol_f = self._solve(train, x_hat)
                m_f = self.model_factory(apply_values(self.start_arm_, self.specs_,
                                                      self._from_x(sol_f.x)))
                for model, acc in ((m_f, err_fit), (init_model, err_init)):
                    e = np.sum((model.markers(test.model_inputs(self.arm), test.marker_stations)
                                - test.markers) ** 2, axis=2)
                    acc.append(e[np.isfinite(e)])
                bar.update()
            heldout_rms = float(np.sqrt(np.concatenate(err_fit).mean()))
            heldout_before = float(np.sqrt(np.concatenate(err_init).mean()))
        else:
            warnings.append("fewer than two pose groups: no held-out error")

        # Bootstrap over pose groups.
        boot = []
        if self.n_bootstrap:
            rng = np.random.default_rng(self.random_state)
            ids = np.unique(groups)
            members = [np.flatnonzero(groups == g) for g in ids]
            for _ in range(self.n_bootstrap):
                pick = rng.integers(0, ids.size, ids.size)
                idx = np.concatenate([members[g] for g in pick])
                boot.append(self._solve(rec.select(idx), x_hat).x)
                bar.update()
        bar.close()
        boot_arr = np.array(boot) if boot else None

        if boot_arr is not None and len(boot) >= 10:
            wide = [s.name for j, s in enumerate(self.specs_)
                    if np.ptp(np.percentile(boot_arr[:, j], PERCENTILES95)) > 2 * 2 * Z95 * sd[j]]
            if wide:
                warnings.append("bootstrap intervals are more than twice the Jacobian ones for "
                                f"{', '.join(wide)}: the residuals are correlated within poses "
                                "(a model mismatch), so the Jacobian intervals are too narrow; "
                                "trust the bootstrap")
        estimates = []
        init_vals = self._from_x(x_init)
        for j, s in enumerate(self.specs_):
            # Intervals are clipped to the fit bounds (beyond them they mean nothing).
            lo_x = max(x_hat[j] - Z95 * sd[j], lo[j])
            hi_x = min(x_hat[j] + Z95 * sd[j], hi[j])
            if s.log:
                ci = (math.exp(lo_x), math.exp(hi_x))
                se = float(values[j] * sd[j])
            else:
                ci = (float(lo_x), float(hi_x))
                se = float(sd[j])
            ci_boot = None
            if boot_arr is not None:
                q = np.percentile(boot_arr[:, j], PERCENTILES95)
                ci_boot = (math.exp(q[0]), math.exp(q[1])) if s.log else (float(q[0]),
                                                                          float(q[1]))
            estimates.append(ParameterEstimate(
                name=s.name, kind=s.kind, section=s.section, segment=s.segment,
                unit=UNITS[s.kind], initial=float(init_vals[j]), value=float(values[j]),
                std_error=se, ci95_jacobian=ci, ci95_bootstrap=ci_boot))

        self.arm_ = arm_fit
        self.model_ = self.model_factory(arm_fit)
        self.marker_stations_ = rec.marker_stations.copy()
        # and those the fitted model cannot use (rows of the recording as given)
        for u in unusable_samples(self.model_, rec):
            unused.append({**sample_label(recording, int(kept[u["row"]])),
                           "reason": u["reason"], "stage": "fitted"})
        if unused:
            warnings.append(unused_summary(unused, recording.n_samples)
                            + "; the errors are over the others")
        self.result_ = CalibrationResult(
            parameters=estimates,
            before=error_summary(self.model_factory(self.start_arm_), rec),
            after=error_summary(self.model_, rec),
            heldout_rms_before=heldout_before, heldout_rms=heldout_rms,
            heldout_folds=len(folds), correlation=corr, warnings=warnings,
            initial_arm=self.start_arm_, arm=arm_fit, n_samples=rec.n_samples,
            n_groups=int(np.unique(groups).size), loss=self.loss, success=bool(sol.success),
            message=str(sol.message), nfev=int(sol.nfev), n_bootstrap=len(boot),
            fit_seconds=time.perf_counter() - t_start, segments=dict(self.segments),
            source=rec.source, unused_samples=unused)
        return self

    def predict(self, tensions: np.ndarray, marker_stations: np.ndarray | None = None
                ) -> np.ndarray:
        """Marker positions (M, K, 3) of the fitted model (default: the training stations)."""
        if not hasattr(self, "model_"):
            raise CalibrationError("call fit() before predict()")
        st = self.marker_stations_ if marker_stations is None else marker_stations
        return self.model_.markers(np.asarray(tensions, dtype=float), st)  # or displacements
