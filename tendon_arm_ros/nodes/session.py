"""A client's session with the arm stack: bring it up, talk to it, record it, tear it down.

The applications (``tendon-arm demo``, ``tendon-arm loop``), the node benchmarks and
anything else that drives the stack from one Python process share this module instead
of each other's code:

* :class:`StackSession` starts the stack's processes (:class:`~.bringup.Stack`; or
  attaches to a stack started elsewhere), owns one rclpy context and one client node
  spun in a thread of its own, waits on deadlines that fail fast when a process of the
  stack dies, calls services (the driver's ``enable`` and ``reset_fault`` have methods
  of their own), sets other nodes' parameters, and tears everything down in order;
* :class:`StackMonitor` records what the stack publishes (the mock's measured tip, the
  fk node's tip, the driver's tensions and diagnostics, the ik node's plans), stamped;
* :func:`mock_stack_config` is the stack on the mock hardware as the main job runs it.

Typical use::

    with StackSession(mock_stack_config(), log_dir=Path("out/logs")) as session:
        monitor = StackMonitor(session)
        session.wait(monitor.stack_ready, 60.0, "the stack")
        session.enable_motors()
        ...

The client node (``session.node``) is an ordinary rclpy node: more subscriptions,
publishers or clients can be made on it at any time; their callbacks run on the
session's executor thread, one at a time, so they must not block.  Every wait in the
caller's thread goes through :meth:`StackSession.wait`, never a bare sleep.
"""

from __future__ import annotations

import os
import signal
import subprocess
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .. import interfaces as api
from .bringup import Stack, StackConfig
from .spun_node import SpunNode


class SessionError(RuntimeError):
    """A step of a session with the stack failed; the text says which and why."""


def child_env(domain_id: int | None = None,
              env: Mapping[str, str] | None = None) -> dict[str, str]:
    """The environment for the stack's processes: ``env`` (default: this process's) with
    ``ROS_DOMAIN_ID`` set when given and discovery kept on this machine unless set."""
    out = dict(os.environ if env is None else env)
    if domain_id is not None:
        out["ROS_DOMAIN_ID"] = str(domain_id)
    out.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    return out


def stop_process(proc: subprocess.Popen, timeout: float = 5.0) -> None:
    """SIGINT (as Ctrl-C ends a ROS program), then SIGKILL after ``timeout`` s: a child of
    a session never outlives it."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


@dataclass(frozen=True)
class MockSettings:
    """How the main job runs the mock hardware and the driver against it."""

    # The simulated device is a Python process on the host, not a microcontroller: its
    # 1 kHz loop stalls up to ~75 ms now and then on a shared host, which the driver's
    # 50 ms default would take for a lost link.  None = the driver's default.
    link_timeout: float | None = 0.15
    # The mock's motion capture (shapes, samples per second): stamped with its
    # acquisition time, so faster shapes only cost the device process CPU.
    shape_rate: float = 50.0
    marker_rate: float = 100.0


def mock_stack_config(namespace: str = api.NAMESPACE, *, arm_file: str = "",
                      physics_file: str | None = None,
                      mock: MockSettings = MockSettings(),
                      overrides: Mapping[str, Mapping[str, object]] | None = None,
                      nodes: tuple[str, ...] | None = None) -> StackConfig:
    """The stack on the mock hardware: mock, driver, fk and ik (or ``nodes``), every node
    reading ``arm_file`` (default Table I), the mock running ``physics_file``'s
    ``physics:`` block when given; ``overrides`` (node -> parameters) go on top."""
    params: dict[str, dict[str, object]] = {
        "mock_hardware_node": {"shape_rate": float(mock.shape_rate),
                               "marker_rate": float(mock.marker_rate)},
        "driver_node": {} if mock.link_timeout is None
        else {"link_timeout": float(mock.link_timeout)},
    }
    if physics_file:
        params["mock_hardware_node"]["physics_file"] = str(physics_file)
    for node, values in (overrides or {}).items():
        params.setdefault(node, {}).update(values)
    config = StackConfig(namespace=namespace, arm_file=arm_file, overrides=params)
    if nodes is not None:
        config.nodes = nodes
    return config


class StackSession:
    """The stack's processes (when ``config`` is given) and one client node in this
    process.  :meth:`start` brings both up, :meth:`close` tears down the client node
    (executor thread, executor, node, context, in that order) and then the processes;
    as a context manager it always does both.

    ``domain_id`` (default: ``env``'s ``ROS_DOMAIN_ID``, else rclpy's default) is used by
    the client and the processes alike.  ``config=None`` attaches to a stack started
    elsewhere in that domain.
    """

    def __init__(self, config: StackConfig | None = None, *,
                 env: Mapping[str, str] | None = None, domain_id: int | None = None,
                 log_dir: Path | None = None, node_name: str = "tendon_arm_session",
                 namespace: str | None = None) -> None:
        self.env = child_env(domain_id, env)
        value = self.env.get("ROS_DOMAIN_ID")
        self.domain_id = int(value) if value else None
        self.namespace = namespace or (config.namespace if config else api.NAMESPACE)
        self.stack = Stack(config, env=self.env, log_dir=log_dir) if config else None
        self.node_name = node_name
        self.node: Any = None
        self._spun: SpunNode | None = None
        self._clients: dict[tuple[Any, str], Any] = {}
        self._publishers: dict[tuple[Any, str], Any] = {}
        self._parameter_clients: dict[str, Any] = {}

    # -- bring-up and teardown -------------------------------------------------------

    def start(self) -> StackSession:
        """Start the stack's processes, then the client node and its executor thread."""
        try:
            if self.stack is not None:
                self.stack.start()
            # one thread runs every callback: when it has stopped, none is pending
            self._spun = SpunNode(self.node_name, namespace=self.namespace,
                                  domain_id=self.domain_id).start()
            self.node = self._spun.node
        except BaseException:
            self.close()
            raise
        return self

    def close(self) -> dict[str, int]:
        """Tear down the client node, then stop the stack's processes (SIGINT, SIGTERM,
        SIGKILL); their exit codes.  Safe to call twice."""
        if self._spun is not None:
            self._spun.close()
            self._spun = None
        self.node = None
        self._clients.clear()
        self._publishers.clear()
        self._parameter_clients.clear()
        return self.stack.stop() if self.stack is not None else {}

    def __enter__(self) -> StackSession:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- waiting -----------------------------------------------------------------------

    def now(self) -> float:
        """The client node's clock, s (the stamps of the stack's messages use it too)."""
        return self.node.get_clock().now().nanoseconds * 1e-9

    def check(self, what: str = "") -> None:
        """:class:`SessionError` if a process of the stack has stopped or the session's
        executor failed."""
        during = f"while waiting for {what}: " if what else ""
        if self.stack is not None and self.stack.exited():
            dead = ", ".join(f"{n} (exit {c})" for n, c in self.stack.exited().items())
            raise SessionError(f"{during}{dead} stopped")
        error = self._spun.error if self._spun is not None else None
        if error is not None:
            raise SessionError(f"{during}the session's executor stopped: "
                               f"{self._spin_error!r}") from self._spin_error

    def wait(self, predicate: Callable[[], object], timeout: float, what: str,
             period: float = 0.02) -> None:
        """Until ``predicate()`` is true; :class:`SessionError` after ``timeout`` s or as
        soon as a process of the stack stops."""
        deadline = time.monotonic() + timeout
        while not predicate():
            self.check(what)
            if time.monotonic() > deadline:
                raise SessionError(f"timed out after {timeout:.0f} s waiting for {what}")
            time.sleep(period)

    # -- talking to the stack ----------------------------------------------------------

    def client(self, srv_type: Any, name: str) -> Any:
        """The session's client of service ``name`` (relative to the namespace)."""
        key = (srv_type, name)
        if key not in self._clients:
            self._clients[key] = self.node.create_client(srv_type, name)
        return self._clients[key]

    def publisher(self, msg_type: Any, topic: str, qos: Any) -> Any:
        """The session's publisher on ``topic`` (made once, kept: DDS discovery is slow)."""
        key = (msg_type, topic)
        if key not in self._publishers:
            self._publishers[key] = self.node.create_publisher(msg_type, topic, qos)
        return self._publishers[key]

    def call(self, srv_type: Any, name: str, request: Any, timeout: float = 10.0) -> Any:
        """One call of service ``name``, waiting for the service and for the answer as an
        operator's client does; the response."""
        client = self.client(srv_type, name)
        self.wait(client.service_is_ready, timeout, f"the service {client.srv_name}")
        future = client.call_async(request)
        self.wait(future.done, timeout, f"the answer of {client.srv_name}")
        return future.result()

    def enable_motors(self, on: bool = True, timeout: float = 10.0) -> str:
        """The driver's ``enable`` service; its message.  :class:`SessionError` when the
        driver refuses (a latched fault or e-stop: :meth:`reset_fault` first)."""
        from std_srvs.srv import SetBool

        result = self.call(SetBool, api.ENABLE, SetBool.Request(data=on), timeout)
        if not result.success:
            raise SessionError(f"the driver refused enable ({on}): {result.message}")
        return result.message

    def reset_fault(self, timeout: float = 10.0) -> str:
        """The driver's ``reset_fault`` service; its message (also when nothing was
        latched)."""
        from std_srvs.srv import Trigger

        return self.call(Trigger, api.RESET_FAULT, Trigger.Request(), timeout).message

    def recover_driver(self, log: Callable[[str], None] = lambda _text: None) -> None:
        """reset_fault (a latched fault keeps the motors off) and enable the motors, as an
        operator does after a fault or a lost link."""
        log(f"{api.RESET_FAULT}: {self.reset_fault()}")
        log(f"{api.ENABLE}: {self.enable_motors(True)}")

    def set_parameters(self, node: str, values: Mapping[str, object],
                       timeout: float = 20.0) -> None:
        """Set parameters of another node (its full name) over its parameter services;
        :class:`SessionError` naming the first one it refuses, with its reason."""
        from rclpy.parameter import Parameter
        from rclpy.parameter_client import AsyncParameterClient

        if node not in self._parameter_clients:
            self._parameter_clients[node] = AsyncParameterClient(self.node, node)
        client = self._parameter_clients[node]
        self.wait(client.services_are_ready, timeout, f"the parameter services of {node}")
        future = client.set_parameters([Parameter(k, value=v) for k, v in values.items()])
        self.wait(future.done, timeout, f"set_parameters on {node}")
        for name, result in zip(values, future.result().results, strict=True):
            if not result.successful:
                raise SessionError(f"{node} refused {name}: {result.reason}")


#: a feedback's stamp is the last control tick's: the start it implies may read a tick
#: or a scheduling delay before the trajectory's stamp
START_SLACK_S = 0.02


class StackMonitor:
    """What the stack publishes, recorded by a session's node with the messages' stamps.

    Lists of ``(stamp s, value)`` under the names :meth:`between` takes: ``measured``
    (the mock's ``measured_tip``, m), ``fk_tips`` (the fk node's ``tip_pose``, m) and
    ``tensions`` (the driver's ``tendon_states`` efforts, N); the driver's latched faults
    and link-loss count from ``/diagnostics``; and the ik node's latched
    ``planned_trajectory``, ``planned_path`` and ``executed_trajectory`` messages, and
    from the driver's action feedback when it started each trajectory.  Safe
    to read from any thread.  It records until the session closes and keeps everything;
    a long run drops old samples with :meth:`forget_before`.
    """

    SOURCES = ("measured", "fk_tips", "tensions")

    def __init__(self, session: StackSession) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseStamped
        from nav_msgs.msg import Path as PathMsg
        from rclpy.qos import QoSProfile
        from sensor_msgs.msg import JointState
        from tendon_arm_interfaces.action import FollowTensionTrajectory
        from trajectory_msgs.msg import JointTrajectory

        from . import messages as m

        self.session = session
        self.m = m
        self._lock = threading.Lock()
        self._series: dict[str, list[tuple[float, np.ndarray]]] = {s: [] for s in self.SOURCES}
        self.states = 0               # tendon_states received (also unreadable ones)
        self.diagnostics_at = 0.0     # session clock at the last /diagnostics
        self.link_losses: int | None = None
        self.faults: list[str] = []   # latched driver faults, in the order they appeared
        self.plans: list[Any] = []
        self.paths: list[Any] = []
        self.sent: list[Any] = []
        # (feedback stamp, the trajectory's start on the driver's clock) from the
        # driver's action feedback: when it really started a trajectory
        self.starts: list[tuple[float, float]] = []
        n = session.node
        self._subscriptions = [  # kept: a subscription lives as long as its handle
            n.create_subscription(DiagnosticArray, api.DIAGNOSTICS, self._on_diagnostics,
                                  m.DIAGNOSTICS_QOS),
            n.create_subscription(PoseStamped, api.MEASURED_TIP,
                                  lambda msg: self._on_pose("measured", msg), m.STATE_QOS),
            n.create_subscription(PoseStamped, api.TIP_POSE,
                                  lambda msg: self._on_pose("fk_tips", msg), m.STATE_QOS),
            n.create_subscription(JointState, api.TENDON_STATES, self._on_state, m.STATE_QOS),
            n.create_subscription(JointTrajectory, api.PLANNED_TRAJECTORY,
                                  lambda msg: self._append(self.plans, msg), m.PLAN_QOS),
            n.create_subscription(PathMsg, api.PLANNED_PATH,
                                  lambda msg: self._append(self.paths, msg), m.PLAN_QOS),
            n.create_subscription(JointTrajectory, api.EXECUTED_TRAJECTORY,
                                  lambda msg: self._append(self.sent, msg), m.PLAN_QOS),
            # an action's feedback is a topic anyone may read; QoS as rclpy's server
            n.create_subscription(FollowTensionTrajectory.Impl.FeedbackMessage,
                                  f"{api.FOLLOW_TENSION_TRAJECTORY}/_action/feedback",
                                  self._on_feedback, QoSProfile(depth=10)),
        ]

    def _append(self, box: list, msg: Any) -> None:
        with self._lock:
            box.append(msg)

    def _on_pose(self, source: str, msg: Any) -> None:
        sample = (self.m.stamp_to_seconds(msg.header.stamp), self.m.position_of(msg))
        with self._lock:
            self._series[source].append(sample)

    def _on_state(self, msg: Any) -> None:
        try:  # by joint name; measured, so a slack tendon may read a little below 0 N
            effort = self.m.tensions_from_joint_state(msg, api.JOINT_NAMES,
                                                      negative_tolerance=1.0)
        except ValueError:
            effort = None
        with self._lock:
            self.states += 1
            if effort is not None:
                self._series["tensions"].append(
                    (self.m.stamp_to_seconds(msg.header.stamp), effort))

    def _on_feedback(self, msg: Any) -> None:
        fb = msg.feedback
        into = fb.desired.time_from_start.sec + fb.desired.time_from_start.nanosec * 1e-9
        if into <= 0.0:  # before its start: the feedback says nothing of when it is
            return
        stamp = self.m.stamp_to_seconds(fb.header.stamp)
        with self._lock:
            self.starts.append((stamp, stamp - into))

    def started_at(self, stamped: float, within: float = 0.5) -> float | None:
        """When the driver started the trajectory stamped ``stamped`` (s): the median
        start its action feedback reports over the first ``within`` s of feedback after
        ``stamped`` (None before any).  It equals the stamp when the trajectory came in
        time; a late one (past the driver's start window) started on receipt."""
        with self._lock:  # an earlier goal's feedback reports an earlier start
            rows = [(t, start) for t, start in self.starts
                    if t >= stamped and start >= stamped - START_SLACK_S]
        if not rows:
            return None
        first = rows[0][0]
        return float(np.median([start for t, start in rows if t <= first + within]))

    def _on_diagnostics(self, msg: Any) -> None:
        self.diagnostics_at = self.session.now()
        with self._lock:
            for status in msg.status:
                if status.message.startswith(("fault", "emergency")) and \
                        (not self.faults or self.faults[-1] != status.message):
                    self.faults.append(status.message)
                for kv in status.values:
                    if kv.key == "link_losses":
                        self.link_losses = int(kv.value)

    def stack_ready(self) -> bool:
        """The driver streams states and diagnostics and the mock measures the tip."""
        with self._lock:
            return self.states > 5 and len(self._series["measured"]) > 5 \
                and self.link_losses is not None

    def count(self, name: str) -> int:
        """How many of ``name`` (a source, ``plans``, ``paths``, ``sent`` or ``faults``)."""
        with self._lock:
            box = self._series.get(name)
            return len(box if box is not None else getattr(self, name))

    def latest(self, name: str) -> Any:
        """The last ``plans``, ``paths`` or ``sent`` message (None before the first)."""
        with self._lock:
            box = getattr(self, name)
            return box[-1] if box else None

    def faults_since(self, count: int) -> list[str]:
        """The faults after the first ``count`` (a :meth:`count` taken earlier)."""
        with self._lock:
            return list(self.faults[count:])

    def between(self, source: str, t0: float, t1: float) -> tuple[np.ndarray, np.ndarray]:
        """Stamps (K,) and values (K, n) of ``source`` stamped in [t0, t1]."""
        with self._lock:
            rows = [(t, v) for t, v in self._series[source] if t0 <= t <= t1]
        if not rows:
            width = len(api.JOINT_NAMES) if source == "tensions" else 3
            return np.zeros(0), np.zeros((0, width))
        return np.array([t for t, _ in rows]), np.array([v for _, v in rows])

    def peak_tension(self, t0: float, t1: float) -> tuple[float, str]:
        """The largest measured tension (N) stamped in [t0, t1] and its joint
        (NaN and "" when there is none)."""
        _t, rows = self.between("tensions", t0, t1)
        if not len(rows):
            return float("nan"), ""
        peaks = rows.max(axis=0)
        k = int(np.argmax(peaks))
        return float(peaks[k]), api.JOINT_NAMES[k]

    def forget_before(self, t: float) -> None:
        """Drop the samples stamped before ``t`` (s) and all but the last plan, path and
        executed trajectory: a long run's memory stays bounded."""
        with self._lock:
            for source, rows in self._series.items():
                self._series[source] = [(ts, v) for ts, v in rows if ts >= t]
            for box in (self.plans, self.paths, self.sent):
                del box[:-1]
            self.starts = [(ts, start) for ts, start in self.starts if ts >= t]
