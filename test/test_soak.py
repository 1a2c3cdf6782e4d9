"""``tendon-arm soak`` for a minute: every kind of user action and fault once at least,
and every invariant kept (apps/soak.py says which; the 30-minute table is in
docs/testing.md)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import next_domain_id

from tendon_arm_ros.apps.soak import FAULTS, KINDS

pytestmark = [pytest.mark.ros, pytest.mark.stack, pytest.mark.slow]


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
    # the processes were sampled, and each one's memory is in the table
    assert (out / "processes.csv").read_text().count("driver_node") >= 5
    assert {"driver_node", "fk_node", "ik_node"} <= set(report["memory"]), report["memory"]
    # the schedule was written out for a replay
    events = json.loads((out / "events.json").read_text())
    assert events["seed"] == 25
    assert len(events["events"]) == report["events"] + report["events_skipped"]


def test_the_recorder_is_judged_from_when_it_heard_each_driver() -> None:
    from tendon_arm_ros.apps.soak import DISCOVERY_LIMIT_S, recorder_coverage

    rate = 200.0
    soak = list(100.0 + np.arange(0, 40 * rate) / rate)       # 100 .. 140 s, two drivers
    respawn = 120.0
    # the recorder heard the first driver 0.6 s after the soak, the respawn 1.2 s after it
    bag = [t for t in soak if 100.6 <= t < respawn or t >= respawn + 1.2]
    seen, missing, late = recorder_coverage(bag, soak, 99.0, 141.0, [100.0, respawn])
    assert not missing and not late
    assert len(seen) == len([t for t in soak if t >= 100.6 and t < 136.0]) - int(1.2 * rate)
    # a sample lost in the middle of a driver's life is named
    lost = bag[:3000] + bag[3001:]
    _, missing, _ = recorder_coverage(lost, soak, 99.0, 141.0, [100.0, respawn])
    assert missing == [round(bag[3000], 6)]
    # a recorder that never hears a respawned driver has lost it
    never = [t for t in bag if t < respawn]
    _, _, late = recorder_coverage(never, soak, 99.0, 141.0, [100.0, respawn])
    assert late and late[0] > DISCOVERY_LIMIT_S
