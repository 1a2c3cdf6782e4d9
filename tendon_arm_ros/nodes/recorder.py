"""The rclpy half of ``tendon-arm record``: drive the schedule, record the topics.

:class:`RecorderNode` publishes the excitation schedule's tensions on
``tension_command`` (JointState, names + effort) at a fixed rate and writes every
``tendon_states``, ``measured_markers``, ``measured_tip`` and ``marker_stations``
message it receives into a rosbag2 MCAP bag, as the CDR bytes that arrived
(subscriptions are raw: nothing is decoded and re-encoded).  It also writes the
schedule's pose id on ``schedule_segment`` (std_msgs/Int32) whenever it changes,
so the reader can group samples by pose.  The schedule and the bag format live
in ``diagnosis/`` (pure); this module only moves messages.

:func:`record_session` is the whole command: optionally start
``mock_hardware_node`` and ``driver_node`` as subprocesses, wait for the driver's
states, run the schedule, and on the end, Ctrl-C (SIGINT), SIGTERM or an error
command the pretension, close the bag (so it is always readable) and stop the
subprocesses.  The bag is flushed to disk every second, so even a SIGKILL leaves a file
that ``read_bag`` salvages (everything up to the last flush).
"""

from __future__ import annotations

import json
import shutil
import signal
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import rclpy
from geometry_msgs.msg import PoseArray, PoseStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from .. import recordings as recs
from ..interfaces import (
    JOINT_NAMES,
    MARKER_STATIONS,
    MEASURED_MARKERS,
    MEASURED_TIP,
    MOCK_HARDWARE_NODE,
    NAMESPACE,
    RECORDER_NODE,
    TENDON_STATES,
    TENSION_COMMAND,
    absolute,
)
from ..recordings.excitation_schedule import Schedule
from . import messages as m
from .parameters import NodeParameter, declare, table

#: The recorder's parameters (``rate``'s default is the constructor's ``rate``).
PARAMETERS = table([
    NodeParameter("rate", 50.0, "tension_command publication rate in Hz (> 0)"),
    NodeParameter("drive", True,
                  "publish the schedule on tension_command (false: record only)"),
])


class RecorderNode(Node):
    """Publishes the schedule on ``tension_command`` and records the arm's topics."""

    def __init__(self, bag: recs.BagWriter, schedule: Schedule, *, rate: float = 50.0,
                 marker_stations: np.ndarray | None = None, namespace: str = NAMESPACE,
                 **kwargs) -> None:
        super().__init__(RECORDER_NODE, namespace=namespace, **kwargs)
        declare(self, [replace(PARAMETERS["rate"], default=float(rate)), PARAMETERS["drive"]])
        self.add_on_set_parameters_callback(self._validate)
        self.bag = bag
        self.schedule = schedule
        self._lock = threading.Lock()
        self._names = list(JOINT_NAMES)
        self._given_stations = marker_stations
        self.stations: np.ndarray | None = None
        self.started_at: float | None = None
        self.duration: float | None = None  # record-only sessions: stop after this many s
        self.done = False
        self.first_state = threading.Event()
        self._segment: int | None = None
        self._closed = False
        self._cmd_pub = self.create_publisher(JointState, TENSION_COMMAND, m.COMMAND_QOS)
        topics = {TENDON_STATES: (JointState, recs.MSG_JOINT_STATE),
                  MEASURED_MARKERS: (PoseArray, recs.MSG_POSE_ARRAY),
                  MEASURED_TIP: (PoseStamped, recs.MSG_POSE_STAMPED)}
        # reliable like the publishers, deep enough to catch up after a CPU stall
        for name, (cls, msgtype) in topics.items():
            self.create_subscription(cls, name, self._recorder(name, msgtype), m.RECORD_QOS,
                                     raw=True)
        # latched by the mock: a late recorder still gets them
        self.create_subscription(String, MARKER_STATIONS, self._on_stations, m.LATCHED_QOS,
                                 raw=True)
        self._timer = self.create_timer(1.0 / rate, self._on_timer)
        # Once a second everything recorded goes to disk: a SIGKILL loses at most that.
        self.create_timer(1.0, self._flush)

    # -- parameters ------------------------------------------------------------------------
    def _validate(self, params: list[Parameter]) -> SetParametersResult:
        for p in params:
            if p.name == "rate":
                if p.type_ not in (Parameter.Type.DOUBLE, Parameter.Type.INTEGER) or \
                        not float(p.value) > 0:
                    return SetParametersResult(successful=False,
                                               reason=f"rate must be a number > 0 Hz, got "
                                                      f"{p.value!r}")
                self._timer.timer_period_ns = int(1e9 / float(p.value))
            if p.name == "drive" and p.type_ != Parameter.Type.BOOL:
                return SetParametersResult(successful=False, reason="drive must be a bool")
        return SetParametersResult(successful=True)

    # -- recording -------------------------------------------------------------------------
    def _now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    def _write(self, topic: str, msgtype: str, data: bytes) -> None:
        with self._lock:
            if not self._closed:
                self.bag.write_raw(topic, msgtype, self._now_ns(), data)

    def _recorder(self, name: str, msgtype: str):
        topic = absolute(name, self.get_namespace())

        def callback(data: bytes) -> None:
            self._write(topic, msgtype, data)
            if name == TENDON_STATES:
                self.first_state.set()

        return callback

    def _on_stations(self, data: bytes) -> None:
        text = recs.typestore().deserialize_cdr(data, recs.MSG_STRING).data
        try:
            stations = recs.parse_stations_json(text, "marker_stations message")
        except recs.RecordingError as exc:
            self.get_logger().error(f"ignoring marker_stations: {exc}")
            return
        self.stations = stations
        self._write(absolute(MARKER_STATIONS, self.get_namespace()), recs.MSG_STRING, data)

    # -- driving ---------------------------------------------------------------------------
    def set_stations(self, stations: np.ndarray) -> None:
        """Record marker stations known from elsewhere (the caller or the mock's parameter)."""
        with self._lock:
            self.bag.write_stations(self._now_ns(), stations)
        self.stations = np.asarray(stations, dtype=float).reshape(-1, 2)

    def start(self) -> None:
        """Begin the schedule now (the stations given by the caller go in first)."""
        if self.stations is None and self._given_stations is not None:
            self.set_stations(self._given_stations)
        self.started_at = time.monotonic()

    def _publish(self, tensions: np.ndarray) -> None:
        if self.get_parameter("drive").value:
            self._cmd_pub.publish(m.joint_state_from_tensions(
                tensions, self._names, self.get_clock().now().to_msg()))

    def _on_timer(self) -> None:
        if self.started_at is None or self.done:
            return
        t = time.monotonic() - self.started_at
        if not self.get_parameter("drive").value:
            # Record only: someone else drives the arm; stop after ``duration`` if given.
            self.done = self.duration is not None and t >= self.duration
            return
        tensions, pose_ids = self.schedule.at(t)
        pose = int(pose_ids[0])
        if pose != self._segment:
            self._segment = pose
            with self._lock:
                if not self._closed:
                    self.bag.write_segment(self._now_ns(), pose)
        self._publish(tensions[0])
        if t >= self.schedule.duration:
            self.done = True

    def _flush(self) -> None:
        with self._lock:
            if not self._closed:
                self.bag.flush()

    def rest(self) -> None:
        """Command every tendon to the schedule's pretension (the safe pose)."""
        self._publish(np.full(9, float(self.schedule.metadata.get("pretension", "0"))))

    def close_bag(self) -> None:
        with self._lock:
            self._closed = True
            self.bag.close()


# --------------------------------------------------------------------------- stations

def query_mock_stations(node: Node, executor, mock_node: str, timeout: float = 5.0
                        ) -> np.ndarray | None:
    """The mock's ``marker_stations`` parameter (flat section/fraction pairs), or None."""
    from rclpy.parameter_client import AsyncParameterClient

    client = AsyncParameterClient(node, mock_node)
    deadline = time.monotonic() + timeout
    while not client.services_are_ready():
        if time.monotonic() > deadline:
            return None
        executor.spin_once(timeout_sec=0.05)
    future = client.get_parameters(["marker_stations"])
    while not future.done():
        if time.monotonic() > deadline:
            return None
        executor.spin_once(timeout_sec=0.05)
    values = future.result().values
    if not values or not values[0].double_array_value:
        return None
    flat = np.asarray(values[0].double_array_value, dtype=float)
    return flat.reshape(-1, 2) if flat.size % 2 == 0 else None


# --------------------------------------------------------------------------- session

def record_session(out: Path, schedule: Schedule, *, namespace: str = NAMESPACE,
                   start_mock: bool = False, physics_file: Path | None = None,
                   rate: float = 50.0, marker_stations: np.ndarray | None = None,
                   state_timeout: float = 20.0, drive: bool = True,
                   duration: float | None = None) -> int:
    """Run a recording session; returns the exit code (0 done, 130 interrupted).

    ``drive=False`` records without commanding anything (until ``duration`` s or Ctrl-C)."""
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    from .bringup import Stack, StackConfig

    stack = None
    bag = None
    node = None
    interrupted = False
    previous_term = signal.getsignal(signal.SIGTERM)
    previous_int = signal.getsignal(signal.SIGINT)
    stop = threading.Event()

    def on_signal(signum, frame):
        # Ctrl-C and SIGTERM end the session between two callbacks: an exception raised
        # inside a callback could cut a record of the bag in half (a corrupt chunk)
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    # rclpy's own SIGINT handler would shut the context down before we command the
    # pretension and close the bag; the flag above lets us do both.
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    executor = SingleThreadedExecutor()
    try:
        meta = dict(schedule.metadata)
        meta.update({"recorded_by": "tendon-arm record", "namespace": namespace,
                     "start_mock": str(start_mock),
                     "physics_file": str(physics_file) if physics_file else ""})
        if start_mock:
            # as in the demo: a 50 ms gap in the simulated device's stream on a shared
            # host is the scheduler, and a lost link keeps the motors off until enable
            overrides: dict[str, dict[str, object]] = {"driver_node": {"link_timeout": 0.15}}
            if physics_file is not None:
                if not Path(physics_file).is_file():
                    raise FileNotFoundError(f"--physics {physics_file}: no such file")
                overrides["mock_hardware_node"] = {"physics_file": str(Path(physics_file)
                                                                       .resolve())}
            stack = Stack(StackConfig(namespace=namespace,
                                      nodes=("mock_hardware_node", "driver_node"),
                                      overrides=overrides)).start()
        bag = recs.BagWriter(out, "mcap", metadata=meta, marker_stations=marker_stations)
        node = RecorderNode(bag, schedule, rate=rate, marker_stations=marker_stations,
                            namespace=namespace,
                            parameter_overrides=[Parameter("drive", value=drive)])
        node.duration = duration
        executor.add_node(node)
        log = node.get_logger()
        deadline = time.monotonic() + state_timeout
        while not node.first_state.is_set():
            if stop.is_set():
                raise KeyboardInterrupt  # here, between callbacks
            if time.monotonic() > deadline:
                raise TimeoutError(f"no {absolute(TENDON_STATES, namespace)} within "
                                   f"{state_timeout} s: is the driver running (or use "
                                   "--start-mock)?")
            if stack is not None and stack.exited():
                raise RuntimeError(f"the stack stopped early: exit codes {stack.exited()}")
            executor.spin_once(timeout_sec=0.05)
        if node.stations is None and marker_stations is None:
            # Nothing published marker_stations: ask the mock for its parameter.
            mock = absolute(MOCK_HARDWARE_NODE, namespace)
            found = query_mock_stations(node, executor, mock)
            if found is not None:
                log.info(f"marker stations from {mock}'s parameter: {found.tolist()}")
                node.set_stations(found)
        if drive:
            log.info(f"recording {len(schedule)} poses ({schedule.duration:.1f} s) into {out}")
        else:
            log.info(f"recording without driving into {out} "
                     + (f"for {duration} s" if duration else "until Ctrl-C"))
        node.start()
        last_report = time.monotonic()
        while not node.done and not stop.is_set():
            executor.spin_once(timeout_sec=0.05)
            if time.monotonic() - last_report > 10.0:
                last_report = time.monotonic()
                log.info(f"{time.monotonic() - node.started_at:.0f} s, {dict(bag.counts)}")
        interrupted = stop.is_set()
    except KeyboardInterrupt:
        interrupted = True
    except ExternalShutdownException:
        interrupted = True
    finally:
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # a second Ctrl-C must not cut cleanup
        try:
            if node is not None:
                if drive:
                    node.rest()
                if node.stations is None and bag is not None and \
                        bag.counts.get(absolute(MEASURED_MARKERS, namespace)):
                    print("tendon-arm record: warning: measured_markers recorded but no marker "
                          "stations were published; pass --stations when reading", file=sys.stderr)
                node.close_bag()
                executor.remove_node(node)
                node.destroy_node()
            elif bag is not None:
                bag.close()
            executor.shutdown()
            rclpy.try_shutdown()
            if stack is not None:
                stack.stop()
            if bag is not None and not any(bag.counts.values()) and sys.exc_info()[0]:
                shutil.rmtree(out, ignore_errors=True)  # failed before recording anything
        finally:
            signal.signal(signal.SIGINT, previous_int)
            signal.signal(signal.SIGTERM, previous_term)
    counts = dict(bag.counts) if bag is not None else {}
    print(f"{'interrupted; ' if interrupted else ''}wrote {out}: "
          + json.dumps(counts))
    return 130 if interrupted else 0
