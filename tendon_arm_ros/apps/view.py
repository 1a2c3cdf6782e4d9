"""``tendon-arm view``: the live 3D view, following the stack over DDS like any other node.

:class:`ViewFollower` is the rclpy side: one node (``tendon_arm_view``) subscribing what
the stack publishes (TF, the fk node's backbone and tip, the mock's motion capture, the ik
node's plans and status, the driver's tensions and ``/diagnostics``) and handing it to a
:class:`~tendon_arm_ros.apps.view_scene.ViewState`, which the page
(:class:`~tendon_arm_ros.apps.view_scene.ArmView`) draws.  :func:`serve` is the command;
:func:`view_beside` starts it as a child process beside a job (``demo --view``,
``loop --view``) and prints its address.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator

import numpy as np

from .. import interfaces as api
from .view_scene import ERROR, OK, STALE, WARN, ArmView, Transform, ViewState

#: The line the view prints once it serves (``view_beside`` waits for it).
READY = "tendon-arm view: serving the live view at "


def _level(status) -> int:
    level = status.level
    return level[0] if isinstance(level, (bytes, bytearray)) else int(level)


def driver_summary(statuses) -> tuple[int, str, int | None] | None:
    """(level, text, link losses) from the driver's /diagnostics statuses, or None when
    the array holds none of the driver's."""
    control = link = None
    for st in statuses:
        if st.name.endswith("driver: control"):
            control = st
        elif st.name.endswith("driver: link"):
            link = st
    if control is None and link is None:
        return None
    parts, level, losses = [], OK, None
    if control is not None:
        parts.append(control.message)
        level = max(level, _level(control))
    if link is not None:
        values = {kv.key: kv.value for kv in link.values}
        with contextlib.suppress(KeyError, ValueError):
            losses = int(values["link_losses"])
        if _level(link) != OK:
            parts.append(f"link {link.message}")
            level = max(level, _level(link))
    return level, "; ".join(parts), losses


class ViewFollower:
    """The view's node, spun in a thread of its own context (``domain_id`` or the
    environment's), feeding ``state``."""

    def __init__(self, state: ViewState, namespace: str = api.NAMESPACE,
                 domain_id: int | None = None) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseArray, PoseStamped
        from nav_msgs.msg import Path
        from sensor_msgs.msg import JointState
        from tendon_arm_interfaces.msg import PlanReport, PlanStatus
        from tf2_msgs.msg import TFMessage

        from ..nodes import messages as m
        from ..nodes.spun_node import SpunNode

        self.m = m
        self.state = state
        self._codes = {getattr(PlanStatus, n): n for n in dir(PlanStatus)
                       if n.isupper() and isinstance(getattr(PlanStatus, n), int)}
        # no rclpy signal handlers: the command (serve) ends on SIGINT/SIGTERM itself
        self._spun = SpunNode("tendon_arm_view", namespace=namespace, domain_id=domain_id,
                              signal_handlers=False)
        self.node = self._spun.node
        self.received: dict[str, int] = {}
        n = self.node
        subscriptions = [
            (TFMessage, api.TF, self._on_tf, m.TF_QOS),
            (TFMessage, api.TF_STATIC, self._on_tf, m.TF_STATIC_LISTENER_QOS),
            (Path, api.BACKBONE, self._on_backbone, m.STATE_QOS),
            (PoseStamped, api.TIP_POSE, self._on_tip, m.STATE_QOS),
            (PoseArray, api.MEASURED_MARKERS, self._on_markers, m.STATE_QOS),
            (PoseStamped, api.MEASURED_TIP, self._on_measured_tip, m.STATE_QOS),
            (Path, api.PLANNED_PATH, self._on_planned, m.PLAN_QOS),
            (Path, api.PATH_REQUEST, self._on_requested, m.COMMAND_QOS),
            (JointState, api.TENDON_STATES, self._on_states, m.STATE_QOS),
            (PlanReport, api.PLAN_STATUS, self._on_plan, m.PLAN_STATUS_QOS),
            (DiagnosticArray, api.DIAGNOSTICS, self._on_diagnostics, m.DIAGNOSTICS_QOS),
        ]
        for msg_type, topic, callback, qos in subscriptions:
            n.create_subscription(msg_type, topic, self._counted(topic, callback), qos)
        self._spun.start()

    def _counted(self, topic: str, callback: Callable) -> Callable:
        def on_message(msg) -> None:
            self.received[topic] = self.received.get(topic, 0) + 1
            try:
                callback(msg)
            except ValueError as exc:  # a message the view cannot place: say so, go on
                self.node.get_logger().warning(f"{topic}: {exc}", throttle_duration_sec=5.0)

        return on_message

    @staticmethod
    def _in_base(frame_id: str, what: str) -> None:
        if frame_id not in ("", api.FRAME_ID):
            raise ValueError(f"{what} is in frame {frame_id!r}, not {api.FRAME_ID!r}")

    def _on_tf(self, msg) -> None:
        self.state.set_transforms({
            child: Transform(parent, t, q)
            for child, (parent, t, q, _stamp) in self.m.transforms_of(msg).items()})

    def _path_points(self, msg, what: str) -> np.ndarray:
        self._in_base(msg.header.frame_id, what)
        return np.array([self.m.position_of(ps) for ps in msg.poses]).reshape(-1, 3)

    def _on_backbone(self, msg) -> None:
        self.state.set_backbone(self._path_points(msg, "backbone"))

    def _on_planned(self, msg) -> None:
        self.state.set_planned(self._path_points(msg, "planned_path"))

    def _on_requested(self, msg) -> None:
        self.state.set_requested(self._path_points(msg, "path_request"))

    def _on_tip(self, msg) -> None:
        self._in_base(msg.header.frame_id, "tip_pose")
        self.state.add_tip(self.m.position_of(msg))

    def _on_measured_tip(self, msg) -> None:
        self._in_base(msg.header.frame_id, "measured_tip")
        self.state.set_measured_tip(self.m.position_of(msg))

    def _on_markers(self, msg) -> None:
        self._in_base(msg.header.frame_id, "measured_markers")
        self.state.set_markers(np.array([self.m.position_of(p) for p in msg.poses]))

    def _on_states(self, msg) -> None:
        if len(msg.effort) == len(msg.name):
            self.state.set_tensions(list(msg.name), list(msg.effort))

    def _on_plan(self, msg) -> None:
        code = int(msg.status.code)
        name = self._codes.get(code, str(code))
        clipped = int(np.sum(np.asarray(msg.residuals) > 1e-3)) if len(msg.residuals) else 0
        text = f"{msg.request}: {name}"
        if len(msg.residuals):
            text += f", {len(msg.residuals)} waypoints"
            if clipped:
                text += f", {clipped} clipped"
        if msg.status.reason and code != 0:
            text += f" ({msg.status.reason})"
        self.state.set_plan(code, text)

    def _on_diagnostics(self, msg) -> None:
        summary = driver_summary(msg.status)
        if summary is not None:
            self.state.set_driver(*summary)

    def close(self) -> None:
        self._spun.close()


def serve(namespace: str = api.NAMESPACE, *, host: str = "127.0.0.1", port: int = 8080,
          tension_limit: float = 300.0, rate: float = 15.0, duration: float | None = None,
          domain_id: int | None = None, out: Callable[[str], None] = print) -> int:
    """Serve the view until SIGINT/SIGTERM (or ``duration`` seconds); exit code 0."""
    state = ViewState(tension_limit=tension_limit)
    view = ArmView(state, host=host, port=port, rate=rate)
    follower = None
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set())
                for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        follower = ViewFollower(state, namespace, domain_id)
        out(f"{READY}{view.url} (following {namespace}; Ctrl-C to stop)")
        deadline = None if duration is None else time.monotonic() + duration
        while not stop.wait(0.2):
            if deadline is not None and time.monotonic() > deadline:
                break
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        if follower is not None:
            follower.close()
        view.close()
    return 0


@contextlib.contextmanager
def view_beside(namespace: str = api.NAMESPACE, *, port: int = 8080,
                env: dict[str, str] | None = None, log: Callable[[str], None] = print,
                startup_timeout: float = 60.0, tension_limit: float | None = None,
                rate: float | None = None) -> Iterator[str]:
    """``tendon-arm view`` as a child process for the duration of the block; yields its
    address (printed with ``log``).  The child gets SIGTERM if this process dies."""
    from ..nodes.bringup import _die_with_parent

    cmd = [sys.executable, "-c",
           "import sys; from tendon_arm_ros.cli import main; sys.exit(main())", "view",
           "--namespace", namespace, "--port", str(port)]
    if tension_limit is not None:
        cmd += ["--tension-limit", f"{tension_limit:g}"]
    if rate is not None:
        cmd += ["--rate", f"{rate:g}"]
    child_env = dict(os.environ if env is None else env)
    child_env.setdefault("PYTHONUNBUFFERED", "1")
    proc = subprocess.Popen(cmd, env=child_env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True,
                            preexec_fn=_die_with_parent)
    found: list[str] = []
    ready = threading.Event()

    def drain() -> None:  # the address, then the child's log lines, prefixed
        for line in proc.stdout:
            if not found and line.startswith(READY):
                found.append(line[len(READY):].split()[0])
                ready.set()
            elif line.strip() and "Server stopped" not in line:
                log(f"view: {line.rstrip()}")
        ready.set()

    reader = threading.Thread(target=drain, name="view log", daemon=True)
    reader.start()
    try:
        if not ready.wait(startup_timeout) or not found:
            raise RuntimeError(f"tendon-arm view did not start within {startup_timeout:g} s"
                               + (f" (exit {proc.poll()})" if proc.poll() is not None else ""))
        log(f"live view: open {found[0]} in a browser")
        yield found[0]
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=10.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        reader.join(timeout=2.0)


__all__ = ["ERROR", "OK", "READY", "STALE", "WARN", "ViewFollower", "driver_summary",
           "serve", "view_beside"]
