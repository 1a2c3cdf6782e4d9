"""The doctor's report: the recordings report (``report.render_report``) with the
baseline and the accepted augmented model side by side, the findings table, the
plain-language statement and a residual map of the baseline."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..model.factory import model_from_params
from .arm_report import ReportFiles, Table, _figure, _save, mm, render_report


def _fmt(v: Any) -> str:
    return f"{v:.4g}" if isinstance(v, float) else str(v)


def residual_map_figure(doc: Any, path: Path) -> Path:
    """Baseline residual vectors (x5 for visibility, top and side view) at every marker,
    and the residual per marker split into radial/tangential/axial components."""
    rec = doc.recording_
    base = model_from_params(doc.arm_).markers(rec.tensions, rec.marker_stations)
    final = doc.predict(rec.tensions, rec.marker_stations)
    fig = _figure(11, 3.8)
    ax1, ax2, ax3 = fig.subplots(1, 3)
    for k in range(rec.n_markers):
        p, r = base[:, k], rec.markers[:, k] - base[:, k]
        ok = np.all(np.isfinite(r), axis=1)
        for ax, (a, b) in ((ax1, (0, 1)), (ax2, (0, 2))):
            ax.quiver(p[ok, a] * 1e3, p[ok, b] * 1e3, r[ok, a] * 1e3, r[ok, b] * 1e3,
                      angles="xy", scale_units="xy", scale=0.2, width=0.002,
                      color=f"C{k}", label=rec.marker_names[k] if a == 0 and b == 1 else None)
    for ax, name in ((ax1, "top view (x-y)"), (ax2, "side view (x-z)")):
        ax.set_title(f"baseline residual x5, {name}", fontsize=8)
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, lw=0.3)
        ax.set_xlabel("mm")
    ax1.legend(fontsize=7)
    names = rec.marker_names
    width = 0.38
    x = np.arange(len(names))
    for j, (label, pred) in enumerate((("baseline", base), ("augmented", final))):
        e = np.sqrt(np.nanmean(np.sum((rec.markers - pred) ** 2, axis=2), axis=0))
        ax3.bar(x + (j - 0.5) * width, e * 1e3, width, label=label)
    floor = doc.diagnosis_.noise_floor_m
    ax3.axhline(floor * 1e3, color="k", lw=0.8, ls="--", label="noise floor")
    ax3.set_xticks(x, names, fontsize=7)
    ax3.set_ylabel("RMS error [mm]")
    ax3.set_title("per marker, before / after", fontsize=8)
    ax3.legend(fontsize=7)
    return _save(fig, path)


def write_report(doc: Any, out_dir: str | Path) -> ReportFiles:
    """Markdown + HTML report of a fitted :class:`~tendon_arm_ros.diagnosis.doctor.Doctor`."""
    d = doc.diagnosis_
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    verdict = d.verdict if isinstance(d.verdict, str) else " + ".join(d.verdict)
    models = {"arm file (baseline)": model_from_params(doc.arm_)}
    if d.verdict != "none":
        models[f"augmented: {verdict}"] = doc.model_
    rows = []
    for f in d.findings:
        name = f.effect if isinstance(f.effect, str) else " + ".join(f.effect)
        rows.append([name, "yes" if f.accepted else "no", mm(f.train_rms_m),
                     mm(f.heldout_rms_m), f"{f.delta_ic:+.1f}", f.reason])
    findings_table = Table("Candidates tried (fitted on training poses, scored on held-out "
                           "pose groups)", ["effect", "accepted", "train RMS", "held-out RMS",
                                            "delta IC", "reason"], rows)
    tables = [findings_table]
    chosen = doc.chosen_
    if chosen is not None:
        prow = [[k, _fmt(v), f"[{_fmt(chosen.intervals[k][0])}, {_fmt(chosen.intervals[k][1])}]"]
                for k, v in chosen.parameters.items()]
        tables.append(Table("Fitted parameters of the accepted model (95 % intervals)",
                            ["parameter", "value", "interval"], prow))
    b = d.baseline
    tables.append(Table("Held-out RMS", ["model", "held-out RMS"],
                        [["baseline", mm(b["heldout_rms_m"])],
                         [verdict, mm(d.final_model["heldout_rms_m"])],
                         ["noise floor", mm(d.noise_floor_m)]]))
    text = "## Finding\n\n" + d.statement + "\n"
    if d.warnings:
        text += "\n## Warnings\n\n" + "\n".join(f"- {w}" for w in d.warnings) + "\n"
    files = render_report(out, doc.recording_, models, title=f"Mismatch doctor: {verdict}",
                          tables=tables, findings=text, basename="diagnosis")
    extra = residual_map_figure(doc, out / "diagnosis_residual_map.png")
    with files.markdown.open("a") as fh:
        fh.write(f"\n### Residual map\n\n![Residual map]({extra.name})\n")
    files.figures.append(extra)
    return files
