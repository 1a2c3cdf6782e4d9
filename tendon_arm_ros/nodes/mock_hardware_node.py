"""Mock hardware node: a simulated microcontroller on a pty, plus simulated motion capture.

The device side of the serial protocol runs in :class:`PtyMcuServer`'s threads; this
node publishes the pty path (parameter ``port_path`` and a log line), the markers and
the tip, and maps the ``fault_*`` parameters onto the simulator's faults.
"""

from __future__ import annotations

import sys

import numpy as np
from geometry_msgs.msg import Pose, PoseArray, PoseStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.time import Time
from std_msgs.msg import String
from std_srvs.srv import Trigger

from .. import sim
from ..hardware.defaults import MOCK_DEFAULTS
from ..interfaces import (
    FRAME_ID,
    MARKER_STATIONS,
    MEASURED_MARKERS,
    MEASURED_TIP,
    MOCK_CLEAR_FAULTS,
    MOCK_HARDWARE_NODE,
)
from ..model.arm_file import load_arm
from ..recordings import stations_json
from .messages import LATCHED_QOS, STATE_PUBLISHER_QOS
from .parameters import NodeParameter, declare, table
from .run import run_node

_D = MOCK_DEFAULTS  # the values: hardware/defaults.py (shared with the driver)
#: The mock's parameters; the read-only ones shape the simulated device at start-up,
#: the noise, the load-cell offsets and the fault_* ones change it while it runs.
PARAMETERS = table([
    NodeParameter("port_link", _D["port_link"],
                  "optional stable symlink to the pty (kept across unplug/replug)", read_only=True),
    NodeParameter("port_path", _D["port_path"],
                  "OUTPUT: the pty slave path a driver opens (read-only)"),
    NodeParameter("arm_file", _D["arm_file"],
                  "arm YAML of the simulated arm ('' = Table I)", read_only=True),
    NodeParameter("physics_file", _D["physics_file"],
                  "arm YAML with a physics: block -> shape from tendon_arm_ros.physics "
                  "('' = the paper's constant-curvature model)",
                  read_only=True),
    NodeParameter("state_rate", _D["state_rate"],
                  "STATE frames per second (the device's loop rate), Hz", read_only=True),
    NodeParameter("watchdog_ms", _D["watchdog_ms"],
                  "firmware watchdog: no COMMAND for this long -> duty 0", read_only=True),
    NodeParameter("shape_rate", _D["shape_rate"],
                  "quasi-static shape solves per second, Hz", read_only=True),
    NodeParameter("marker_rate", _D["marker_rate"],
                  "measured_markers / measured_tip publish rate, Hz", read_only=True),
    NodeParameter("marker_stations", _D["marker_stations"],
                  "flat list of (section 1..3, arc fraction in (0, 1]) pairs", read_only=True),
    NodeParameter("marker_noise", _D["marker_noise"],
                  "motion-capture noise, m (standard deviation)"),
    NodeParameter("load_cell_noise", _D["load_cell_noise"],
                  "load-cell noise, N (standard deviation)"),
    NodeParameter("counts_per_rev", _D["counts_per_rev"],
                  "encoder counts per spool revolution", read_only=True),
    NodeParameter("spool_radius", _D["spool_radius"], "spool radius, m", read_only=True),
    NodeParameter("tendon_stiffness", _D["tendon_stiffness"],
                  "spring stiffness of each tendon, N/m", read_only=True),
    NodeParameter("newtons_per_count", _D["newtons_per_count"],
                  "true load-cell gain per channel, N per raw count"),
    NodeParameter("load_cell_offset", _D["load_cell_offset"],
                  "true load-cell offset per channel, raw counts"),
    NodeParameter("realtime_priority", _D["realtime_priority"],
                  "SCHED_FIFO priority of the device loop (0 = normal scheduling)", read_only=True),
    NodeParameter("seed", _D["seed"], "random seed of the noise and fault draws", read_only=True),
    NodeParameter("fault_drop_fraction", _D["fault_drop_fraction"],
                  "fraction of frames dropped (STATE not sent, COMMAND ignored)"),
    NodeParameter("fault_corrupt_fraction", _D["fault_corrupt_fraction"],
                  "fraction of STATE frames with one byte flipped"),
    NodeParameter("fault_truncate_fraction", _D["fault_truncate_fraction"],
                  "fraction of STATE frames cut short (their tail lost on the wire)"),
    NodeParameter("fault_stall_motor", _D["fault_stall_motor"],
                  "1..9: block that motor's rotor; 0: none"),
    NodeParameter("fault_stuck_load_cell", _D["fault_stuck_load_cell"],
                  "1..9: that load cell repeats one reading; 0: none"),
    NodeParameter("fault_stuck_load_cell_newtons", _D["fault_stuck_load_cell_newtons"],
                  "the stuck reading, N (< 0: its last reading)"),
    NodeParameter("fault_unplugged", _D["fault_unplugged"],
                  "true: the port vanishes (pty closed); false: plugged back in"),
    NodeParameter("fault_load_cell_spike", _D["fault_load_cell_spike"],
                  "1..9: that load cell reads a spike of fault_load_cell_spike_newtons for "
                  "fault_load_cell_spike_samples samples (set it again for another); 0: none"),
    NodeParameter("fault_load_cell_spike_newtons", _D["fault_load_cell_spike_newtons"],
                  "the spike's reading, N"),
    NodeParameter("fault_load_cell_spike_samples", _D["fault_load_cell_spike_samples"],
                  "STATE samples a spike lasts (>= 1)"),
])


#: a device loop period above this (s) is reported as a stall of the host
DEVICE_STALL_S = 0.02


class MockHardwareNode(Node):
    def __init__(self, **kwargs) -> None:
        super().__init__(MOCK_HARDWARE_NODE, **kwargs)
        declare(self, PARAMETERS)
        self._ready = False
        self._own_set = False
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.device = self._build_device()
        self._ready = True
        self._apply_faults({n: self.get_parameter(n).value for n in PARAMETERS
                            if n.startswith("fault_")})
        self._publish_port_path()
        link = self.get_parameter("port_link").value
        self.get_logger().info(f"mock hardware serving the arm on {self.device.port_path}"
                               + (f" (link {link})" if link else ""))
        self._markers_pub = self.create_publisher(PoseArray, MEASURED_MARKERS, STATE_PUBLISHER_QOS)
        self._tip_pub = self.create_publisher(PoseStamped, MEASURED_TIP, STATE_PUBLISHER_QOS)
        # latched: a recorder that starts later still learns which arc station each marker is
        self._stations_pub = self.create_publisher(String, MARKER_STATIONS, LATCHED_QOS)
        self._stations_pub.publish(String(data=stations_json(
            np.asarray(self.get_parameter("marker_stations").value, dtype=float))))
        self.create_timer(1.0 / self.get_parameter("marker_rate").value, self._publish_markers)
        self.create_service(Trigger, MOCK_CLEAR_FAULTS, self._on_clear_faults)
        self._port_path = self.device.port_path
        self.create_timer(1.0, self._report_device_stalls)

    def _build_device(self) -> sim.McuProcess:
        g = lambda n: self.get_parameter(n).value  # noqa: E731
        arm_file = g("physics_file") or g("arm_file") or None
        arm = load_arm(arm_file)  # fails here, with the file's reason, before any process
        stations = np.asarray(g("marker_stations"), dtype=float)
        if stations.size == 0 or stations.size % 2:
            raise ValueError(f"marker_stations needs (section, fraction) pairs, got "
                             f"{stations.tolist()}")
        stations = stations.reshape(-1, 2)
        if np.any((stations[:, 0] < 1) | (stations[:, 0] > arm.n_sections)
                  | (stations[:, 1] <= 0) | (stations[:, 1] > 1)):
            raise ValueError(f"marker_stations: sections must be 1..{arm.n_sections} and "
                             f"fractions in (0, 1], got {stations.tolist()}")
        sensors = sim.SensorParams(
            counts_per_rev=g("counts_per_rev"),
            newtons_per_count=np.asarray(g("newtons_per_count"), dtype=float),
            load_cell_offset=np.asarray(g("load_cell_offset"), dtype=float),
            load_cell_noise=g("load_cell_noise"), marker_noise=g("marker_noise"))
        config = sim.MockConfig(
            arm_file=arm_file, physics=bool(g("physics_file")),
            marker_stations=tuple(map(tuple, stations.tolist())),
            plant=sim.PlantParams(spool_radius=g("spool_radius"),
                                      tendon_stiffness=g("tendon_stiffness")),
            sensors=sensors, state_rate_hz=g("state_rate"), watchdog_ms=g("watchdog_ms"),
            shape_rate=g("shape_rate"), telemetry_rate=max(g("marker_rate"), 50.0),
            port_link=g("port_link") or None, seed=g("seed"),
            realtime_priority=g("realtime_priority"))
        return sim.McuProcess(config)

    # ------------------------------------------------------------------ faults
    def _on_set_parameters(self, params) -> SetParametersResult:
        faults = {}
        for prm in params:
            v = prm.value
            if prm.name == "port_path":
                if not self._own_set:
                    return SetParametersResult(successful=False,
                                               reason="port_path is an output of this node")
                continue
            if prm.name in ("fault_drop_fraction", "fault_corrupt_fraction",
                            "fault_truncate_fraction") and not 0.0 <= v <= 1.0:
                return SetParametersResult(successful=False,
                                           reason=f"{prm.name} must be in [0, 1], got {v}")
            if prm.name == "fault_load_cell_spike_samples" and v < 1:
                return SetParametersResult(successful=False,
                                           reason=f"{prm.name} must be >= 1, got {v}")
            if prm.name in ("fault_stall_motor", "fault_stuck_load_cell",
                            "fault_load_cell_spike") and not 0 <= v <= 9:
                return SetParametersResult(successful=False,
                                           reason=f"{prm.name} must be 0 (none) or 1..9, "
                                                  f"got {v}")
            if prm.name in ("marker_noise", "load_cell_noise") and v < 0:
                return SetParametersResult(successful=False,
                                           reason=f"{prm.name} must be >= 0, got {v}")
            if prm.name.startswith("fault_"):
                faults[prm.name] = v
        if self._ready and faults:
            self._apply_faults(faults)
        if self._ready:
            sensors = {prm.name: prm.value for prm in params
                       if prm.name in ("marker_noise", "load_cell_noise")}
            if any(prm.name == "load_cell_offset" for prm in params):
                offset = next(prm.value for prm in params if prm.name == "load_cell_offset")
                if len(offset) != 9:
                    return SetParametersResult(successful=False,
                                               reason="load_cell_offset needs 9 values")
                sensors["load_cell_offset"] = np.asarray(offset, dtype=float)
            if sensors:
                self.device.set_sensors(**sensors)
        return SetParametersResult(successful=True)

    def _apply_faults(self, faults: dict) -> None:
        self.device.set_faults(**{n.removeprefix("fault_"): v for n, v in faults.items()})
        active = {k: v for k, v in faults.items() if v != PARAMETERS[k].default}
        if active:
            self.get_logger().warning(f"fault injection: {active}")

    def _on_clear_faults(self, request, response):
        cleared = [Parameter(n, value=spec.default) for n, spec in PARAMETERS.items()
                   if n.startswith("fault_")]
        self.set_parameters(cleared)
        response.success, response.message = True, "all injected faults cleared"
        return response

    # ------------------------------------------------------------------ publishing
    def _publish_port_path(self) -> None:
        self._own_set = True
        try:
            self.set_parameters([Parameter("port_path", value=self.device.port_path)])
        finally:
            self._own_set = False

    def _publish_markers(self) -> None:
        tel = self.device.latest
        if tel is None:
            return
        if tel.port_path and tel.port_path != self._port_path:  # replugged: a new pty
            self._port_path = tel.port_path
            self._publish_port_path()
            self.get_logger().info(f"replugged on {tel.port_path}")
        markers, tip, quat = tel.markers, tel.tip_position, tel.tip_quaternion
        # stamped with the acquisition time, as a motion-capture system stamps its frames:
        # the instant whose tensions the shape was solved for, not when it is published
        # (that is a shape solve and a publish period later: tens of ms of false lag)
        stamp = (Time(nanoseconds=int(tel.shape_time * 1e9)).to_msg() if tel.shape_time > 0
                 else self.get_clock().now().to_msg())
        arr = PoseArray()
        arr.header.frame_id, arr.header.stamp = FRAME_ID, stamp
        for m in markers:
            pose = Pose()
            pose.position.x, pose.position.y, pose.position.z = (float(v) for v in m)
            pose.orientation.w = 1.0
            arr.poses.append(pose)
        self._markers_pub.publish(arr)
        tip_msg = PoseStamped()
        tip_msg.header.frame_id, tip_msg.header.stamp = FRAME_ID, stamp
        tip_msg.pose.position.x, tip_msg.pose.position.y, tip_msg.pose.position.z = \
            (float(v) for v in tip)
        o = tip_msg.pose.orientation
        o.x, o.y, o.z, o.w = (float(v) for v in quat)
        self._tip_pub.publish(tip_msg)

    def _report_device_stalls(self) -> None:
        """Say when the host did not run the simulated MCU's loop: a driver that then
        reports a lost link ("no reply ... 0 bytes since") is right, the device was silent."""
        periods = self.device.take_tick_periods()
        stalls = periods[periods > DEVICE_STALL_S]
        if stalls.size:
            self.get_logger().warning(
                f"the simulated device's {1e3 / self.get_parameter('state_rate').value:g} ms "
                f"loop stalled {stalls.size} times in the last second (longest "
                f"{stalls.max() * 1e3:.0f} ms): the host did not schedule it; its serial "
                "stream paused meanwhile")

    def destroy_node(self) -> None:
        self.device.stop()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    sys.setswitchinterval(0.0005)  # the 1 kHz device thread must not wait 5 ms for the GIL
    # one thread: every callback is in the node's default (mutually exclusive) group, so a
    # second one only added rclpy's multi-threaded overhead (nodes/offload.py) and a
    # worker that can still be inside a timer callback when the context shuts down
    return run_node(MockHardwareNode, args, name="mock_hardware_node",
                    startup_errors=(ValueError, RuntimeError, OSError), startup_exit_code=2)


if __name__ == "__main__":
    sys.exit(main())
