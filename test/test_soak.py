"""``tendon-arm soak`` for a minute: every kind of user action and fault once at least,
and every invariant kept (apps/soak.py says which; the 30-minute table is in
docs/testing.md)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import next_domain_id

from tendon_arm_ros.apps.soak import FAULTS, KINDS

pytestmark = [pytest.mark.ros, pytest.mark.slow]


def test_a_minute_of_random_use_and_every_fault_keeps_every_invariant(tmp_path: Path):
    out = tmp_path / "soak"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(Path(__file__).resolve().parents[1]), os.environ.get("PYTHONPATH", "")]))
    code = ("import sys; from tendon_arm_ros.cli import main; sys.exit(main())")
    proc = subprocess.run(
        [sys.executable, "-c", code, "soak", "--duration", "60", "--seed", "25", "--gap",
         "0.3", "--out", str(out), "--domain-id", str(next_domain_id())],
        env=env, capture_output=True, text=True, timeout=600)
    report_md = (out / "report.md").read_text() if (out / "report.md").exists() else ""
    print(report_md)
    assert (out / "report.json").exists(), proc.stderr[-4000:]
    report = json.loads((out / "report.json").read_text())
    assert not report["violations"], (report_md, proc.stderr[-4000:])
    assert proc.returncode == 0, proc.stderr[-4000:]
    # every kind of event happened, every fault was reported and survived
    assert set(report["events_by_kind"]) == set(KINDS), report["events_by_kind"]
    for kind in FAULTS:
        f = report["faults"][kind]
        assert f["injected"] >= 1 and f["detected"] == f["injected"], (kind, f)
        assert f["recovered"] == f["injected"], (kind, f)
    # checked from the bag too: stop windows, nothing the soak saw missing
    recorder = report["recorder"]
    assert recorder["stop_windows_checked"] >= 5 and recorder["missing"] == 0, recorder
    assert recorder["tendon_states_seen_by_soak"] > 5000, recorder
    # the schedule was written out for a replay
    events = json.loads((out / "events.json").read_text())
    assert events["seed"] == 25
    assert len(events["events"]) == report["events"] + report["events_skipped"]
