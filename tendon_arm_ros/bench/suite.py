"""The whole benchmark suite: its sections, running them, the table, and
``docs/benchmarks.md``.

Each section is a pure module ``bench/<section>.py`` and/or a ROS module
``bench/ros/<section>.py`` (nodes over DDS), each with ``run(quick) -> rows``.  Every
row is measured beside a baseline in the same run.  ``docs/benchmarks.md`` is written
from one full run (:func:`render_markdown`), its date and commit stated once, so the
docs quote no number that a run did not produce together with the others.
"""

from __future__ import annotations

import datetime as dt
import importlib
import os
import platform
import re
import subprocess
import sys
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

from .common import BenchRow

#: section -> its modules, run in this order (the pure half first)
SECTIONS: dict[str, tuple[str, ...]] = {
    "model": ("tendon_arm_ros.bench.model", "tendon_arm_ros.bench.tension_solve"),
    "hardware": ("tendon_arm_ros.bench.hardware", "tendon_arm_ros.bench.ros.hardware"),
    "physics": ("tendon_arm_ros.bench.physics",),
    "nodes": ("tendon_arm_ros.bench.ros.nodes",),
    "diagnosis": ("tendon_arm_ros.bench.diagnosis",),
    "prove": ("tendon_arm_ros.bench.prove",),
}
#: run only when asked for by name (two full prover runs)
OPT_IN = frozenset({"prove"})
DEFAULT_SECTIONS = tuple(s for s in SECTIONS if s not in OPT_IN)

DOCS_TITLE = "# Benchmarks"
_HEADER = ("section", "benchmark", "value", "unit", "baseline", "baseline value", "ratio",
           "target", "note")


def run_sections(names: Iterable[str], quick: bool = False,
                 log: Callable[[str], None] = lambda _text: None) -> list[BenchRow]:
    """The rows of the sections ``names``, in order.  A module that is not installed in
    this build (``ModuleNotFoundError`` for the module itself) is skipped and said so."""
    rows: list[BenchRow] = []
    for name in names:
        log(f"running {name} ...")
        for module_name in SECTIONS[name]:
            try:
                module = importlib.import_module(module_name)
            except ModuleNotFoundError as exc:
                if exc.name == module_name:
                    log(f"{module_name} of section {name!r} not available")
                    continue
                raise
            rows.extend(module.run(quick=quick))
    return rows


def fmt(v: float | None) -> str:
    """A figure to 4 significant digits (3 in scientific notation), ``-`` for none."""
    if v is None:
        return "-"
    a = abs(v)
    if a != 0 and (a < 1e-3 or a >= 1e6):
        return f"{v:.3g}"
    return f"{v:.4g}"


def _printed(v: float | None) -> float | None:
    return None if v is None else float(fmt(v))


def _ratio_text(row: BenchRow) -> str:
    """The ratio of the figures as printed, so a reader can check it from the table."""
    shown = BenchRow(row.section, row.name, _printed(row.value), row.unit,
                     row.baseline_name, _printed(row.baseline_value))
    return f"{shown.ratio:.3g}x" if shown.ratio is not None else "-"


def table_lines(rows: Sequence[BenchRow]) -> list[str]:
    """The rows as an aligned plain-text table (what ``tendon-arm bench`` prints)."""
    header = _HEADER[:-1]
    table = [header] + [(r.section, r.name, fmt(r.value), r.unit, r.baseline_name,
                         fmt(r.baseline_value), _ratio_text(r), r.target) for r in rows]
    widths = [max(len(str(row[i])) for row in table) for i in range(len(header))]
    lines = []
    for k, row in enumerate(table):
        lines.append("  ".join(str(c).ljust(w) for c, w in zip(row, widths, strict=True))
                     .rstrip())
        if k == 0:
            lines.append("  ".join("-" * w for w in widths))
    return lines


@dataclass(frozen=True)
class RunInfo:
    """When and where a full run was measured: stated once, above its table."""

    date: str          # YYYY-MM-DD
    commit: str        # the short hash of the checkout, "+ changes" when it had some
    machine: str       # cores, system, Python
    load: str          # the 1-minute load average at the start and the end
    sections: tuple[str, ...]


def run_info(sections: Sequence[str], commit: str, load_start: float,
             load_end: float) -> RunInfo:
    """The run's record; ``commit`` (:func:`checkout_commit`) is taken when it starts."""
    return RunInfo(date=dt.date.today().isoformat(), commit=commit,
                   machine=f"{os.cpu_count()} cores, {platform.system()} "
                           f"{platform.machine()}, Python {platform.python_version()}",
                   load=f"{load_start:.1f} -> {load_end:.1f}", sections=tuple(sections))


def checkout_commit(root: Path | None = None) -> str:
    """The short commit of the source checkout ("+ changes" when the package or its
    config differ from it), "unknown" outside one."""
    root = root or Path(__file__).resolve().parents[2]
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root,
                              capture_output=True, text=True, timeout=10, check=True)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no",
                                "--", "tendon_arm_ros", "config"],
                               cwd=root, capture_output=True, text=True, timeout=10,
                               check=True)
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return head.stdout.strip() + (" + changes" if dirty.stdout.strip() else "")


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def render_markdown(rows: Sequence[BenchRow], info: RunInfo) -> str:
    """``docs/benchmarks.md`` for one run."""
    lines = [
        DOCS_TITLE,
        "",
        "Written by `tendon-arm bench --write-docs` from one run of the sections "
        f"{', '.join(info.sections)}; rerun it rather than editing this file.",
        "Every figure is measured beside a baseline in the same run.  The ratio is how "
        "many times the figure beats its baseline (baseline / value for times, value / "
        "baseline for rates), from the figures as printed.  Wall-clock figures move by "
        "2x or more when other work shares the cores; the ratios much less.",
        "",
        f"Measured {info.date} at commit `{info.commit}` on {info.machine}; load average "
        f"{info.load}.",
        "",
        "| " + " | ".join(_HEADER) + " |",
        "|" + "---|" * len(_HEADER),
    ]
    for r in rows:
        cells = (r.section, r.name, fmt(r.value), r.unit, r.baseline_name or "-",
                 fmt(r.baseline_value), _ratio_text(r), r.target or "-", r.note or "-")
        lines.append("| " + " | ".join(_cell(c) for c in cells) + " |")
    return "\n".join(lines) + "\n"


_RUN_LINE = re.compile(r"^Measured (?P<date>\d{4}-\d\d-\d\d) at commit `(?P<commit>[^`]+)` "
                       r"on (?P<machine>.+); load average (?P<load>.+)\.$")
_SECTIONS_LINE = re.compile(r"from one run of the sections (?P<sections>[\w, ]+); rerun it")


def parse_markdown(text: str) -> tuple[list[BenchRow], RunInfo]:
    """The rows and run of a ``docs/benchmarks.md`` (the inverse of
    :func:`render_markdown`); ``ValueError`` when the file is not in that form."""
    lines = text.splitlines()
    runs = [m for m in map(_RUN_LINE.match, lines) if m]
    sections = _SECTIONS_LINE.search(text)
    if len(runs) != 1 or sections is None:
        raise ValueError("expected one 'Measured <date> at commit ...' line and the "
                         "sections of the run")
    cell = re.compile(r"(?<!\\)\|")
    rows = []
    for line in lines:
        if not line.startswith("| ") or line.startswith("| section |"):
            continue
        cells = [c.strip().replace("\\|", "|") for c in cell.split(line)[1:-1]]
        if len(cells) != len(_HEADER):
            raise ValueError(f"a table row with {len(cells)} cells: {line}")
        section, name, value, unit, base, base_value, _ratio, target, note = cells

        def number(s: str) -> float | None:
            return None if s == "-" else float(s)

        rows.append(BenchRow(section, name, number(value), unit,
                             "" if base == "-" else base, number(base_value),
                             "" if target == "-" else target, "" if note == "-" else note))
    m = runs[0]
    info = RunInfo(m["date"], m["commit"], m["machine"], m["load"],
                   tuple(s.strip() for s in sections["sections"].split(",")))
    return rows, info


def load_average() -> float:
    try:
        return os.getloadavg()[0]
    except OSError:
        return float("nan")


def write_docs(path: Path, rows: Sequence[BenchRow], info: RunInfo) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(render_markdown(rows, info))
    return path


def log_to_stderr(text: str) -> None:
    print(f"bench: {text}", file=sys.stderr, flush=True)
