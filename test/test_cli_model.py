"""The tendon-arm fk / ik / track / bench commands, run as a user runs them."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tendon_arm_ros.model import default_arm, forward_kinematics

TENDON_ARM = str(Path(sys.executable).with_name("tendon-arm"))


def run(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    proc = subprocess.run([TENDON_ARM, *args], capture_output=True, text=True, timeout=120)
    if check:
        assert proc.returncode == 0, proc.stderr
    return proc


def test_fk_json_keys_and_values():
    t = [80, 0, 0, 0, 10, 0, 5, 0, 0]
    out = json.loads(run("fk", "--tensions", *map(str, t), "--json").stdout)
    assert set(out) == {"tip_position", "tip_orientation", "sections"}
    np.testing.assert_allclose(out["tip_position"],
                               forward_kinematics(default_arm(), t).position[0], atol=1e-12)
    assert len(out["tip_orientation"]) == 4
    assert [set(s) for s in out["sections"]] == [
        {"arc_length", "bending_angle", "plane_angle"}] * 3


def test_fk_reads_a_csv_with_or_without_header(tmp_path):
    with_header = tmp_path / "a.csv"
    with_header.write_text("t11,t12,t13,t21,t22,t23,t31,t32,t33\n0,0,0,0,0,0,0,0,0\n"
                           "50,50,50,50,50,50,50,50,50\n")
    lines = run("fk", "--input", str(with_header), "--json").stdout.splitlines()
    assert len(lines) == 2
    assert json.loads(lines[0])["tip_position"] == [0.0, 0.0, -1.4]
    bare = tmp_path / "b.csv"
    bare.write_text("10,0,0,0,0,0,0,0,0\n")
    assert len(run("fk", "--input", str(bare), "--json").stdout.splitlines()) == 1


def test_fk_consistent_variant_differs():
    t = ["0"] * 6 + ["30", "0", "0"]
    a = json.loads(run("fk", "--tensions", *t, "--json").stdout)
    b = json.loads(run("fk", "--variant", "consistent", "--tensions", *t, "--json").stdout)
    assert a["tip_position"] != b["tip_position"]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["fk", "--tensions", "1", "2", "3"], "expected 9 arguments"),
        (["fk", "--tensions", *(["1"] * 8), "nan"], "tendon_3_3 is not finite"),
        (["fk", "--tensions", *(["1"] * 8), "-4"], "tendon_3_3 is negative"),
        (["fk", "--arm", "/nonexistent/arm.yaml", "--tensions", *(["0"] * 9)],
         "cannot read arm file"),
        (["ik", "--target", "0", "0"], "expected 3 arguments"),
        (["ik", "--target", "0", "0", "nan"], "3 finite numbers"),
        (["track", "spiral"], "invalid choice"),
    ],
)
def test_bad_arguments_exit_non_zero_with_one_line(args, message):
    proc = run(*args, check=False)
    assert proc.returncode != 0
    assert message in proc.stderr
    assert "Traceback" not in proc.stderr


def test_fk_csv_errors_name_the_row(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("1,2,3,4,5,6,7,8,9\n1,2,3\n")
    proc = run("fk", "--input", str(bad), check=False)
    assert proc.returncode == 2
    assert "bad.csv: row 2: expected 9 tensions, got 3" in proc.stderr


def test_ik_converged_and_unreachable():
    target = forward_kinematics(default_arm(), [20, 0, 5, 10, 0, 0, 0, 8, 0]).position[0]
    out = json.loads(run("ik", "--target", *map(str, target), "--json").stdout)
    assert out["status"] == "converged" and out["residual_m"] < 1e-6
    assert len(out["tensions"]) == 9
    np.testing.assert_allclose(out["tip_position"], target, atol=1e-6)
    proc = run("ik", "--target", "1", "1", "1", "--json", check=False)
    assert proc.returncode == 1
    res = json.loads(proc.stdout)
    assert res["status"] == "unreachable" and res["residual_m"] > 1.0


def test_track_line_writes_a_plot(tmp_path):
    png = tmp_path / "line.png"
    out = json.loads(run("track", "line", "--points", "30", "--plot", str(png), "--json").stdout)
    assert out["points"] == 30 and len(out["errors_m"]) == 30
    assert out["errors_m"][0] < 1e-6
    assert png.stat().st_size > 10_000
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_bench_model_reports_ratios_against_baselines():
    rows = json.loads(run("bench", "--section", "model", "--quick", "--json").stdout)
    names = {r["name"] for r in rows}
    assert {"FK, one configuration", "IK per waypoint along a path, line",
            "IK per waypoint along a path, reachable helix",
            "IK per clipped waypoint, paper helix (250 N)"} <= names
    for r in rows:
        assert r["baseline_value"] is not None and r["ratio"] is not None and r["value"] > 0


def test_coupling_demonstration_fig5(tmp_path):
    png = tmp_path / "fig5.png"
    out = json.loads(run("coupling", "--steps", "5", "--plot", str(png), "--json").stdout)
    phi = np.array(out["bending_angle"])
    assert phi.shape == (5, 3)
    assert np.all(np.diff(phi, axis=0) > 0)  # every section bends more as t_3_1 rises
    assert png.stat().st_size > 10_000
