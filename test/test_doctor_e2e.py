"""End to end: the mock hardware with a hidden physics: block (a tilted arm's
self-weight), `tendon-arm record` through the real driver, the doctor on the bag,
the exported model in a real fk node, whose tip error against the mock's measured
tip drops as the diagnosis claims.  Slow (a recorded session over DDS): ~2 min."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import yaml
from stack_helpers import Inbox, publish_until, set_parameters

from tendon_arm_ros.diagnosis.doctor import Doctor
from tendon_arm_ros.model.arm_file import load_arm
from tendon_arm_ros.recordings import read_bag

pytestmark = pytest.mark.ros

CLI = [sys.executable, "-c", "import sys; from tendon_arm_ros.cli import main; sys.exit(main())"]
HIDDEN = {"gravity": {"vector": [2.5, 0.0, -9.47], "linear_density": [0.04, 0.03, 0.015]}}


def _fk_tips(ros, files, tensions):
    """Tip positions one real fk node publishes for each tension set, for each model
    file (switched with a parameter set, as an operator would)."""
    from geometry_msgs.msg import PoseStamped
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import JointState

    from tendon_arm_ros.nodes.fk_node import FkNode

    ros.add(FkNode(context=ros.context, parameter_overrides=[
        Parameter("model_file", value=str(files[0]))]))
    probe = ros.node("e2e_probe", namespace="/tendon_arm")
    pub = probe.create_publisher(JointState, "tendon_states", 10)
    inbox = Inbox(probe, PoseStamped, "tip_pose")
    names = load_arm().joint_names
    out = []
    for k, path in enumerate(files):
        if k:
            results = set_parameters(probe, "/tendon_arm/fk_node", {"model_file": str(path)})
            assert all(r.successful for r in results), results
        tips = []
        for t in tensions:
            msg = JointState(name=names, effort=[float(v) for v in t])
            msg.header.frame_id = "tendon_arm_base"
            msg.header.stamp = probe.get_clock().now().to_msg()
            inbox.clear()
            stamp = (msg.header.stamp.sec, msg.header.stamp.nanosec)

            def answer(stamp=stamp):  # the tip computed from this very message
                return [m for m in inbox.messages
                        if (m.header.stamp.sec, m.header.stamp.nanosec) == stamp]

            assert publish_until(pub, msg, lambda: bool(answer()), timeout=10)
            p = answer()[-1].pose.position
            tips.append([p.x, p.y, p.z])
        out.append(np.array(tips))
    return out


def test_gravity_found_on_the_mock_and_the_fk_node_gets_better(ros, tmp_path):
    nominal = load_arm().with_variant("consistent")  # the rod's coupling rule (docs/doctor.md)
    hidden_file = tmp_path / "hidden_physics.yaml"
    data = nominal.to_dict()
    data["physics"] = HIDDEN
    hidden_file.write_text(yaml.safe_dump(data))
    nominal_file = tmp_path / "nominal.yaml"
    nominal.save(nominal_file)
    bag = tmp_path / "session"
    log = tmp_path / "record.log"
    with log.open("w") as fh:
        proc = subprocess.run(
            [*CLI, "record", "--start-mock", "--physics", str(hidden_file), "--arm",
             str(nominal_file), "--out", str(bag), "--hold", "1.2", "--ramp", "0.3",
             "--steps", "1", "--sweep-angles", "3", "--combined", "4", "--cycles", "1",
             "--rate", "40", "--timeout", "40"],
            env=ros.env, stdout=fh, stderr=subprocess.STDOUT, timeout=400)
    assert proc.returncode == 0, log.read_text()[-3000:]
    rec = read_bag(bag)
    assert rec.n_samples > 100 and rec.tip_index() is not None
    # a streamed session has transients (ramps, settling): robust loss
    doc = Doctor(["gravity", "tip_load", "stiffness", "load_cell_bias"], loss="soft_l1",
                 max_effects=1).fit(rec, nominal)
    d = doc.diagnosis_
    assert "gravity" in (d.verdict if isinstance(d.verdict, list) else [d.verdict]), d.statement
    exported = doc.export(tmp_path / "fitted.yaml")
    # the fk node, before (nominal arm) and after (exported model)
    tip_k = rec.tip_index()
    settled = doc.recording_  # the samples the doctor used: settled holds
    # held-out samples (the fit never saw them), as the report's claim
    held = doc.test_rows_
    pick = held[np.linspace(0, held.size - 1, 16).astype(int)]
    measured = settled.markers[pick, tip_k]
    before, after = _fk_tips(ros, [nominal_file, exported], settled.tensions[pick])
    # medians: a streamed session keeps a few unsettled samples
    err_before = float(np.median(np.linalg.norm(before - measured, axis=1)))
    err_after = float(np.median(np.linalg.norm(after - measured, axis=1)))
    assert err_after < 0.5 * err_before, (err_before, err_after)
    # the drop the diagnosis claims for the tip marker on these very samples (its fitted
    # model and the nominal one), reproduced by the node within 20 %: the node runs the
    # exported file, so only a wrong export (or a wrong model in the node) moves it
    from tendon_arm_ros.model.factory import model_from_params

    stations = settled.marker_stations
    # the tensions as the fk node reads them: a slack tendon's load-cell noise just below
    # zero (kept as data by the bag reader) is a slack tendon, 0 N
    felt = np.maximum(settled.tensions[pick], 0.0)
    claimed = {"before": model_from_params(nominal).markers(felt, stations),
               "after": doc.predict(felt, stations)}
    claim = {k: float(np.median(np.linalg.norm(v[:, tip_k] - measured, axis=1)))
             for k, v in claimed.items()}
    print(f"report: held-out RMS {d.baseline['heldout_rms_m'] * 1e3:.2f} -> "
          f"{d.final_model['heldout_rms_m'] * 1e3:.2f} mm (every marker)")
    print(f"tip error (median of 16 held-out samples): fk node {err_before * 1e3:.2f} -> "
          f"{err_after * 1e3:.2f} mm; the diagnosis claims {claim['before'] * 1e3:.2f} -> "
          f"{claim['after'] * 1e3:.2f} mm")
    assert err_before == pytest.approx(claim["before"], rel=0.2)
    assert err_after == pytest.approx(claim["after"], rel=0.2)
    assert err_before / err_after == pytest.approx(claim["before"] / claim["after"], rel=0.2)
