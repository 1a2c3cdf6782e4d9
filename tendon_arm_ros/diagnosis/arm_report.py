"""Markdown and self-contained HTML reports with matplotlib figures.

Two entry points:

* :func:`render_report` (reusable): a recording, any number of models by label
  (e.g. ``{"before": m0, "after": m1}``), extra tables and findings text.  It
  draws top and side views of measured markers against each model's backbone
  for chosen poses (like the paper's Figs. 9-11), the RMS error per marker and
  per section for every model, and the error over time.
* :func:`calibration_report`: the same for a
  :class:`~tendon_arm_ros.calibration.arm_fit.CalibrationResult`, adding the
  fitted-parameter table (value, 95 % intervals) and the held-out RMS.  Every
  number it prints is taken from ``result.to_dict()`` (the JSON summary), so the
  report and the JSON cannot disagree.

Figures are PNG files beside the Markdown; the HTML embeds them as base64.
"""

from __future__ import annotations

import base64
import html
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..calibration.arm_fit import error_summary
from ..model.protocol import ArmModel
from ..recordings import Recording

COLORS = ("#d62728", "#1f77b4", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b")


@dataclass
class Table:
    title: str
    header: Sequence[str]
    rows: Sequence[Sequence[Any]]

    def markdown(self) -> str:
        lines = [f"### {self.title}", "", "| " + " | ".join(map(str, self.header)) + " |",
                 "|" + "|".join("---" for _ in self.header) + "|"]
        lines += ["| " + " | ".join(map(str, r)) + " |" for r in self.rows]
        return "\n".join(lines)

    def html(self) -> str:
        head = "".join(f"<th>{html.escape(str(h))}</th>" for h in self.header)
        body = "".join("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in r) + "</tr>"
                       for r in self.rows)
        return (f"<h3>{html.escape(self.title)}</h3>\n<table><thead><tr>{head}</tr></thead>"
                f"<tbody>{body}</tbody></table>")


@dataclass
class ReportFiles:
    directory: Path
    markdown: Path
    html: Path
    figures: list[Path] = field(default_factory=list)


def mm(value_m: float | None) -> str:
    """A length in metres printed in millimetres (6 significant digits; '-' for None/NaN)."""
    if value_m is None or not math.isfinite(value_m):
        return "-"
    return f"{value_m * 1e3:.6g} mm"


def choose_poses(rec: Recording, n: int = 4) -> list[int]:
    """Sample indices spread over the recorded deflection: the most bent, and others at
    decreasing quantiles of the outermost visible marker's distance from the straight line."""
    seen = rec.visible()
    if not seen.any():
        return [0]
    k_out = int(np.max(np.flatnonzero(seen.any(axis=0))))
    pts = rec.markers[:, k_out]
    lateral = np.hypot(pts[:, 0], pts[:, 1])
    valid = np.flatnonzero(np.isfinite(lateral))
    order = valid[np.argsort(lateral[valid])]
    picks: list[int] = []
    for q in np.linspace(1.0, 0.3, n):
        i = int(order[min(len(order) - 1, int(q * (len(order) - 1)))])
        if i not in picks:
            picks.append(i)
    return picks


def _figure(width: float, height: float):
    from matplotlib.figure import Figure

    return Figure(figsize=(width, height), dpi=100, layout="constrained")


def _save(fig, path: Path) -> Path:
    fig.savefig(path, format="png")
    return path


def shapes_figure(rec: Recording, models: Mapping[str, ArmModel], poses: Sequence[int],
                  path: Path) -> Path:
    """Top (x-y) and side (x-z, y-z) views of measured markers vs model backbones."""
    fig = _figure(11, 3.0 * len(poses) + 0.5)
    axes = fig.subplots(len(poses), 3, squeeze=False)
    for row, i in enumerate(poses):
        meas = rec.markers[i]
        for label_k, (label, model) in enumerate(models.items()):
            bb = model.backbone(rec.tensions[i:i + 1], stations_per_section=20).position[0]
            c = COLORS[label_k % len(COLORS)]
            for ax, (a, b) in zip(axes[row], ((0, 1), (0, 2), (1, 2)), strict=True):
                ax.plot(bb[:, a] * 1e3, bb[:, b] * 1e3, "-", color=c, lw=1.6,
                        label=f"model: {label}")
                pred = model.markers(rec.tensions[i:i + 1], rec.marker_stations)[0]
                ax.plot(pred[:, a] * 1e3, pred[:, b] * 1e3, "o", mfc="none", color=c, ms=5)
        for ax, (a, b), name in zip(axes[row], ((0, 1), (0, 2), (1, 2)),
                                    ("top view (x-y)", "side view (x-z)", "side view (y-z)"),
                                    strict=True):
            ax.plot(meas[:, a] * 1e3, meas[:, b] * 1e3, "k+", ms=9, mew=1.8, label="measured")
            ax.set_xlabel("xyz"[a] + " [mm]")
            ax.set_ylabel("xyz"[b] + " [mm]")
            ax.set_aspect("equal", adjustable="datalim")
            ax.grid(True, lw=0.3)
            ax.set_title(f"sample {i} (t = {rec.time[i] - rec.time[0]:.2f} s): {name}",
                         fontsize=8)
        if row == 0:
            axes[0, 0].legend(fontsize=7, loc="best")
    return _save(fig, path)


def residual_bars_figure(summaries: Mapping[str, Any], path: Path) -> Path:
    """RMS error per marker and per section, one bar per model."""
    fig = _figure(11, 3.6)
    ax_m, ax_s = fig.subplots(1, 2, width_ratios=(3, 1))
    labels = list(summaries)
    markers = list(next(iter(summaries.values())).per_marker)
    sections = list(next(iter(summaries.values())).per_section)
    width = 0.8 / max(len(labels), 1)
    for k, label in enumerate(labels):
        s = summaries[label]
        x = np.arange(len(markers)) + k * width
        ax_m.bar(x, [s.per_marker[m] * 1e3 for m in markers], width, label=label,
                 color=COLORS[k % len(COLORS)])
        xs = np.arange(len(sections)) + k * width
        ax_s.bar(xs, [s.per_section[m] * 1e3 for m in sections], width, label=label,
                 color=COLORS[k % len(COLORS)])
    ax_m.set_xticks(np.arange(len(markers)) + width * (len(labels) - 1) / 2, markers,
                    rotation=45, fontsize=7)
    ax_s.set_xticks(np.arange(len(sections)) + width * (len(labels) - 1) / 2,
                    [f"section {s}" for s in sections], fontsize=7)
    ax_m.set_ylabel("RMS 3-D error [mm]")
    ax_m.set_title("per marker")
    ax_s.set_title("per section")
    ax_m.legend(fontsize=7)
    for ax in (ax_m, ax_s):
        ax.grid(True, axis="y", lw=0.3)
    return _save(fig, path)


def error_time_figure(rec: Recording, models: Mapping[str, ArmModel], path: Path) -> Path:
    """3-D error of the outermost marker over the recording, per model."""
    fig = _figure(11, 3.0)
    ax = fig.subplots()
    k = rec.n_markers - 1
    for j, (label, model) in enumerate(models.items()):
        pred = model.markers(rec.tensions, rec.marker_stations)
        err = np.linalg.norm(pred[:, k] - rec.markers[:, k], axis=1)
        # Points, not lines: skipped samples leave gaps that a line would bridge.
        ax.plot(rec.time - rec.time[0], err * 1e3, ".", ms=2, color=COLORS[j % len(COLORS)],
                label=label)
    ax.set_xlabel("time since the first sample [s]")
    ax.set_ylabel(f"{rec.marker_names[k]} error [mm]")
    ax.grid(True, lw=0.3)
    ax.legend(fontsize=7)
    return _save(fig, path)


def _md_to_html(text: str) -> str:
    out = []
    for block in text.strip().split("\n\n"):
        lines = block.splitlines()
        if all(ln.lstrip().startswith(("- ", "* ")) for ln in lines if ln.strip()):
            out.append("<ul>" + "".join(f"<li>{html.escape(ln.lstrip()[2:])}</li>"
                                        for ln in lines if ln.strip()) + "</ul>")
        elif lines and lines[0].startswith("#"):
            level = min(len(lines[0]) - len(lines[0].lstrip("#")) + 1, 6)
            out.append(f"<h{level}>{html.escape(lines[0].lstrip('#').strip())}</h{level}>")
            if lines[1:]:
                out.append("<p>" + html.escape(" ".join(lines[1:])) + "</p>")
        else:
            out.append("<p>" + html.escape(" ".join(lines)) + "</p>")
    return "\n".join(out)


_CSS = ("body{font-family:sans-serif;max-width:1100px;margin:2em auto;color:#222}"
        "table{border-collapse:collapse;margin:0.5em 0 1.5em}"
        "td,th{border:1px solid #bbb;padding:3px 8px;font-size:13px;text-align:right}"
        "th{background:#eee}img{max-width:100%;border:1px solid #ddd}")


def render_report(out_dir: str | Path, recording: Recording, models: Mapping[str, ArmModel], *,
                  title: str = "Model vs recording", tables: Sequence[Table] = (),
                  findings: str = "", poses: Sequence[int] | None = None,
                  basename: str = "report") -> ReportFiles:
    """Write ``<basename>.md``, ``<basename>.html`` and PNG figures into ``out_dir``.

    ``models`` maps a label to an :class:`~tendon_arm_ros.model.protocol.ArmModel`; each is
    drawn and its error per marker/section tabulated.  ``tables`` and ``findings``
    (Markdown-ish text: paragraphs, ``- `` lists, ``#`` headings) come first.
    """
    if not models:
        raise ValueError("render_report needs at least one model")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    poses = list(poses) if poses is not None else choose_poses(recording)
    bad = [i for i in poses if not 0 <= i < recording.n_samples]
    if bad:
        raise ValueError(f"poses {bad} are outside the recording's {recording.n_samples} samples")
    summaries = {label: error_summary(m, recording) for label, m in models.items()}
    figs = [
        ("Measured markers (+) vs model backbones (lines; circles: model markers)",
         shapes_figure(recording, models, poses, out / f"{basename}_shapes.png")),
        ("RMS error per marker and per section",
         residual_bars_figure(summaries, out / f"{basename}_residuals.png")),
        ("Error of the outermost marker over time",
         error_time_figure(recording, models, out / f"{basename}_error_time.png")),
    ]
    err_table = Table("RMS 3-D marker error per model",
                      ["model", "all markers", *[f"section {s}" for s in
                                                 next(iter(summaries.values())).per_section],
                       "median (all markers)"],
                      [[label, mm(s.rms), *[mm(v) for v in s.per_section.values()],
                        mm(s.median)] for label, s in summaries.items()])
    all_tables = [*tables, err_table]
    info = (f"Recording: `{recording.source}`, {recording.n_samples} samples, "
            f"{recording.n_markers} markers ({', '.join(recording.marker_names)}); "
            f"{recording.skipped.summary()}.")
    md = [f"# {title}", "", info, ""]
    if findings:
        md += [findings.strip(), ""]
    for t in all_tables:
        md += [t.markdown(), ""]
    for caption, path in figs:
        md += [f"### {caption}", "", f"![{caption}]({path.name})", ""]
    md_path = out / f"{basename}.md"
    md_path.write_text("\n".join(md))
    body = [f"<h1>{html.escape(title)}</h1>", f"<p>{html.escape(info)}</p>"]
    if findings:
        body.append(_md_to_html(findings))
    body += [t.html() for t in all_tables]
    for caption, path in figs:
        data = base64.b64encode(path.read_bytes()).decode("ascii")
        body.append(f"<h3>{html.escape(caption)}</h3>\n"
                    f'<img alt="{html.escape(caption)}" src="data:image/png;base64,{data}">')
    html_path = out / f"{basename}.html"
    html_path.write_text("<!DOCTYPE html>\n<html><head><meta charset='utf-8'><title>"
                         f"{html.escape(title)}</title><style>{_CSS}</style></head><body>\n"
                         + "\n".join(body) + "\n</body></html>\n")
    return ReportFiles(out, md_path, html_path, [p for _, p in figs])


def _interval(ci: Sequence[float] | None) -> str:
    return "-" if ci is None else f"[{ci[0]:.6g}, {ci[1]:.6g}]"


def calibration_tables(summary: Mapping[str, Any]) -> list[Table]:
    """Tables for a calibration, built only from the JSON summary (``result.to_dict()``)."""
    params = Table("Fitted parameters (95 % intervals)",
                   ["parameter", "unit", "initial", "fitted", "std error",
                    "95 % CI (Jacobian)", "95 % CI (bootstrap)"],
                   [[p["name"], p["unit"], f"{p['initial']:.6g}", f"{p['value']:.6g}",
                     f"{p['std_error']:.3g}", _interval(p["ci95_jacobian"]),
                     _interval(p["ci95_bootstrap"])] for p in summary["parameters"]])
    errors = Table("Fit quality (RMS 3-D marker error)",
                   ["quantity", "before fit", "after fit"],
                   [["training poses", mm(summary["rms_before_m"]), mm(summary["rms_train_m"])],
                    [f"held-out poses ({summary['heldout_folds']}-fold, grouped)",
                     mm(summary["heldout_rms_before_m"]), mm(summary["heldout_rms_m"])],
                    ["median error, training poses", mm(summary["before"]["median_m"]),
                     mm(summary["after"]["median_m"])]])
    sections = sorted(summary["before"]["per_section_m"])
    per_section = Table("RMS error per section",
                        ["section", "before fit", "after fit"],
                        [[s, mm(summary["before"]["per_section_m"][s]),
                          mm(summary["after"]["per_section_m"][s])] for s in sections])
    return [params, errors, per_section]


def calibration_findings(summary: Mapping[str, Any]) -> str:
    lines = [f"Calibration of {len(summary['parameters'])} parameters on "
             f"{summary['n_samples']} samples in {summary['n_pose_groups']} pose groups "
             f"(loss: {summary['loss']}, {summary['nfev']} evaluations, "
             f"{summary['n_bootstrap']} bootstrap refits).",
             "",
             f"Held-out RMS: {mm(summary['heldout_rms_m'])} after the fit, "
             f"{mm(summary['heldout_rms_before_m'])} with the initial parameters; training RMS "
             f"{mm(summary['rms_train_m'])} (before: {mm(summary['rms_before_m'])})."]
    if summary["warnings"]:
        lines += ["", "## Identifiability and other warnings", ""]
        lines += [f"- {w}" for w in summary["warnings"]]
    return "\n".join(lines)


def calibration_report(out_dir: str | Path, recording: Recording, result, *,
                       poses: Sequence[int] | None = None,
                       title: str = "Calibration report") -> ReportFiles:
    """The report of a calibration: before/after models, parameter table, held-out RMS."""
    from ..model.factory import model_from_params

    summary = result.to_dict()
    models = {"initial": model_from_params(result.initial_arm),
              "fitted": model_from_params(result.arm)}
    return render_report(out_dir, recording, models, title=title,
                         tables=calibration_tables(summary),
                         findings=calibration_findings(summary), poses=poses,
                         basename="calibration")
