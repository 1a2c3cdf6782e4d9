"""IK trajectory service: tip waypoints → tension trajectories for the driver.

Interfaces (docs/design.md §4, relative to the node's namespace):

- service ``plan`` (nav_msgs/srv/GetPlan): a straight line of ``waypoints`` points
  from ``start`` to ``goal``, solved with the bounded IK; the response is the
  *achieved* tip path (FK of the solved tensions).  An unset start (empty frame,
  zero position) means "from the arm's current tip" (the closest tip within the
  limits to it).  ``tolerance`` (m; 0 = the
  ``goal_tolerance`` parameter) is how far any achieved waypoint may be from its
  target; a plan that cannot keep it, or invalid input, gives an empty path, and
  the reason goes to ``plan_status``.
- service ``plan_path`` (tendon_arm_interfaces/srv/PlanPath): waypoints and options
  in, a PlanStatus (code, reason, waypoint), the achieved path, per-waypoint
  residuals and the trajectory out.
- subscription ``path_request`` (nav_msgs/Path): arbitrary waypoints (the helix);
  unreachable waypoints are handled by ``unreachable_policy``.
- publication ``plan_status`` (tendon_arm_interfaces/msg/PlanReport): the outcome of
  every request of the three, keyed by the request's stamp.  Goal orientations must be
  the identity ("unspecified"; ``model/plan_request.py`` says why).
- publications ``planned_trajectory`` (JointTrajectory, effort = tensions,
  time-parameterised at ``speed``) and ``planned_path`` (Path), transient local.
- service ``execute`` (std_srvs/Trigger): sends the last plan to ``tension_trajectory``.

Solving runs in a reentrant callback group, so ``execute`` and the parameter services
stay responsive under a MultiThreadedExecutor while a plan is being solved.  The
driver's ``tendon_states`` is read when a request needs the arm's state (the newest
message, kept by the middleware: ``nodes/offload.PolledSubscription``), so an ik node
that is not asked for a plan is not woken at the state rate.
"""

from __future__ import annotations

import sys
import threading
import time
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path
from nav_msgs.srv import GetPlan
from rcl_interfaces.msg import SetParametersResult
from rclpy.action.client import ClientGoalHandle
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger
from tendon_arm_interfaces.action import FollowTensionTrajectory
from tendon_arm_interfaces.msg import PlanReport, PlanStatus
from tendon_arm_interfaces.srv import PlanPath
from trajectory_msgs.msg import JointTrajectory

from tendon_arm_ros.interfaces import (
    EXECUTE,
    EXECUTED_TRAJECTORY,
    FOLLOW_TENSION_TRAJECTORY,
    FRAME_ID,
    IK_NODE,
    PATH_REQUEST,
    PLAN,
    PLAN_PATH,
    PLAN_STATUS,
    PLANNED_PATH,
    PLANNED_TRAJECTORY,
    TENDON_STATES,
)
from tendon_arm_ros.model import plan_request as pr
from tendon_arm_ros.model.arm_file import load_arm
from tendon_arm_ros.model.factory import model_from_params
from tendon_arm_ros.model.ik import INVALID_INPUT, IKSolver
from tendon_arm_ros.model.params import VARIANTS
from tendon_arm_ros.model.planning import AUGMENTED_TOLERANCE, ModelPlanner
from tendon_arm_ros.model.protocol import ArmModel
from tendon_arm_ros.model.task_paths import straight_line
from tendon_arm_ros.model.timing import time_parameterise

from . import messages as m
from .action_client import SafeActionClient
from .offload import PolledSubscription
from .parameters import NodeParameter, declare, table
from .parameters import values as parameter_values
from .run import run_node

POLICIES = ("clip", "drop", "reject")
STRAIGHT_ARM_WARNING = "no tendon_states received yet; assuming the straight arm (zero tension)"


#: PlanPath's unreachable_policy option -> the policy (None: the node's parameter).
POLICY_OPTIONS = {PlanPath.Request.POLICY_DEFAULT: None, PlanPath.Request.POLICY_CLIP: "clip",
                  PlanPath.Request.POLICY_DROP: "drop", PlanPath.Request.POLICY_REJECT: "reject"}


@dataclass(frozen=True)
class Planner:
    """The solver and settings of one parameter set (swapped whole on a change)."""

    solver: IKSolver
    model: ArmModel
    path_planner: ModelPlanner
    waypoints: int
    speed: float
    lead_time: float
    goal_tolerance: float
    tension_rate: float
    policy: str


@dataclass(frozen=True)
class Plan:
    targets: np.ndarray         # (N, 3) requested waypoints
    tensions: np.ndarray        # (N, 9)
    tip_positions: np.ndarray   # (N, 3) FK of the tensions
    quaternions: np.ndarray     # (N, 4) xyzw
    residuals_m: np.ndarray     # (N,) |achieved - target|
    times: np.ndarray           # (N,) time from start, s
    kept: np.ndarray            # (N_request,) bool: which requested waypoints are in the plan


@dataclass(frozen=True)
class Outcome:
    """What one plan request came to: a PlanStatus name (``model/plan_request.py``), the
    reason, the waypoint it is about, the plan (None when there is none) and the residual
    of every requested waypoint (empty when nothing was solved)."""

    status: str
    reason: str
    waypoint: int = -1
    plan: Plan | None = None
    residuals_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    kept: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))

    @classmethod
    def refused(cls, error: pr.PlanRequestError) -> Outcome:
        return cls(error.status, error.reason, error.waypoint)


def build_planner(values: dict[str, object]) -> Planner:
    """The planner the parameters describe, or ValueError with the reason."""
    variant = str(values["variant"])
    if variant not in ("", *VARIANTS):
        raise ValueError(f"variant {variant!r} is not one of {', '.join(VARIANTS)} (or empty)")
    policy = str(values["unreachable_policy"])
    if policy not in POLICIES:
        raise ValueError(f"unreachable_policy {policy!r} is not one of {', '.join(POLICIES)}")
    arm_file = str(values["arm_file"]) or None
    try:
        arm = load_arm(arm_file)
    except Exception as exc:  # a broken file is a rejection with its reason, never a crash
        raise ValueError(f"arm_file {arm_file or '(package default)'}: {exc}") from exc
    if variant:
        arm = arm.with_variant(variant)
    lim = arm.limits
    t_min = float(values["tension_min"])
    t_max = float(values["tension_max"])
    # an arm file with an effects: block (the doctor's export) is planned on the augmented
    # model; the bounds are the commanded tensions' (docs/ros.md, ik node)
    model = model_from_params(arm)
    path_planner = ModelPlanner(
        model, tension_min=lim.tension_min if t_min < 0 else t_min,
        tension_max=lim.tension_max if t_max <= 0 else t_max,
        arc_length_min_fraction=(lim.arc_length_min_fraction
                                 if float(values["arc_length_min_fraction"]) <= 0
                                 else float(values["arc_length_min_fraction"])),
        tolerance=max(float(values["ik_tolerance"]), AUGMENTED_TOLERANCE),
        solver_tolerance=float(values["ik_tolerance"]),
        max_iterations=int(values["max_iterations"]))
    solver = path_planner.solver
    for name in ("speed", "goal_tolerance"):
        if not float(values[name]) > 0:
            raise ValueError(f"{name} must be > 0, got {values[name]}")
    return Planner(solver=solver, model=model, path_planner=path_planner,
                   waypoints=int(values["waypoints"]), speed=float(values["speed"]),
                   lead_time=float(values["lead_time"]),
                   goal_tolerance=float(values["goal_tolerance"]),
                   tension_rate=float(values["tension_rate"]), policy=policy)


#: The ik node's parameters; a change is checked by building the planner it describes.
PARAMETERS = table([
    NodeParameter("arm_file", "", "arm YAML; empty for the package's Table I arm"),
    NodeParameter("variant", "", "coupling variant: paper | consistent | empty for the file's",
                  choices=("", *VARIANTS)),
    NodeParameter("waypoints", 150, "points of a plan service line (start and goal included)",
                  range=(2, 100000)),
    NodeParameter("speed", 0.05, "tip speed (m/s) used to time-parameterise trajectories",
                  range=(1e-4, 5.0)),
    NodeParameter("tension_rate", 60.0,
                  "largest tension change (N/s) of any tendon along a trajectory; steps "
                  "where the IK changes branch are slowed to it (0 = off)", range=(0.0, 1e5)),
    NodeParameter("lead_time", 1.0,
                  "minimum time (s) before the first waypoint; longer when the arm's "
                  "current tip is far from it (distance / speed)", range=(0.0, 60.0)),
    NodeParameter("goal_tolerance", 1e-3,
                  "largest accepted waypoint residual (m) when a plan request's tolerance "
                  "is 0", range=(1e-9, 1.0)),
    NodeParameter("tension_min", 2.0,
                  "lowest tension (N) the IK may use: the driver's pretension floor (its "
                  "tension_min, 2 N), so that the plan is what the driver commands; "
                  "negative = the arm file's limit", range=(-1.0, 1e4)),
    NodeParameter("tension_max", -1.0,
                  "highest tension (N) the IK may use; <= 0 = the arm file's limit",
                  range=(-1.0, 1e4)),
    NodeParameter("arc_length_min_fraction", -1.0,
                  "every section keeps this fraction of its length; <= 0 = the arm file's "
                  "limit", range=(-1.0, 1.0)),
    NodeParameter("ik_tolerance", 1e-6, "IK convergence tolerance on the tip position (m)",
                  range=(1e-12, 0.1)),
    NodeParameter("max_iterations", 100, "IK iterations per start", range=(1, 10000)),
    NodeParameter("unreachable_policy", "clip",
                  "path_request waypoints the IK cannot reach: clip (follow the closest "
                  "reachable tip), drop (leave them out) or reject (no plan)",
                  choices=POLICIES),
])


EXECUTE_TIMEOUT = 10.0  # s for the driver to accept or refuse a plan


def _wait(predicate, timeout: float, period: float = 0.005) -> bool:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(period)
    return True


class IkNode(Node):
    """Plans tension trajectories with the bounded IK and hands them to the driver."""

    PARAMETERS: ClassVar[dict[str, NodeParameter]] = PARAMETERS

    def __init__(self, **kwargs) -> None:
        kwargs.setdefault("namespace", m.NAMESPACE)
        super().__init__(IK_NODE, **kwargs)
        declare(self, self.PARAMETERS)
        self._planner = build_planner(self._values({}))
        self.add_on_set_parameters_callback(self._validate_parameters)

        self._lock = threading.Lock()
        self._last_plan: Plan | None = None
        self._last_trajectory: JointTrajectory | None = None
        self._current_tensions: np.ndarray | None = None
        self.plans_in_progress = 0

        solving = ReentrantCallbackGroup()
        io = MutuallyExclusiveCallbackGroup()
        self._trajectory_pub = self.create_publisher(JointTrajectory, PLANNED_TRAJECTORY,
                                                     m.PLAN_QOS)
        self._path_pub = self.create_publisher(Path, PLANNED_PATH, m.PLAN_QOS)
        # the driver's action: its answer says whether it runs the plan, and why not
        self._follow = SafeActionClient(self, FollowTensionTrajectory,
                                        FOLLOW_TENSION_TRAJECTORY,
                                        callback_group=ReentrantCallbackGroup())
        self._executed_pub = self.create_publisher(JointTrajectory, EXECUTED_TRAJECTORY,
                                                   m.PLAN_QOS)
        self.execution: ClientGoalHandle | None = None  # the last goal the driver accepted
        self._status_pub = self.create_publisher(PlanReport, PLAN_STATUS, m.PLAN_STATUS_QOS)
        self.create_service(GetPlan, PLAN, self._on_plan, callback_group=solving)
        self.create_service(PlanPath, PLAN_PATH, self._on_plan_path, callback_group=solving)
        self.create_subscription(Path, PATH_REQUEST, self._on_path_request, m.COMMAND_QOS,
                                 callback_group=solving)
        self.create_service(Trigger, EXECUTE, self._on_execute, callback_group=io)
        # the driver's 200 Hz stream is read when a plan needs it, never spun (offload.py):
        # an idle ik node is not woken at the state rate
        self._states = PolledSubscription(self, "tendon_states", JointState, TENDON_STATES,
                                          self._on_tendon_states, m.STATE_QOS)
        s = self._planner.solver
        self.get_logger().info(
            f"ik_node ready: tensions [{s.tension_min:g}, {s.tension_max:g}] N, arc lengths >= "
            f"{s.arc_length_min_fraction:.0%} of L, {self._planner.waypoints} waypoints per "
            f"plan, {self._planner.speed:g} m/s")

    # -- parameters -------------------------------------------------------------------------
    def _values(self, changes: dict[str, object]) -> dict[str, object]:
        return parameter_values(self, self.PARAMETERS, changes)

    def _validate_parameters(self, params: list[Parameter]) -> SetParametersResult:
        try:
            candidate = build_planner(self._values({p.name: p.value for p in params}))
        except (ValueError, TypeError) as exc:
            self.get_logger().warning(f"parameter change rejected: {exc}")
            return SetParametersResult(successful=False, reason=str(exc))
        self._planner = candidate
        return SetParametersResult(successful=True)

    # -- planning ---------------------------------------------------------------------------
    def _current_tip(self, planner: Planner) -> np.ndarray:
        t = self._current_tensions
        if t is None:
            t = np.zeros(planner.solver.arm.n_tendons)
        return planner.path_planner.predict(t)[0]

    def _solve(self, planner: Planner, targets: np.ndarray, tolerance: float,
               policy: str) -> Outcome:
        """Solve ``targets`` in order; apply ``policy`` to waypoints beyond ``tolerance``."""
        current = self._current_tensions  # what the load cells read now
        warm = None if current is None else planner.path_planner.felt(current)
        with self._lock:
            self.plans_in_progress += 1
        try:
            result = planner.path_planner.plan(targets, warm_start=warm,
                                               initial_command=current)
        finally:
            with self._lock:
                self.plans_in_progress -= 1
        for k, status in enumerate(result.statuses):
            if status == INVALID_INPUT:
                raise pr.PlanRequestError(pr.INVALID_INPUT,
                                          f"waypoint {k} is invalid: {result.messages[k]}", k)
        residuals = np.asarray(result.residuals_m, dtype=float)
        far = residuals > tolerance
        n = len(targets)
        worst = int(np.argmax(residuals))
        status, waypoint = pr.OK, -1
        reason = (f"all {n} waypoints within {tolerance * 1e3:g} mm (worst: waypoint {worst}, "
                  f"{residuals[worst] * 1e3:.3g} mm)")
        if far.any():
            summary = (f"{int(far.sum())} of {n} waypoints are unreachable within "
                       f"{tolerance * 1e3:g} mm (worst: waypoint {worst} at "
                       f"{np.round(targets[worst], 4).tolist()} m, "
                       f"{residuals[worst] * 1e3:.1f} mm; {result.messages[worst]})")
            if policy == "reject" or (policy == "drop" and far.all()):
                tail = "; nothing left to plan" if policy == "drop" else ""
                return Outcome(pr.UNREACHABLE, summary + tail, worst, residuals_m=residuals,
                               kept=np.zeros(n, dtype=bool))
            status, waypoint = pr.PARTIAL, worst
            reason = summary + ("; dropped from the plan" if policy == "drop" else
                                "; the plan follows the closest reachable tips")
        kept = ~far if policy == "drop" else np.ones(n, dtype=bool)
        tensions = result.commanded[kept]  # what the driver commands (load-cell reading)
        tips = result.predicted_tips[kept]
        pose = planner.model.tip_pose(tensions)  # rotations, on the planning model
        approach = float(np.linalg.norm(tips[0] - self._current_tip(planner)))
        if self._current_tensions is None:
            approach = 0.0  # the arm's pose is unknown: only lead_time
        lead = max(planner.lead_time, approach / planner.speed)
        times = time_parameterise(tips, planner.speed, lead, tensions=tensions,
                                  tension_rate=planner.tension_rate)
        plan = Plan(targets=targets[kept], tensions=tensions, tip_positions=tips,
                    quaternions=m.quaternion_from_rotation(pose.rotation),
                    residuals_m=residuals[kept], times=times, kept=kept)
        return Outcome(status, reason, waypoint, plan, residuals, kept)

    def _plan_messages(self, plan: Plan) -> tuple[JointTrajectory, Path]:
        stamp = self.get_clock().now().to_msg()
        names = self._planner.solver.arm.joint_names
        return (m.trajectory_from_tensions(plan.tensions, plan.times, names, stamp),
                m.path_from_positions(plan.tip_positions, plan.quaternions, stamp))

    def _conclude(self, request: str, outcome: Outcome, stamp: Time, goal: PoseStamped,
                  publish: bool = True) -> tuple[JointTrajectory, Path]:
        """Log the outcome, report it on ``plan_status`` and, when there is a plan and
        ``publish``, make it the plan ``execute`` sends; the plan's messages (empty when
        there is none)."""
        now = self.get_clock().now().to_msg()
        trajectory, path = JointTrajectory(header=m.header(now)), Path(header=m.header(now))
        if outcome.plan is None:
            self.get_logger().error(f"{request} rejected ({outcome.status}): {outcome.reason}")
        else:
            trajectory, path = self._plan_messages(outcome.plan)
            if publish:
                with self._lock:
                    self._last_plan = outcome.plan
                    self._last_trajectory = trajectory
                self._trajectory_pub.publish(trajectory)
                self._path_pub.publish(path)
            plan = outcome.plan
            what = (f"{len(plan.targets)} waypoints to {np.round(plan.targets[-1], 4).tolist()}"
                    " m" if request == PLAN else
                    f"{len(plan.targets)} of {len(outcome.kept)} requested waypoints")
            text = (f"{request}: planned {what}, {plan.times[-1]:.2f} s long"
                    f"{'' if publish else ' (dry run, not published)'} ({outcome.status}): "
                    f"{outcome.reason}")
            # one call site per severity: rclpy refuses a site whose severity changes
            if outcome.status == pr.PARTIAL:
                self.get_logger().warning(text)
            else:
                self.get_logger().info(text)
        self._status_pub.publish(PlanReport(
            header=m.header(now), request=request, request_stamp=stamp, goal=goal,
            status=self._status_message(outcome),
            residuals=[float(r) for r in outcome.residuals_m]))
        return trajectory, path

    @staticmethod
    def _status_message(outcome: Outcome) -> PlanStatus:
        return PlanStatus(code=getattr(PlanStatus, outcome.status), reason=outcome.reason,
                          waypoint=outcome.waypoint)

    def _checked_pose(self, msg: PoseStamped, what: str) -> np.ndarray:
        """The position of one request pose: frame, finite position, identity orientation."""
        pr.check_frames([msg.header.frame_id], FRAME_ID, [what])
        position = m.position_of(msg)
        if not np.all(np.isfinite(position)):
            raise pr.PlanRequestError(pr.INVALID_INPUT, f"{what} position "
                                      f"{position.tolist()} (m) must be finite")
        pr.check_orientations(m.quaternion_of(msg), [what])
        return position

    def _line_targets(self, planner: Planner, request: GetPlan.Request) -> np.ndarray:
        goal = self._checked_pose(request.goal, "goal")
        start_unset = (request.start.header.frame_id == ""
                       and not np.any(m.position_of(request.start)))
        if start_unset:
            if self._current_tensions is None:
                self.get_logger().info(STRAIGHT_ARM_WARNING)
            # the closest tip within the limits: a slack arm (tensions under the
            # pretension floor) sits a few mm outside them
            start = planner.solver.solve(self._current_tip(planner),
                                         warm_start=self._current_tensions).tip_position
        else:
            start = self._checked_pose(request.start, "start")
        return straight_line(start, goal, planner.waypoints)

    @staticmethod
    def _path_targets(msg: Path) -> np.ndarray:
        positions, quaternions, frames = m.waypoints_of_path(msg)
        pr.check_frames([msg.header.frame_id, *frames], FRAME_ID,
                        ["the path", *(f"waypoint {k}" for k in range(len(frames)))])
        positions = pr.check_positions(positions)
        pr.check_orientations(quaternions)
        return positions

    def current_tensions(self) -> np.ndarray | None:
        """The arm's tensions now (the driver's newest tendon_states; None before any)."""
        self._states.poll()
        return self._current_tensions

    def _on_plan(self, request: GetPlan.Request, response: GetPlan.Response
                 ) -> GetPlan.Response:
        self.current_tensions()
        planner = self._planner
        try:
            targets = self._line_targets(planner, request)
            tolerance = pr.check_tolerance(request.tolerance, planner.goal_tolerance)
            outcome = self._solve(planner, targets, tolerance, policy="reject")
        except pr.PlanRequestError as exc:
            outcome = Outcome.refused(exc)
        _, response.plan = self._conclude(PLAN, outcome, request.goal.header.stamp,
                                          request.goal)
        return response

    def _on_path_request(self, msg: Path) -> None:
        self.current_tensions()
        planner = self._planner
        try:
            targets = self._path_targets(msg)
            outcome = self._solve(planner, targets, planner.goal_tolerance, planner.policy)
        except pr.PlanRequestError as exc:
            outcome = Outcome.refused(exc)
        self._conclude(PATH_REQUEST, outcome, msg.header.stamp,
                       msg.poses[-1] if msg.poses else PoseStamped())

    def _on_plan_path(self, request: PlanPath.Request, response: PlanPath.Response
                      ) -> PlanPath.Response:
        self.current_tensions()
        planner = self._planner
        waypoints = request.waypoints
        try:
            if request.unreachable_policy not in POLICY_OPTIONS:
                raise pr.PlanRequestError(
                    pr.INVALID_OPTION, f"unreachable_policy {request.unreachable_policy} is "
                    f"not one of {sorted(POLICY_OPTIONS)} (default, clip, drop, reject)")
            policy = POLICY_OPTIONS[request.unreachable_policy] or planner.policy
            tolerance = pr.check_tolerance(request.tolerance, planner.goal_tolerance)
            targets = self._path_targets(waypoints)
            outcome = self._solve(planner, targets, tolerance, policy)
        except pr.PlanRequestError as exc:
            outcome = Outcome.refused(exc)
        response.trajectory, response.achieved_path = self._conclude(
            PLAN_PATH, outcome, waypoints.header.stamp,
            waypoints.poses[-1] if waypoints.poses else PoseStamped(),
            publish=not request.dry_run)
        response.status = self._status_message(outcome)
        response.residuals = [float(r) for r in outcome.residuals_m]
        response.kept = [bool(k) for k in outcome.kept]
        return response

    # -- execution and state ----------------------------------------------------------------
    def _on_execute(self, request: Trigger.Request, response: Trigger.Response
                    ) -> Trigger.Response:
        with self._lock:
            trajectory, plan = self._last_trajectory, self._last_plan
        if trajectory is None or plan is None:
            response.success, response.message = False, (
                "no plan yet: call plan or plan_path, or publish a path_request first")
        elif not self._follow.server_is_ready():
            response.success, response.message = False, (
                f"no driver serves the action {FOLLOW_TENSION_TRAJECTORY}")
        else:
            response.success, response.message = self._execute(trajectory, plan)
        if response.success:  # rclpy ties a severity to each call site
            self.get_logger().info(f"execute: {response.message}")
        else:
            self.get_logger().error(f"execute: {response.message}")
        return response

    def _execute(self, trajectory: JointTrajectory, plan: Plan,
                 timeout: float = EXECUTE_TIMEOUT) -> tuple[bool, str]:
        """Send the plan as a goal; (accepted, why) once the driver runs it (its first
        feedback) or refuses it (its result, with the reason)."""
        # stamped now: the driver starts it on receipt
        command = JointTrajectory(header=m.header(self.get_clock().now().to_msg()),
                                  joint_names=trajectory.joint_names, points=trajectory.points)
        running = threading.Event()
        sent = self._follow.send_goal_async(FollowTensionTrajectory.Goal(trajectory=command),
                                            feedback_callback=lambda _fb: running.set())
        if not _wait(sent.done, timeout):
            return False, f"the driver did not answer the goal within {timeout:g} s"
        handle = sent.result()
        if not handle.accepted:
            return False, "the driver rejected the goal"
        result = handle.get_result_async()
        result.add_done_callback(self._log_result)
        if not _wait(lambda: running.is_set() or result.done(), timeout):
            return False, f"the driver accepted the goal but gave no feedback within {timeout:g} s"
        if result.done() and result.result().result.error_code != 0:
            r = result.result().result
            return False, f"the driver refused the plan: {r.error_string} (code {r.error_code})"
        self.execution = handle
        self._executed_pub.publish(command)
        return True, (f"the driver runs {len(trajectory.points)} points lasting "
                      f"{plan.times[-1]:.2f} s (action {FOLLOW_TENSION_TRAJECTORY}: feedback, "
                      "result, cancel)")

    def _log_result(self, future) -> None:
        r = future.result().result
        if r.error_code == 0:
            self.get_logger().info(f"execution finished: {r.error_string or 'goal reached'}")
        else:
            self.get_logger().warning(f"execution ended: {r.error_string} "
                                      f"(code {r.error_code})")

    def _on_tendon_states(self, msg: JointState) -> None:
        try:
            # measured: load-cell noise around a slack tendon may dip below 0 N
            self._current_tensions = m.tensions_from_joint_state(
                msg, self._planner.solver.arm.joint_names, negative_tolerance=0.5)
        except m.MessageError as exc:
            self.get_logger().warning(f"ignoring tendon_states: {exc}",
                                      throttle_duration_sec=2.0)

    @property
    def last_plan(self) -> Plan | None:
        with self._lock:
            return self._last_plan

    def destroy_node(self) -> None:
        self._states.destroy()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    # a ValueError while the node starts is a bad parameter: printed, exit 1
    return run_node(IkNode, args, name="ik_node", threads=4)


if __name__ == "__main__":
    sys.exit(main())
