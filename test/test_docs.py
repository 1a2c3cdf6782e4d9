"""The docs are reference: what the package is and does now.  Dates, commit hashes and
the runs that led somewhere belong in CHANGELOG.md; benchmark figures only in
docs/benchmarks.md, which ``tendon-arm bench --write-docs`` writes with its own date and
commit.  Every relative link of the README and the docs points at a file that exists."""

from __future__ import annotations

import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
# docs/doctor.md and docs/real_data.md are being rewritten as reference (issue 23); they
# join this list when they are
REFERENCE = ("README.md", "docs/design.md", "docs/model.md", "docs/protocol.md",
             "docs/hardware.md", "docs/ros.md", "docs/physics.md", "docs/recordings.md",
             "docs/closed_loop.md", "docs/testing.md")
HISTORY = [
    (re.compile(r"`(?=[0-9a-f]*[a-f])(?=[0-9a-f]*\d)[0-9a-f]{7,40}`"), "a commit hash"),
    (re.compile(r"\b20\d\d-\d\d-\d\d\b"), "a date"),
    (re.compile(r"\b(this|the|that|previous|earlier|last) stop\b|\bstop before\b", re.I),
     "a work session ('stop')"),
]
LINK = re.compile(r"\]\(([^)#\s]+)(#[^)]*)?\)")


def test_reference_docs_carry_no_history():
    found = []
    for name in REFERENCE:
        for k, line in enumerate((REPO / name).read_text().splitlines(), 1):
            found += [f"{name}:{k}: {what}: {line.strip()[:80]}" for pattern, what in HISTORY
                      if pattern.search(line)]
    assert not found, "\n".join(found)


def test_the_history_patterns_are_seen():
    text = "run at `446c7bc` on 2026-12-20, as the stop before had it"
    assert [what for pattern, what in HISTORY if pattern.search(text)] == \
        ["a commit hash", "a date", "a work session ('stop')"]
    assert not any(p.search("e-stop, stop bits, Ctrl-C stops all, CRC of `123456789`")
                   for p, _ in HISTORY)


def test_relative_links_point_at_files():
    missing = []
    for path in [REPO / "README.md", REPO / "CHANGELOG.md", *sorted((REPO / "docs").glob("*.md"))]:
        for target, _anchor in LINK.findall(path.read_text()):
            if re.match(r"[a-z]+://", target):
                continue
            if not (path.parent / target).exists():
                missing.append(f"{path.relative_to(REPO)} -> {target}")
    assert not missing, missing
