""":class:`Doctor`, the estimator, and the order of its steps (the package docstring)."""

from __future__ import annotations

import math
import os
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from ...model.arm_file import load_arm
from ...model.augmented import EFFECT_NAMES, AugmentedModel
from ...model.factory import model_from_params
from ...model.params import ArmParams
from ...model.protocol import ArmModel
from ...recordings import Recording, read_recording
from ..effects import EFFECTS
from ..locate import locate
from .fit_result import Fit
from .fitting import EffectFitter
from .noise import (
    DEFAULT_NOISE_FLOOR,
    estimate_noise_floor,
    neighbour_noise_floor,
    reversal_dead_band,
)
from .nuisance import NuisanceCalibration
from .problem import FittingProblem
from .registry import FitRegistry, WorstGroups
from .report_rows import Diagnosis, Finding, report_rows
from .samples import DiagnosisError, choose_samples
from .search import WORLD_OFFSET_SHARE, ConditionalSearch, SearchContext
from .settings import DoctorSettings
from .verdict import conclude, identifiability_warnings


class Doctor:
    """Find the physics the arm file leaves out (see the package docstring).

    ``Doctor(candidates, **options)``: ``candidates`` the effects to try (all by
    default); the options are the fields of :class:`~.settings.DoctorSettings`, whose
    defaults are what ``tendon-arm diagnose`` uses (``search``: a search strategy, the
    conditional search by default).
    """

    def __init__(self, candidates: Sequence[str] | None = None, **options: Any) -> None:
        self.settings = DoctorSettings(candidates=candidates, **options)

    def fit(self, recording: Recording, arm: ArmParams,
            heldout: np.ndarray | None = None) -> Doctor:
        """Diagnose ``recording`` against ``arm``.  ``heldout``: optional (T,) boolean
        mask of the samples to judge on (e.g. a separate validation recording appended to
        the training one); by default whole pose groups are drawn at random
        (``holdout_fraction``)."""
        t_start = time.perf_counter()
        s = self.settings
        search = s.search if s.search is not None else ConditionalSearch()
        samples = choose_samples(
            recording, arm, heldout, settle=s.settle, holdout_fraction=s.holdout_fraction,
            seed=s.seed, max_fit_samples=s.max_fit_samples if s.max_fit_samples is not None
            else search.fit_samples)
        rec = samples.recording
        drive = "displacement" if arm.displacement_driven else "tension"
        applicable = tuple(n for n in s.candidates if drive in EFFECTS[n].drives)
        skipped = [n for n in s.candidates if n not in applicable]
        if not applicable:
            raise DiagnosisError(f"no candidate applies to a {drive}-driven arm "
                                 f"({', '.join(skipped)} act on the other kind only)")
        s = replace(s, candidates=applicable)
        self.recording_, self.arm_ = rec, arm
        self.groups_, self.fit_rows_, self.test_rows_ = (samples.groups, samples.fit_rows,
                                                         samples.test_rows)
        self.warnings_ = list(samples.warnings)
        if skipped and self.settings.candidates != EFFECT_NAMES:
            self.warnings_.append(f"not tried on a {drive}-driven arm: {', '.join(skipped)} "
                                  "(they act on the other kind of arm only)")
        self.dead_band_ = reversal_dead_band(rec, arm)
        self.noise_floor_ = floor = self._noise_floor(rec, arm)
        problem = FittingProblem(rec, arm, loss=s.loss, reversal_dead_band=self.dead_band_)
        self._baseline(problem)

        fitter = EffectFitter(problem, self.test_rows_, self.groups_, floor, s.arm_tolerance,
                              s.say)
        worst_groups = WorstGroups(problem, self.test_rows_, self.groups_)
        self.registry_ = registry = FitRegistry()
        context = SearchContext(s, problem, fitter, registry, worst_groups, self.fit_rows_,
                                floor, self.base_held_, _world_offset(self.location_),
                                self.base_group_mse_)
        outcome = search.select(context)
        self.warnings_ += identifiability_warnings(registry, outcome.singles, outcome.chosen,
                                                   self.base_held_, floor)
        final: Fit | None = None
        if outcome.chosen is not None:
            selected = registry.fit(outcome.chosen)
            refit = fitter.refit_past_the_slack_clip(selected)
            worst_groups.carry(selected, refit)
            final = NuisanceCalibration(problem, self.test_rows_, floor, s.arm_tolerance,
                                        s.say).calibrate(refit)
        self.findings_ = report_rows(registry, outcome.chosen, final)
        self.chosen_fit_ = final
        self.chosen_: Finding | None = None if outcome.chosen is None \
            else self.findings_[outcome.chosen]  # the rows are in the records' order
        self.final_effects_ = {} if final is None else final.block
        self.final_arm_ = final.arm if final is not None and final.arm is not None else arm
        seconds = time.perf_counter() - t_start
        verdict = conclude(problem, worst_groups, final, self.location_, self.base_held_, floor,
                           s.explain_factor, s.concentrated_factor, s.arm_tolerance)
        self.diagnosis_ = Diagnosis(
            verdict="none" if final is None else final.label, findings=self.findings_,
            baseline={"train_rms_m": self.base_train_, "heldout_rms_m": self.base_held_,
                      "per_section_rms_m": self.location_["per_section_rms_m"]},
            final_model={"effects": self.final_effects_,
                         "heldout_rms_m": self.base_held_ if final is None
                         else final.heldout_rms_m, "file": None,
                         "calibration": None if final is None else final.calibration},
            location=self.location_, noise_floor_m=floor, warnings=self.warnings_,
            statement=verdict.statement, timing_s=seconds, status=verdict.status,
            remaining=verdict.remaining)
        return self

    def _noise_floor(self, rec: Recording, arm: ArmParams) -> float:
        """The given floor, or the one measured at the holds, or from the second
        differences along the tension path, or the default (each fallback warned)."""
        floor = self.settings.noise_floor_m or estimate_noise_floor(rec)
        if floor is None:
            floor = neighbour_noise_floor(rec, arm)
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
        return floor

    def _baseline(self, problem: FittingProblem) -> None:
        """The arm file's model: where it fails (the locator) and its scores."""
        rec, arm, floor = self.recording_, self.arm_, self.noise_floor_
        # the whole recording in time order: an arm file's own effects may read the
        # samples' times (a time offset) or their history (a play)
        base_pred = problem.predict({}, np.arange(rec.n_samples), True)
        self.location_ = locate(rec, arm, base_pred, floor)
        rows = self.fit_rows_
        r_train = problem.residuals({}, rows, False)
        self.base_train_ = math.sqrt(float(r_train @ r_train) / max(problem.n_scalar(rows) / 3, 1))
        self.base_held_, self.base_group_mse_ = problem.heldout_scores(
            {}, False, None, self.test_rows_, self.groups_)
        self.settings.say(f"baseline: train {self.base_train_ * 1e3:.2f} mm, held-out "
                          f"{self.base_held_ * 1e3:.2f} mm, noise floor {floor * 1e3:.2f} mm")

    def _check_fitted(self) -> None:
        if not hasattr(self, "diagnosis_"):
            raise RuntimeError("call fit(recording, arm) first")

    @property
    def model_(self) -> ArmModel:
        """The final model: the arm file (as calibrated) with the accepted effects."""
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


def _world_offset(location: dict[str, Any]) -> np.ndarray | None:
    """The unit world offset of the arm file's residual (the locator's mean vector),
    when it holds a sizeable share of the residual; else None."""
    world = location["world"]
    mean, share = np.asarray(world["mean_vector_m"]), world["mean_share"]
    if share > WORLD_OFFSET_SHARE and np.linalg.norm(mean) > 0:
        return mean / np.linalg.norm(mean)
    return None


def diagnose_file(recording_path: str | os.PathLike[str], arm_path: str | os.PathLike[str],
                  **options: Any) -> Doctor:
    """Read a recording file and an arm file, and fit a :class:`Doctor` on them."""
    return Doctor(**options).fit(read_recording(recording_path), load_arm(arm_path))
