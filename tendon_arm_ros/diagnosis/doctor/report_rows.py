"""What a diagnosis reports: one row per model tried, and the diagnosis as a whole (the
JSON of ``tendon-arm diagnose --json``)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from .effect_rules import readable_parameters
from .fit_result import Fit
from .registry import FitRegistry, RecordId

STATUSES = ("explained", "partly_explained", "not_explained", "within_noise")


@dataclass(frozen=True)
class Finding:
    """One candidate (or combination) tried, as reported: its fitted parameters (in the
    form a person reads), scores and the decision."""

    effect: str | list[str]
    parameters: dict[str, float]
    intervals: dict[str, list[float]]
    train_rms_m: float
    heldout_rms_m: float
    delta_ic: float
    accepted: bool
    reason: str

    @property
    def names(self) -> list[str]:
        return [self.effect] if isinstance(self.effect, str) else list(self.effect)

    def to_dict(self) -> dict[str, Any]:
        return {"effect": self.effect, "parameters": self.parameters,
                "intervals": self.intervals, "train_rms_m": self.train_rms_m,
                "heldout_rms_m": self.heldout_rms_m, "delta_ic": self.delta_ic,
                "accepted": self.accepted, "reason": self.reason}


def finding(fit: Fit, accepted: bool, reason: str) -> Finding:
    parameters, intervals = readable_parameters(fit.names, fit.parameters, fit.intervals,
                                                fit.correlation)
    return Finding(fit.label, parameters, intervals, fit.train_rms_m, fit.heldout_rms_m,
                   fit.delta_ic, accepted, reason)


def report_rows(registry: FitRegistry, chosen: RecordId | None,
                chosen_fit: Fit | None) -> list[Finding]:
    """A row per record in the order tried: the latest fit and decision of each; the
    chosen record as finally fitted (``chosen_fit``) and accepted, every other one
    rejected (one accepted before it says it was not chosen)."""
    rows = []
    for rid in registry.records():
        reason = registry.reason(rid)
        if rid == chosen:
            rows.append(finding(chosen_fit, True, reason))
            continue
        if registry.accepted(rid) and chosen is not None:
            reason = f"{reason} (not chosen: another model fits the held-out poses better)"
        rows.append(finding(registry.fit(rid), False, reason))
    return rows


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
