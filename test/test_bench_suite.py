"""The benchmark suite's table and ``docs/benchmarks.md`` (``bench/suite.py``): one run,
its date and commit stated once, every ratio checkable from the figures printed."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from tendon_arm_ros.bench.common import BenchRow
from tendon_arm_ros.bench.suite import (
    DEFAULT_SECTIONS,
    SECTIONS,
    RunInfo,
    parse_markdown,
    render_markdown,
    table_lines,
)

REPO = Path(__file__).resolve().parents[1]
DOCS = REPO / "docs" / "benchmarks.md"

ROWS = [
    BenchRow("model", "FK, one configuration", 1.6912e-05, "s", "naive 4x4 transcription",
             1.0311e-04, "<= 20 us", "ratio = naive / ours"),
    BenchRow("nodes", "fk node throughput", 199.93, "msg/s", "JointStates in", 200.0,
             ">= 200 msg/s", "a | in a note"),
    BenchRow("diagnosis", "diagnose a recording (verdict gravity)", 3.2, "s"),
]
INFO = RunInfo("2030-01-02", "abc1234", "2 cores, Linux x86_64, Python 3.11.9", "1.0 -> 2.0",
               ("model", "nodes", "diagnosis"))


def test_the_markdown_reads_back_as_the_rows_and_the_run():
    text = render_markdown(ROWS, INFO)
    rows, info = parse_markdown(text)
    assert info == INFO
    assert [(r.section, r.name, r.unit, r.baseline_name, r.target, r.note) for r in rows] == \
        [(r.section, r.name, r.unit, r.baseline_name, r.target, r.note) for r in ROWS]
    for got, want in zip(rows, ROWS, strict=True):
        assert got.value == pytest.approx(want.value, rel=1e-3)
        assert (got.baseline_value is None) == (want.baseline_value is None)
    assert render_markdown(rows, info) == text  # the printed figures are the whole record
    assert text.count("2030-01-02") == 1 and text.count("abc1234") == 1


def test_a_ratio_is_the_ratio_of_the_figures_as_printed():
    text = render_markdown(ROWS, INFO)
    fk = next(line for line in text.splitlines() if "FK, one configuration" in line)
    assert "| 1.69e-05 |" in fk and "| 0.000103 |" in fk
    assert "| 6.09x |" in fk  # 0.000103 / 1.69e-05, not 1.0311e-04 / 1.6912e-05 = 6.10
    rates = next(line for line in text.splitlines() if "throughput" in line)
    assert "| 1x |" in rates
    assert any(line.split()[-1] == "-" for line in table_lines(ROWS)[2:] if "diagnose" in line)


def test_the_parser_refuses_a_file_that_is_not_one_run():
    text = render_markdown(ROWS, INFO)
    with pytest.raises(ValueError, match="one 'Measured"):
        parse_markdown(text.replace("Measured 2030-01-02", "Measured 2030-01-02 and 2030-01-03"))
    with pytest.raises(ValueError, match="cells"):
        parse_markdown(text + "| model | a row | 1 |\n")


def test_the_committed_benchmarks_are_one_full_run_of_the_suite():
    rows, info = parse_markdown(DOCS.read_text())
    assert render_markdown(rows, info) == DOCS.read_text(), \
        "docs/benchmarks.md was edited by hand: rerun tendon-arm bench --write-docs"
    assert set(DEFAULT_SECTIONS) <= set(info.sections) <= set(SECTIONS)
    assert {r.section for r in rows} == set(info.sections)


def test_write_docs_refuses_a_partial_or_quick_run(tmp_path):
    for extra in (["--quick"], ["--section", "model"]):
        out = subprocess.run([sys.executable, "-m", "tendon_arm_ros.cli", "bench",
                              "--write-docs", str(tmp_path / "b.md"), *extra],
                             capture_output=True, text=True, timeout=60)
        assert out.returncode == 2, out.stderr
        assert "--write-docs writes one full run" in out.stderr
        assert not (tmp_path / "b.md").exists()
