"""Reports: files exist, images are real PNGs, HTML is self-contained, and every number in
the calibration report is the one in the JSON summary."""

from __future__ import annotations

import base64
import re

import numpy as np
import pytest

from tendon_arm_ros.calibration.arm_fit import Calibrator
from tendon_arm_ros.diagnosis.arm_report import Table, calibration_report, mm, render_report
from tendon_arm_ros.model.arm_file import load_arm
from tendon_arm_ros.model.constant_curvature import ConstantCurvatureModel
from tendon_arm_ros.recordings import Recording

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
STATIONS = np.array([[1, 0.5], [1, 1.0], [2, 1.0], [3, 0.5], [3, 1.0]])


@pytest.fixture(scope="module")
def fitted():
    arm = load_arm()
    rng = np.random.default_rng(3)
    truth = arm.replace(bending_stiffness=arm.bending_stiffness * [1.15, 0.9, 1.2],
                        plane_offsets=np.array([0.05, -0.1, 0.08]),
                        segment_stiffness=tuple(np.array([b]) for b in
                                                arm.bending_stiffness * [1.15, 0.9, 1.2]))
    tensions = np.repeat(rng.uniform(0, 150, (25, 9)) * (rng.random((25, 9)) < 0.4), 4, axis=0)
    markers = ConstantCurvatureModel(truth).markers(tensions, STATIONS)
    markers += rng.normal(0, 1e-3, markers.shape)
    markers[5, 2] = np.nan
    rec = Recording(time=np.arange(len(tensions)) * 0.05, tensions=tensions,
                    marker_stations=STATIONS, markers=markers, source="simulated",
                    segment=np.arange(len(tensions)) // 4)
    cal = Calibrator(arm, "B,plane_offset", n_bootstrap=3, n_folds=3).fit(rec)
    return rec, cal.result_


def _check_png(path):
    data = path.read_bytes()
    assert data.startswith(PNG_MAGIC) and len(data) > 5000


def test_calibration_report_renders_and_matches_json(tmp_path, fitted):
    rec, res = fitted
    files = calibration_report(tmp_path, rec, res)
    summary = res.to_dict()
    assert files.markdown.is_file() and files.html.is_file() and len(files.figures) == 3
    for f in files.figures:
        _check_png(f)
    md = files.markdown.read_text()
    html = files.html.read_text()
    # Self-contained: every figure embedded, no external references.
    embedded = re.findall(r'src="data:image/png;base64,([A-Za-z0-9+/=]+)"', html)
    assert len(embedded) == 3
    assert all(base64.b64decode(e).startswith(PNG_MAGIC) for e in embedded)
    assert "src=\"http" not in html and ".png\"" not in html
    # The numbers: held-out and train RMS, every parameter and interval, per-section errors.
    for key in ("heldout_rms_m", "heldout_rms_before_m", "rms_train_m", "rms_before_m"):
        assert mm(summary[key]) in md and mm(summary[key]) in html
    assert (f"| median error, training poses | {mm(summary['before']['median_m'])} | "
            f"{mm(summary['after']['median_m'])} |") in md
    rows = {r.split("|")[1].strip(): [c.strip() for c in r.split("|")[2:-1]]
            for r in md.splitlines() if re.match(r"^\| (B|plane_offset)\d", r)}
    assert set(rows) == {p["name"] for p in summary["parameters"]}
    for p in summary["parameters"]:
        unit, initial, value, _se, ci_j, ci_b = rows[p["name"]]
        assert float(value) == pytest.approx(p["value"], rel=1e-5)
        assert float(initial) == pytest.approx(p["initial"], rel=1e-5)
        lo, hi = map(float, ci_j.strip("[]").split(","))
        assert (lo, hi) == pytest.approx(tuple(p["ci95_jacobian"]), rel=1e-5)
        lo, hi = map(float, ci_b.strip("[]").split(","))
        assert (lo, hi) == pytest.approx(tuple(p["ci95_bootstrap"]), rel=1e-5)
        assert unit == p["unit"]
    for sec, v in summary["after"]["per_section_m"].items():
        assert re.search(rf"\| {sec} \| {re.escape(mm(summary['before']['per_section_m'][sec]))}"
                         rf" \| {re.escape(mm(v))} \|", md)
    held = re.search(r"Held-out RMS: ([0-9.]+) mm", md)
    assert float(held.group(1)) * 1e-3 == pytest.approx(summary["heldout_rms_m"], rel=1e-5)


def test_render_report_is_reusable_with_any_models(tmp_path, fitted):
    rec, res = fitted
    models = {"table I": ConstantCurvatureModel(res.initial_arm),
              "fitted": ConstantCurvatureModel(res.arm),
              "consistent": ConstantCurvatureModel(res.arm, variant="consistent")}
    table = Table("Candidate effects", ["effect", "score"], [["gravity", "0.1"]])
    files = render_report(tmp_path / "r", rec, models, title="Doctor", tables=[table],
                          findings="# Findings\n\nThe tip bends less.\n\n- gravity\n- friction",
                          poses=[0, 10], basename="doctor")
    md = files.markdown.read_text()
    html = files.html.read_text()
    assert "| gravity | 0.1 |" in md and "<li>friction</li>" in html
    for label in models:
        assert f"| {label} |" in md
    for f in files.figures:
        _check_png(f)
    with pytest.raises(ValueError, match="outside the recording"):
        render_report(tmp_path / "x", rec, models, poses=[10_000])
    with pytest.raises(ValueError, match="at least one model"):
        render_report(tmp_path / "x", rec, {})


def test_report_command_draws_arm_files(tmp_path, fitted, capsys):
    from tendon_arm_ros.cli import main as cli_main
    from tendon_arm_ros.recordings import write_csv

    rec, res = fitted
    write_csv(rec, tmp_path / "rec.csv")
    res.initial_arm.save(tmp_path / "nominal.yaml")
    res.arm.save(tmp_path / "fitted.yaml")
    assert cli_main(["report", str(tmp_path / "rec.csv"), "--arm", str(tmp_path / "nominal.yaml"),
                     "--arm", str(tmp_path / "fitted.yaml"), "--out", str(tmp_path / "r")]) == 0
    md = (tmp_path / "r" / "report.md").read_text()
    assert f"| fitted | {mm(res.train_rms)} |" in md
    assert md.count(f"{mm(res.after.median)} |") >= 1
    assert f"| nominal | {mm(res.before.rms)} |" in md
    assert "report:" in capsys.readouterr().out
