"""Lifecycle driver node: nine-motor tension control over the serial link.

configure = open the port and handshake; activate = enable the motors; ``autostart``
does both.  The control loop is :class:`tendon_arm_ros.hardware.driver.DriverCore`'s
own thread; this node only translates messages, parameters and services.
"""

from __future__ import annotations

import functools
import math
import os
import sys
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import SetParametersResult
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.lifecycle import LifecycleState, TransitionCallbackReturn
from rclpy.lifecycle import Node as LifecycleNode
from sensor_msgs.msg import JointState
from std_srvs.srv import SetBool, Trigger
from tendon_arm_interfaces.action import FollowTensionTrajectory
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from ..hardware import driver as core
from ..hardware.controller import ControllerConfig, take_up_compliance
from ..hardware.defaults import DRIVER_DEFAULTS
from ..hardware.realtime import make_thread_realtime
from ..hardware.sensor_calibration import Calibration, SensorCalibrationError
from ..interfaces import (
    DIAGNOSTICS,
    DRIVER_NODE,
    ENABLE,
    ESTOP,
    FOLLOW_TENSION_TRAJECTORY,
    FRAME_ID,
    RESET_FAULT,
    TARE,
    TENDON_STATES,
    TENSION_COMMAND,
    TENSION_TRAJECTORY,
)
from ..model import kinematics as kin
from ..model.arm_file import load_arm
from ..model.params import ArmParamsError
from .messages import COMMAND_QOS, DIAGNOSTICS_QOS, STATE_PUBLISHER_QOS, SerializedJointState
from .offload import PeriodicThread
from .parameters import NodeParameter, declare, table, values
from .run import run_node

_D = DRIVER_DEFAULTS  # the values: hardware/defaults.py (shared with the mock)
#: Parameters that take effect while the driver runs; every other one is read at
#: configure and refused while the driver is configured (cleanup first).
LIVE_PARAMETERS = frozenset({
    "enable_on_activate", "state_publish_rate", "diagnostics_rate", "command_timeout",
    "trajectory_max_start_delay", "link_timeout", "handshake_timeout",
    "reconnect_backoff_min", "reconnect_backoff_max", "stall_timeout",
    "stuck_load_cell_samples"})
#: The driver's parameters; ranges are inclusive (per element for the per-channel lists).
PARAMETERS = table([
    NodeParameter("port", _D["port"],
                  "serial port: device path, pty path or any pyserial URL (loop://, socket://); "
                  "read at configure"),
    NodeParameter("baudrate", _D["baudrate"], "UART baud rate (ignored by ptys and USB CDC)",
                  range=(1200, 20_000_000)),
    NodeParameter("autostart", _D["autostart"], "configure and activate at start-up",
                  read_only=True),
    NodeParameter("enable_on_activate", _D["enable_on_activate"],
                  "activate enables the motors (false: they stay off until the enable "
                  "service; bringup respawns a driver so)"),
    NodeParameter("arm_file", _D["arm_file"],
                  "arm YAML for the take-up compliance of the tension loop ('' = Table I); "
                  "read at configure"),
    NodeParameter("state_publish_rate", _D["state_publish_rate"],
                  "tendon_states publish rate, Hz", range=(1.0, 1000.0)),
    NodeParameter("diagnostics_rate", _D["diagnostics_rate"], "/diagnostics publish rate, Hz",
                  range=(0.1, 100.0)),
    NodeParameter("command_timeout", _D["command_timeout"],
                  "a streamed tension_command older than this (s) holds the safe pretension "
                  "(trajectories hold their last point instead)", range=(0.01, 3600.0)),
    NodeParameter("trajectory_max_start_delay", _D["trajectory_max_start_delay"],
                  "a tension_trajectory stamped to start more than this (s) ahead of the "
                  "node's clock is rejected", range=(0.0, 60.0)),
    NodeParameter("link_timeout", _D["link_timeout"],
                  "no valid frame for this long (s) -> motors off, link ERROR",
                  range=(0.005, 5.0)),
    NodeParameter("handshake_timeout", _D["handshake_timeout"],
                  "time to wait for the device's INFO reply, s", range=(0.01, 30.0)),
    NodeParameter("reconnect_backoff_min", _D["reconnect_backoff_min"],
                  "first reconnect delay, s (doubles up to the max)", range=(0.001, 60.0)),
    NodeParameter("reconnect_backoff_max", _D["reconnect_backoff_max"],
                  "longest reconnect delay, s (>= reconnect_backoff_min)",
                  range=(0.001, 600.0)),
    NodeParameter("tension_min", _D["tension_min"],
                  "pretension floor held while enabled, N (commands below are raised; below "
                  "tension_max)", range=(0.0, 1000.0)),
    NodeParameter("tension_max", _D["tension_max"],
                  "largest tension ever commanded, N (0 = the arm file's limit; below "
                  "abort_tension)", range=(0.0, 10000.0)),
    NodeParameter("abort_tension", _D["abort_tension"],
                  "measured tension above this -> motors off, fault latched, N (above "
                  "tension_max)", range=(1.0, 20000.0)),
    NodeParameter("tension_time_constant", _D["tension_time_constant"],
                  "time constant of the outer tension loop, s", range=(0.001, 10.0)),
    NodeParameter("tension_rate_limit", _D["tension_rate_limit"],
                  "slew limit of the tension setpoint, N/s", range=(0.1, 1.0e5)),
    NodeParameter("position_rate_limit", _D["position_rate_limit"],
                  "speed limit of the position reference, m/s", range=(1.0e-4, 10.0)),
    NodeParameter("max_following_error", _D["max_following_error"],
                  "clamp of the position reference around the encoder, m",
                  range=(1.0e-5, 1.0)),
    NodeParameter("stall_timeout", _D["stall_timeout"],
                  "full duty without encoder motion for this long -> stall fault, s",
                  range=(0.01, 60.0)),
    NodeParameter("stuck_load_cell_samples", _D["stuck_load_cell_samples"],
                  "identical raw load-cell readings in a row -> fault (0 = off)",
                  range=(0, 1_000_000)),
    NodeParameter("realtime_priority", _D["realtime_priority"],
                  "SCHED_FIFO priority of the control thread (0 = normal scheduling)",
                  range=(0, 99)),
    NodeParameter("kp", _D["kp"], "PD proportional gain per channel, duty per count",
                  range=(1.0e-9, 1.0)),
    NodeParameter("kd", _D["kd"], "PD derivative gain per channel, duty per count/s",
                  range=(0.0, 1.0)),
    NodeParameter("metres_per_count", _D["metres_per_count"],
                  "tendon take-up per encoder count per channel, m", range=(1.0e-9, 1.0e-2)),
    NodeParameter("newtons_per_count", _D["newtons_per_count"],
                  "load-cell gain per channel, N per raw count", range=(1.0e-9, 10.0)),
    NodeParameter("load_cell_offset", _D["load_cell_offset"],
                  "load-cell offset per channel, raw counts (tare adds to it)",
                  range=(-2.0 ** 31, 2.0 ** 31)),
    NodeParameter("tendon_stiffness", _D["tendon_stiffness"],
                  "tendon spring stiffness per channel, N/m (tension loop model)",
                  range=(1.0, 1.0e9)),
])


#: Seconds a finished follow_tension_trajectory goal's result waits for its client.
RESULT_TIMEOUT_S = 60


class DriverNode(LifecycleNode):
    def __init__(self, **kwargs) -> None:
        super().__init__(DRIVER_NODE, **kwargs)
        declare(self, PARAMETERS)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.core: core.DriverCore | None = None
        self._cb = ReentrantCallbackGroup()
        self._timer_cb = MutuallyExclusiveCallbackGroup()
        self._state_pub = self.create_lifecycle_publisher(JointState, TENDON_STATES,
                                                          STATE_PUBLISHER_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS, DIAGNOSTICS_QOS)
        self.create_subscription(JointState, TENSION_COMMAND, self._on_command, COMMAND_QOS,
                                 callback_group=self._cb)
        self.create_subscription(JointTrajectory, TENSION_TRAJECTORY, self._on_trajectory,
                                 COMMAND_QOS, callback_group=self._cb)
        self.create_service(SetBool, ENABLE, self._on_enable, callback_group=self._cb)
        self.create_service(Trigger, ESTOP, self._on_estop, callback_group=self._cb)
        self.create_service(Trigger, RESET_FAULT, self._on_reset_fault,
                            callback_group=self._cb)
        self.create_service(Trigger, TARE, self._on_tare, callback_group=self._cb)
        self._follow = ActionServer(
            self, FollowTensionTrajectory, FOLLOW_TENSION_TRAJECTORY, self._execute_goal,
            goal_callback=lambda _goal: GoalResponse.ACCEPT,  # refusals come with a reason
            cancel_callback=lambda _goal: CancelResponse.ACCEPT, callback_group=self._cb,
            # a finished goal (with its trajectory) is kept this long for its client to
            # fetch the result; rclpy's 900 s grows a busy driver's memory for 15 minutes
            result_timeout=RESULT_TIMEOUT_S)
        self._state_timer = None
        self._diag_timer = self.create_timer(
            1.0 / self.get_parameter("diagnostics_rate").value, self._publish_diagnostics,
            callback_group=self._timer_cb)
        self._last_published_sample = -1
        # tendon_states kept serialised and refilled in place (messages.py)
        self._state_msg = SerializedJointState(core.JOINT_NAMES, FRAME_ID)
        self._active = False
        if (self.get_parameter("autostart").value
                and self.trigger_configure() == TransitionCallbackReturn.SUCCESS):
            self.trigger_activate()

    # ------------------------------------------------------------------ parameters
    def _on_set_parameters(self, params) -> SetParametersResult:
        changes = {prm.name: _plain(prm.value) for prm in params if prm.name in PARAMETERS}
        reason = ""
        for name, value in changes.items():
            reason = reason or PARAMETERS[name].violation(value) or _check_parameter(name, value)
        fixed = sorted(set(changes) - LIVE_PARAMETERS)
        if not reason and fixed and self.core is not None:
            reason = (f"{', '.join(fixed)}: read at configure, and the driver is configured: "
                      "deactivate and cleanup it (lifecycle), set, then configure again")
        if not reason:
            reason = cross_check(values(self, PARAMETERS, changes))
        if reason:
            self.get_logger().warning(f"parameter change rejected: {reason}")
            return SetParametersResult(successful=False, reason=reason)
        self._apply_live(changes)
        return SetParametersResult(successful=True)

    def _apply_live(self, changes: dict[str, object]) -> None:
        """Run-time parameters take effect at once (the others at the next configure)."""
        if "diagnostics_rate" in changes:
            self._diag_timer.timer_period_ns = int(1e9 / changes["diagnostics_rate"])
        if "state_publish_rate" in changes and self._state_timer is not None:
            self._state_timer.period_s = 1.0 / changes["state_publish_rate"]
        if self.core is None:
            return
        config = self.core.config  # read by the control thread on every use
        for name, field_name in (("command_timeout", "command_timeout"),
                                 ("trajectory_max_start_delay", "max_start_delay"),
                                 ("link_timeout", "link_timeout"),
                                 ("handshake_timeout", "handshake_timeout"),
                                 ("reconnect_backoff_min", "reconnect_min"),
                                 ("reconnect_backoff_max", "reconnect_max"),
                                 ("stall_timeout", "stall_timeout"),
                                 ("stuck_load_cell_samples", "stuck_load_cell_samples")):
            if name in changes:
                setattr(config, field_name, changes[name])

    def _param(self, name: str):
        return self.get_parameter(name).value

    def _build_core(self) -> core.DriverCore:
        arm = load_arm(self._param("arm_file") or None)
        tension_max = self._param("tension_max") or arm.limits.tension_max
        calibration = Calibration.from_values(self._param("metres_per_count"),
                                              self._param("newtons_per_count"),
                                              self._param("load_cell_offset"))
        controller = ControllerConfig.from_values(
            kp=self._param("kp"), kd=self._param("kd"),
            metres_per_count=self._param("metres_per_count"),
            tension_min=self._param("tension_min"), tension_max=tension_max,
            abort_tension=self._param("abort_tension"),
            tension_time_constant=self._param("tension_time_constant"),
            tension_rate_limit=self._param("tension_rate_limit"),
            position_rate_limit=self._param("position_rate_limit"),
            max_following_error=self._param("max_following_error"))
        config = core.DriverConfig(
            port=self._param("port"), calibration=calibration, controller=controller,
            baudrate=self._param("baudrate"), link_timeout=self._param("link_timeout"),
            command_timeout=self._param("command_timeout"),
            handshake_timeout=self._param("handshake_timeout"),
            reconnect_min=self._param("reconnect_backoff_min"),
            reconnect_max=self._param("reconnect_backoff_max"),
            stall_timeout=self._param("stall_timeout"),
            stuck_load_cell_samples=self._param("stuck_load_cell_samples"),
            realtime_priority=self._param("realtime_priority"),
            max_start_delay=self._param("trajectory_max_start_delay"),
            # TENDON_ARM_KERNEL=python: the pure-Python tick (the compiled one's reference)
            compiled=False if os.environ.get("TENDON_ARM_KERNEL") == "python" else None)
        stiffness = np.asarray(self._param("tendon_stiffness"), dtype=float)

        def compliance(t: np.ndarray) -> np.ndarray:
            return take_up_compliance(lambda tt: kin.tendon_lengths(arm, tt), t, stiffness)

        return core.DriverCore(config, compliance, self._log, clock=self._clock_seconds)

    def _clock_seconds(self) -> float:
        """The node's clock (ROS time: simulated with use_sim_time), in seconds.  Without
        simulated time ROS time is the system clock, read as such (the control thread
        reads it every tick: rclpy's ``now()`` builds a Time object each call)."""
        clock = self.get_clock()
        if clock.ros_time_is_active:
            return clock.now().nanoseconds * 1e-9
        return time.time()

    def _log(self, level: str, message: str) -> None:
        # rclpy ties a severity to each call site: one call per level
        if level == "error":
            self.get_logger().error(message)
        elif level == "warn":
            self.get_logger().warning(message)
        else:
            self.get_logger().info(message)

    # ------------------------------------------------------------------ lifecycle
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        if not self._param("port"):
            self.get_logger().error("configure failed: parameter 'port' is empty (give a "
                                    "device path, the mock's port_path, or a pyserial URL)")
            return TransitionCallbackReturn.FAILURE
        try:
            self.core = self._build_core()
            info = self.core.open()
        except (core.LinkError, SensorCalibrationError, ArmParamsError, ValueError,
                OSError) as exc:
            self.get_logger().error(f"configure failed: {exc}")
            self.core = None
            return TransitionCallbackReturn.FAILURE
        self.core.start()
        self.get_logger().info(
            f"connected to {self._param('port')}: firmware "
            f"{'.'.join(map(str, info.firmware_version))}, {info.channels} channels, "
            f"{info.state_rate_hz} Hz state stream, watchdog {info.watchdog_ms} ms")
        # a plain thread, not an executor timer: see nodes/offload.py
        self._state_timer = PeriodicThread(
            1.0 / self._param("state_publish_rate"), self._publish_state,
            name="tendon_states", on_error=lambda exc: self.get_logger().error(
                f"publishing tendon_states failed: {exc}", throttle_duration_sec=5.0))
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        if self._param("enable_on_activate"):
            ok, message = self.core.set_enabled(True)
            if not ok:
                self.get_logger().error(f"activate failed: {message}")
                return TransitionCallbackReturn.FAILURE
        else:
            why = self.core.cannot_enable()
            if why:
                self.get_logger().error(f"activate failed: {why}")
                return TransitionCallbackReturn.FAILURE
            message = "motors off until enable (enable_on_activate false)"
        self._active = True
        self.get_logger().info(f"active: {message}")
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._active = False
        if self.core is not None:
            self.core.set_enabled(False)
        return super().on_deactivate(state)

    def _teardown(self) -> None:
        if self._state_timer is not None:
            self._state_timer.stop()
            self._state_timer = None
        if self.core is not None:
            self.core.stop()
            self.core = None
        self._active = False

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._teardown()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._teardown()
        return TransitionCallbackReturn.SUCCESS

    def destroy_node(self) -> None:
        self._teardown()
        super().destroy_node()

    # ------------------------------------------------------------------ commands
    def _tension_max(self) -> np.ndarray:
        return self.core.config.controller.tension_max

    def _reject(self, reason: str) -> None:
        self.core.reject(reason)
        self.get_logger().warning(f"command rejected, previous setpoint holds: {reason}")

    def _on_command(self, msg: JointState) -> None:
        if self.core is None:
            self.get_logger().warning("tension_command ignored: driver not configured")
            return
        try:
            self.core.submit_command(list(msg.name), list(msg.effort),
                                     _stamp_seconds(msg.header.stamp))
        except core.CommandError as exc:
            self._reject(str(exc))

    def _on_trajectory(self, msg: JointTrajectory) -> None:
        if self.core is None:
            self.get_logger().warning("tension_trajectory ignored: driver not configured")
            return
        try:
            self._submit(msg)
        except core.CommandError as exc:
            self._reject(str(exc))

    def _submit(self, msg: JointTrajectory) -> core.TrajectoryCommand:
        """Hand ``msg`` to the loop (it replaces the running command); CommandError if
        the driver cannot or will not run it, with the reason."""
        if not self._active:
            raise core.CommandError("tension_trajectory refused: driver is not active "
                                    "(configure and activate it)")
        stamp = _stamp_seconds(msg.header.stamp)
        command, warning = self.core.submit_trajectory(
            list(msg.joint_names),
            [pt.time_from_start.sec + pt.time_from_start.nanosec * 1e-9 for pt in msg.points],
            [list(pt.effort) for pt in msg.points], stamp, stamp)
        if warning:
            self.get_logger().warning(f"tension_trajectory: {warning}")
        self.get_logger().info(
            f"tension_trajectory accepted: {len(msg.points)} points, last at "
            f"{command.times[-1]:.2f} s, starting in {command.start - self._clock_seconds():.2f} s")
        return command

    # ------------------------------------------------------------------ action
    def _refusal_code(self, reason: str) -> int:
        """The result code for a trajectory the driver cannot or will not run."""
        r = FollowTensionTrajectory.Result
        c = self.core
        if c is not None and (c.estopped or c.fault):
            return r.FAULTED
        if c is not None and c.link_state != "ok":
            return r.LINK_LOST
        if "joint name" in reason or "joints" in reason:
            return r.INVALID_JOINTS
        if c is None or not self._active or "motors off" in reason:
            return r.NOT_ENABLED
        return r.INVALID_GOAL

    def _execute_goal(self, goal_handle):
        """Run one goal: feedback (desired / actual / error tensions) until the last
        point is reached within the goal tolerance, a tolerance is violated, the driver
        goes safe, a newer command replaces it or the client cancels."""
        r = FollowTensionTrajectory.Result
        request = goal_handle.request
        try:
            if self.core is None:
                raise core.CommandError("driver is not configured")
            path_tol = _tolerances(request.path_tolerance)
            goal_tol = _tolerances(request.goal_tolerance)
            command = self._submit(request.trajectory)
        except core.CommandError as exc:
            self._reject(str(exc))
            goal_handle.abort()
            return r(error_code=self._refusal_code(str(exc)), error_string=str(exc))
        grace = request.goal_time_tolerance.sec + request.goal_time_tolerance.nanosec * 1e-9
        grace = grace or 1.0  # s: the server's default
        end = command.start + (float(command.times[-1]) if command.times.size else 0.0)
        names = list(core.JOINT_NAMES)
        while True:
            c = self.core
            if c is None:
                goal_handle.abort()
                return r(error_code=r.NOT_ENABLED, error_string="driver cleaned up")
            if goal_handle.is_cancel_requested:
                if c.setpoint is command:
                    c.hold()  # as joint_trajectory_controller: hold where the command is
                goal_handle.canceled()
                return r(error_code=r.SUCCESSFUL, error_string="cancelled: holding the "
                                                                "command in force")
            state, detail = c.trajectory_status(command)
            if state == "dropped":
                goal_handle.abort()
                code = (r.LINK_LOST if detail.startswith("link") else r.FAULTED
                        if detail.startswith(("fault", "emergency")) else r.NOT_ENABLED)
                return r(error_code=code, error_string=f"stopped: {detail}")
            if state == "replaced":
                goal_handle.abort()
                return r(error_code=r.REPLACED, error_string=detail)
            snap = c.snapshot
            error = snap.desired - snap.tension
            elapsed = c.clock() - command.start
            feedback = FollowTensionTrajectory.Feedback(joint_names=names)
            feedback.header.stamp = _to_stamp(snap.stamp)
            feedback.desired = _point(snap.desired, elapsed)
            feedback.actual = _point(snap.tension, elapsed)
            feedback.error = _point(error, elapsed)
            goal_handle.publish_feedback(feedback)
            if state in ("running", "holding"):
                over = (path_tol > 0) & (np.abs(error) > path_tol)
                if state == "running" and over.any():
                    c.hold()
                    goal_handle.abort()
                    return r(error_code=r.PATH_TOLERANCE_VIOLATED, error_string=_violation(
                        "path", over, error, path_tol))
                missed = (goal_tol > 0) & (np.abs(error) > goal_tol)
                if state == "holding" and not missed.any():
                    goal_handle.succeed()
                    return r(error_code=r.SUCCESSFUL, error_string="")
                if state == "holding" and c.clock() > end + grace:
                    goal_handle.abort()
                    return r(error_code=r.GOAL_TOLERANCE_VIOLATED, error_string=_violation(
                        "goal", missed, error, goal_tol) + f" {grace:g} s after the last point")
            time.sleep(1.0 / _FEEDBACK_RATE)

    # ------------------------------------------------------------------ services
    def _on_enable(self, request: SetBool.Request, response: SetBool.Response):
        if self.core is None or (request.data and not self._active):
            response.success = False
            response.message = "driver is not active (configure and activate it first)"
            return response
        response.success, response.message = self.core.set_enabled(request.data)
        return response

    def _trigger(self, fn, response: Trigger.Response) -> Trigger.Response:
        if self.core is None:
            response.success, response.message = False, "driver is not configured"
            return response
        response.success, response.message = fn()
        if not response.success:
            self.get_logger().warning(response.message)
        return response

    def _on_estop(self, request, response):
        return self._trigger(lambda: self.core.estop(), response)

    def _on_reset_fault(self, request, response):
        return self._trigger(lambda: self.core.reset_fault(), response)

    def _on_tare(self, request, response):
        return self._trigger(lambda: self.core.tare(), response)

    # ------------------------------------------------------------------ publishing
    def _publish_state(self) -> None:
        if self.core is None:
            return
        snap = self.core.snapshot
        if snap.sample == self._last_published_sample:
            return
        self._last_published_sample = snap.sample
        # the message's bytes, refilled (the names and frame never change): rclpy
        # converts a Python message field by field on every publish, names included
        self._state_pub.publish(self._state_msg.fill(snap.stamp, snap.position,
                                                     snap.velocity, snap.tension))

    def _publish_diagnostics(self) -> None:
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.header.frame_id = FRAME_ID
        msg.status = diagnostics(self.core, self._param("port"), self._active)
        self._diag_pub.publish(msg)


def _status(name: str, level: bytes, message: str, values: dict,
            port: str) -> DiagnosticStatus:
    # hardware_id names the arm by its port: two drivers on one bus stay apart
    return DiagnosticStatus(level=level, name=f"tendon_arm driver: {name}", message=message,
                            hardware_id=f"tendon_arm@{port}",
                            values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])


def diagnostics(c: core.DriverCore | None, port: str, active: bool) -> list[DiagnosticStatus]:
    """Three statuses: link, control and channels."""
    if c is None:
        return [_status("link", DiagnosticStatus.WARN, "not configured", {"port": port}, port)]
    s = c.decoder.stats
    link_level = {"ok": DiagnosticStatus.OK, "closed": DiagnosticStatus.WARN}.get(
        c.link_state, DiagnosticStatus.ERROR)
    if link_level == DiagnosticStatus.OK and s.bad_frames + s.seq_gaps > 0 \
            and c.link_losses == 0 and s.bad_frames > 0.01 * max(s.frames, 1):
        link_level = DiagnosticStatus.WARN
    info = c.info
    link_message = c.link_state + (f": {c.link_reason}" if c.link_reason else "")
    snap = c.snapshot
    age = c.clock() - snap.stamp if snap.sample else math.nan
    if c.link_state != "ok":
        # staleness (docs/hardware.md): no tendon_states are published without fresh
        # readings; this says since when
        link_message += ("; tendon_states paused, last state "
                         + (f"{age:.1f} s old (stamp {snap.stamp:.3f})" if snap.sample
                            else "never"))
    link = _status("link", link_level, link_message, {
        "state_stamp": f"{snap.stamp:.6f}" if snap.sample else "",
        "state_age_s": f"{age:.3f}",
        "state": c.link_state, "port": port,
        "firmware": ".".join(map(str, info.firmware_version)) if info else "",
        "frames_ok": s.frames, "bad_crc": s.bad_crc, "bad_cobs": s.bad_cobs,
        "truncated": s.truncated, "length_mismatch": s.length_mismatch,
        "bad_type": s.bad_type, "seq_gaps": s.seq_gaps, "link_losses": c.link_losses,
        "device_status": f"0x{c.snapshot.device_status:04x}",
        "device_channel_faults": f"0x{c.snapshot.channel_faults:04x}",
        "reconnects": c.reconnects}, port)
    st = c.loop_stats()
    if c.fault or c.estopped:
        level, message = DiagnosticStatus.ERROR, ("emergency stop" if c.estopped
                                                  else f"fault: {c.fault}")
    elif c.command_state == "stale":
        level, message = DiagnosticStatus.WARN, "command stale: holding safe pretension"
    elif not snap.motors_on:
        why = c.cannot_run()
        level, message = DiagnosticStatus.WARN if active else DiagnosticStatus.OK, \
            "motors off" + (f": {why}" if why and active else "")
    elif c.command_state == "holding":
        level, message = DiagnosticStatus.OK, "running, holding the trajectory's last point"
    else:
        level, message = DiagnosticStatus.OK, f"running, command {c.command_state}"
    control = _status("control", level, message, {
        "motors_on": snap.motors_on, "enable_requested": c.enable_requested,
        "fault": c.fault, "estop": c.estopped, "command": c.command_state,
        "dropped": c.drop_reason,
        "rejected_commands": c.rejected_commands, "last_rejection": c.last_rejection,
        "loop_rate_hz": f"{st.rate_hz:.1f}", "period_p50_ms": f"{st.period_p50_ms:.3f}",
        "jitter_p50_ms": f"{st.jitter_p50_ms:.3f}", "jitter_p99_ms": f"{st.jitter_p99_ms:.3f}",
        "jitter_max_ms": f"{st.jitter_max_ms:.3f}",
        "device_jitter_p99_ms": f"{st.device_jitter_p99_ms:.3f}",
        "host_jitter_p99_ms": f"{st.host_jitter_p99_ms:.3f}",
        "compute_p99_ms": f"{st.compute_p99_ms:.3f}",
        "round_trip_p50_ms": f"{st.round_trip_p50_ms:.3f}",
        "command_latency_ms": f"{st.command_latency_ms:.3f}",
        "command_latency_p99_ms": f"{st.command_latency_p99_ms:.3f}",
        "command_latency_wall_ms": f"{st.command_latency_wall_ms:.3f}",
        "command_latency_wall_p99_ms": f"{st.command_latency_wall_p99_ms:.3f}",
        "tx_timeouts": c.tx_timeouts, "host_stalls": c.host_stalls,
        "scheduling": getattr(c, "scheduling", ""),
        "kernel": "compiled" if c.controller.compiled else "python",
        "skipped_states": st.skipped_states,
        "safe_since": "" if c.safe_since is None else f"{c.safe_since:.3f}"}, port)
    cfg = c.config.controller
    values = {}
    for i, name in enumerate(core.JOINT_NAMES):
        values[name] = (f"tension {snap.tension[i]:.2f} N, setpoint "
                        f"{snap.tension_setpoint[i]:.2f} N, limits [{cfg.tension_min[i]:g}, "
                        f"{cfg.tension_max[i]:g}] abort {cfg.abort_tension[i]:g} N, duty "
                        f"{snap.duty[i]:+.2f}"
                        + (", FAULT" if name in c.channel_fault_names
                           or snap.tension[i] > cfg.abort_tension[i] else ""))
    bad = [n for i, n in enumerate(core.JOINT_NAMES)
           if n in c.channel_fault_names or snap.tension[i] > cfg.abort_tension[i]]
    channels = _status("channels", DiagnosticStatus.ERROR if bad else DiagnosticStatus.OK,
                       f"faults on {bad}" if bad else "all channels within limits", values, port)
    return [link, control, channels]


_FEEDBACK_RATE = 20.0  # Hz, action feedback


def _tolerances(rows) -> np.ndarray:
    """Per-joint tolerances (N) from TensionTolerance rows; 0 = not checked."""
    tol = np.zeros(len(core.JOINT_NAMES))
    for row in rows:
        if row.name not in core.JOINT_NAMES:
            raise core.CommandError(f"tolerance for unknown joint {row.name!r}")
        tol[core.JOINT_NAMES.index(row.name)] = row.tension
    return tol


def _violation(which: str, over: np.ndarray, error: np.ndarray, tol: np.ndarray) -> str:
    i = int(np.flatnonzero(over)[0])
    return (f"{which} tolerance violated on {core.JOINT_NAMES[i]}: error {error[i]:+.2f} N, "
            f"tolerance {tol[i]:g} N")


def _point(effort: np.ndarray, elapsed: float) -> JointTrajectoryPoint:
    point = JointTrajectoryPoint(effort=[float(e) for e in effort])
    t = max(elapsed, 0.0)
    point.time_from_start.sec = int(t)
    point.time_from_start.nanosec = int((t % 1) * 1e9)
    return point


def _plain(value):
    """rclpy gives number arrays as array.array; the table checks lists."""
    return value if isinstance(value, (str, bool, int, float)) else list(value)


_PER_CHANNEL = ("kp", "kd", "metres_per_count", "newtons_per_count", "load_cell_offset",
                "tendon_stiffness")


def _check_parameter(name: str, value) -> str:
    """'' if acceptable on its own (beyond the table's type and range), else why not."""
    if isinstance(value, float) and not math.isfinite(value):
        return f"{name}: must be finite, got {value!r}"
    if name in _PER_CHANNEL:
        arr = np.asarray(value, dtype=float)
        if arr.size not in (1, 9) or not np.all(np.isfinite(arr)):
            return f"{name}: needs 1 or 9 finite values (one per tendon), got {list(value)}"
    return ""


@functools.lru_cache(maxsize=8)
def _arm_tension_max(arm_file: str) -> float:
    return float(load_arm(arm_file or None).limits.tension_max)


def cross_check(v: dict[str, object]) -> str:
    """'' if the parameter values ``v`` (all of them) fit together, else why not: the
    constraints configure would otherwise fail on, checked when a value is set."""
    try:
        arm_max = _arm_tension_max(v["arm_file"])
    except (ArmParamsError, OSError, ValueError) as exc:
        return f"arm_file: {exc}"
    tension_max = v["tension_max"] or arm_max
    where = f"tension_max {tension_max:g} N" + ("" if v["tension_max"] else
                                                 " (0 = the arm file's limit)")
    if v["tension_min"] >= tension_max:
        return f"tension_min {v['tension_min']:g} N must be below {where}"
    if v["abort_tension"] <= tension_max:
        return (f"abort_tension {v['abort_tension']:g} N must be above {where}; to raise "
                "both, set them in one call")
    if v["reconnect_backoff_min"] > v["reconnect_backoff_max"]:
        return (f"reconnect_backoff_min {v['reconnect_backoff_min']:g} s must not exceed "
                f"reconnect_backoff_max {v['reconnect_backoff_max']:g} s")
    try:  # everything else configure checks (e.g. the per-channel limits)
        ControllerConfig.from_values(
            kp=v["kp"], kd=v["kd"], metres_per_count=v["metres_per_count"],
            tension_min=v["tension_min"], tension_max=tension_max,
            abort_tension=v["abort_tension"], tension_time_constant=v["tension_time_constant"],
            tension_rate_limit=v["tension_rate_limit"],
            position_rate_limit=v["position_rate_limit"],
            max_following_error=v["max_following_error"])
        Calibration.from_values(v["metres_per_count"], v["newtons_per_count"],
                                v["load_cell_offset"])
    except (ValueError, SensorCalibrationError) as exc:
        return str(exc)
    return ""


def _stamp_seconds(stamp) -> float | None:
    if stamp.sec == 0 and stamp.nanosec == 0:
        return None
    return stamp.sec + stamp.nanosec * 1e-9


def _to_stamp(t: float):
    from builtin_interfaces.msg import Time

    sec = int(t)
    return Time(sec=sec, nanosec=int((t - sec) * 1e9))


def main(args: list[str] | None = None) -> int:
    sys.setswitchinterval(0.0005)  # the control thread must not wait 5 ms for the GIL
    # The executor and DDS threads inherit SCHED_FIFO 10 (the control thread takes 20):
    # a GIL holder preempted by a normal process would stall the control thread.
    make_thread_realtime(int(os.environ.get("TENDON_ARM_REALTIME_PRIORITY", "10")))
    # one thread more than before: a running goal's feedback loop occupies one
    return run_node(DriverNode, args, name="driver_node", threads=4, startup_errors=())


if __name__ == "__main__":
    sys.exit(main())
