"""``tendon-arm soak``: the whole stack on the mock under random user actions and faults.

The stack runs as bringup runs it (mock, driver, fk and ik as processes of their own,
respawned when they die) with the recorder (``tendon-arm record --record-only``)
throughout.  A seeded schedule of events drives it the way users do (plans and
executes, goals, cancels, goals that replace running ones, streamed commands, e-stops,
disables, tares, parameter changes valid and invalid) and injects every fault the mock
can make (a dropped link, corrupt and truncated frames, a stalled device, a stuck motor,
a load-cell spike, an unplugged device) and a node process killed.  After each fault
the soak recovers as a user would (clear it, reset_fault, enable) and proves the stack
works again (a probe goal that must reach its tensions).

Invariants, checked from outside over DDS while the run goes on, and again from the
recorded bag at the end (every event's window):

* nothing moves unasked: after a stop (fault, e-stop, disable, a driver or mock that
  died) the motors stay off until the soak enables them, and no tension rises beyond
  the pretension until it sends a new command;
* no accepted command is lost or run twice: every goal gets its one result, with a code
  that what happened during it explains; no trajectory runs that nobody sent;
* every fault appears on ``/diagnostics`` (the driver's link or control status, or
  bringup's respawn) within :data:`DETECT_DEADLINE_S`;
* measured tensions stay below the abort limit (outside an injected load-cell fault);
* the recorder loses no sample: every ``tendon_states`` the soak received is in the bag,
  and the bag holds what the recorder says it wrote;
* after every recovery the stack works (the probe reaches its tensions).

Sampled throughout: every process's memory and CPU and the driver's loop period.  The
report (Markdown and JSON) tabulates events, faults and how each was survived,
violations, detect/recover times, memory slopes (over each process's life after its
warm-up, and over each half of it) and the loop's p99 at the start and the end; the
samples themselves go to ``processes.csv``.  The schedule is written out first
(``events.json``); on a violation the events up to it go to ``failing_events.json``,
which ``--replay`` runs again.

The bring-up here is small on purpose (:func:`start_stack`): a shared stack session can
take it over.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import random
import signal
import subprocess
import sys
import threading
import time
from collections import Counter, defaultdict, deque
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from tendon_arm_ros import interfaces as api

from ..nodes.bringup import RespawnPolicy, Stack, StackConfig
from ..nodes.spun_node import SpunNode

#: what users do (each handled by Soak.<kind>)
ACTIONS = ("execute", "goal", "cancel", "replace", "command", "estop", "disable", "tare",
           "param_valid", "param_invalid")
#: what goes wrong (each handled by Soak.fault_<kind>)
FAULTS = ("link_drop", "corrupt", "truncated", "device_stall", "stuck_motor",
          "load_cell_spike", "unplug", "kill_node")
KINDS = ACTIONS + FAULTS
KILLABLE = ("driver_node", "fk_node", "ik_node", "mock_hardware_node")

PRETENSION = 2.0        # N, the driver's tension_min
# After an enable and before a new command the arm holds the pretension: the tensions
# fall from where the enable found them (a tendon the motors left loaded) to the
# pretension within ~0.4 s, a slack tendon is taken up without overshoot (in lockstep,
# test_driver_rules.py; starved passes and stalls of up to 72 ms included: <= 3 N a
# second after the enable).  So a tension beyond MOVE_TRANSIENT (or the enable's own plus
# MOVE_SETTLED), or beyond the pretension + MOVE_SETTLED once MOVE_SETTLE_S have passed, is
# motion nobody asked for (an old command resumed).  The 8-10 N a starved run once showed
# a second after an enable was the controller resuming after the device's watchdog had
# stopped the motors, from a reference they had not followed: fixed in the driver.
MOVE_TRANSIENT = 25.0   # N
MOVE_SETTLED = 5.0      # N
MOVE_SETTLE_S = 1.0     # s after the enable
ABORT_TENSION = 330.0   # N, the driver's abort_tension
DETECT_DEADLINE_S = 3.0  # s: every fault is on /diagnostics (or respawned) within this
#: how long the soak waits for the /diagnostics that show a fault: their stamp (the
#: driver's clock when it published them) is what is judged against DETECT_DEADLINE_S,
#: not when a loaded machine delivered them to the soak
DELIVERY_WAIT_S = 20.0
RECOVER_DEADLINE_S = 30.0
LINK_TIMEOUT = 0.15     # s, the driver's against the mock (apps/demo.py says why)
DIAGNOSTICS_RATE = 10.0  # Hz, the driver's during a soak


@dataclass
class SoakOptions:
    duration: float = 60.0             # s: no event starts later (each takes its time)
    seed: int = 0
    out: Path = Path("out/soak")
    gap: float = 2.0                   # s, mean pause between events
    cover: bool = True                 # the first events are one of each kind
    replay: Path | None = None         # run these events instead of drawing them
    namespace: str = api.NAMESPACE
    domain_id: int | None = None
    sample_period: float = 2.0         # s between resource samples
    stop_at_violation: bool = False
    realtime: bool = True              # False: the stack on the normal scheduler


@dataclass
class Event:
    t: float                           # s after the start of the events
    kind: str
    args: dict = field(default_factory=dict)


def schedule(options: SoakOptions) -> list[Event]:
    """The events of a run: drawn from the seed (or read from ``--replay``)."""
    if options.replay is not None:
        rows = json.loads(Path(options.replay).read_text())
        return [Event(float(r["t"]), r["kind"], dict(r.get("args", {})))
                for r in rows["events"]]
    rng = random.Random(options.seed)
    kinds = list(KINDS)
    rng.shuffle(kinds)
    first = kinds if options.cover else []
    weights = {k: 1.0 for k in ACTIONS} | {k: 0.8 for k in FAULTS}
    events, t = [], 2.0
    while t < options.duration:
        kind = first.pop(0) if first else rng.choices(list(weights), list(weights.values()))[0]
        events.append(Event(round(t, 3), kind, _draw_args(kind, rng)))
        t += rng.expovariate(1.0 / options.gap) + 0.5
    return events


def _draw_args(kind: str, rng: random.Random) -> dict:
    tensions = [round(rng.uniform(4.0, 40.0), 1) for _ in range(9)]
    during_motion = rng.random() < 0.5
    args: dict = {"during_motion": during_motion, "delay": round(rng.uniform(0.2, 1.2), 2),
                  "tensions": tensions, "seconds": round(rng.uniform(1.0, 2.5), 2)}
    if kind in ("link_drop", "corrupt", "truncated", "unplug"):
        args["hold"] = round(rng.uniform(0.3, 1.0), 2)
    elif kind == "device_stall":
        args["hold"] = round(rng.uniform(0.25, 0.6), 2)
    elif kind in ("stuck_motor", "load_cell_spike"):
        args["channel"] = rng.randint(1, 9)
    elif kind == "kill_node":
        args["node"] = rng.choice(KILLABLE)
    elif kind == "execute":
        args["goal_tensions"] = [round(rng.uniform(3.0, 35.0), 1) for _ in range(9)]
    elif kind in ("param_valid", "param_invalid"):
        args["which"] = rng.randrange(5)
    elif kind == "command":
        args["level"] = round(rng.uniform(3.0, 25.0), 1)
    return args


# --------------------------------------------------------------------------- bring-up
def start_stack(options: SoakOptions, env: dict[str, str], log_dir: Path
                ) -> tuple[Stack, subprocess.Popen]:
    """bringup's stack (respawning its children) and the recorder, both as processes."""
    overrides: dict[str, dict[str, object]] = {
        "driver_node": {"link_timeout": LINK_TIMEOUT, "diagnostics_rate": DIAGNOSTICS_RATE},
        "ik_node": {"waypoints": 30, "speed": 0.1}}
    if not options.realtime:
        env = dict(env, TENDON_ARM_REALTIME_PRIORITY="0")
        overrides["driver_node"]["realtime_priority"] = 0
        overrides["mock_hardware_node"] = {"realtime_priority": 0}
    config = StackConfig(namespace=options.namespace, overrides=overrides)
    stack = Stack(config, env=env, log_dir=log_dir,
                  respawn=RespawnPolicy(limit=100_000, delay=0.5, max_delay=2.0)).start()
    bag = options.out / "bag"
    if bag.exists():
        import shutil

        shutil.rmtree(bag)
    recorder = subprocess.Popen(
        [sys.executable, "-c", "import sys; from tendon_arm_ros.cli import main; "
         "sys.exit(main())", "record", "--out", str(bag), "--record-only", "--namespace",
         options.namespace, "--timeout", "120"],
        env=env, stdout=open(log_dir / "recorder.log", "w"),  # noqa: SIM115 (the child's)
        stderr=subprocess.STDOUT, start_new_session=True)
    return stack, recorder


# --------------------------------------------------------------------------- observer
@dataclass
class Violation:
    t: float
    invariant: str
    detail: str
    event: int           # index of the event in progress (-1 before the first)


class Observer:
    """The soak's node: every topic and service a user has, and the live invariants."""

    def __init__(self, options: SoakOptions, hardware_id: str) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from nav_msgs.srv import GetPlan
        from sensor_msgs.msg import JointState
        from std_srvs.srv import SetBool, Trigger
        from tendon_arm_interfaces.action import FollowTensionTrajectory
        from trajectory_msgs.msg import JointTrajectory

        from ..nodes import messages as m
        from ..nodes.action_client import SafeActionClient

        self.m = m
        # callbacks on a pool: the soak's own calls wait on futures from its main thread
        self._spun = SpunNode("tendon_arm_soak", namespace=options.namespace,
                              domain_id=options.domain_id, threads=3)
        self.node = n = self._spun.node
        self.lock = threading.Lock()
        self.violations: list[Violation] = []
        self.event = -1
        # tendon_states: stamps seen (for the recorder check) and the live checks
        self.stamps: list[float] = []
        self.latest: np.ndarray | None = None
        self.latest_at = 0.0
        # the authority to move: after a stop, motors only after an enable, tensions
        # beyond the pretension only after a new command
        self.enabled = True   # bringup's first start enables the motors (autostart)
        # an enable on its way: the driver may report its motors on (its diagnostics)
        # before its answer reaches the soak, which is authority enough
        self.enable_pending = False
        self.commanded = True
        self.stopped_at: float | None = None
        # a stop counts once the driver reports its motors off (it detects a fault a
        # link timeout and a diagnostics period after the soak injected it)
        self.confirmed = False
        self.min_since_stop: np.ndarray | None = None
        self.hardware_id = hardware_id  # this stack's driver (others may share the domain)
        self.last_dropped = ""
        self.stop_why = ""
        self.driver_starts: list[float] = [time.time()]  # its publisher is discovered anew
        self.sensor_fault_until = 0.0   # an injected load-cell reading is not a tension
        self.windows: list[dict] = []   # stop windows, re-checked on the bag
        # the driver's diagnostics, newest first fields
        self.diag: dict[str, tuple[int, str, dict[str, str]]] = {}
        self.diag_at = 0.0
        # every message's stamp with its link and control statuses: a detection is timed
        # by the first message that shows the fault, even when a loaded machine delivers
        # several at once
        self.diag_history: deque[tuple[float, tuple, tuple]] = deque(maxlen=4000)
        self.loop: list[tuple[float, float, float]] = []  # (t, period p50, jitter p99) ms
        self.executed = 0
        self.active_until = 0.0  # a command of the soak may run until then
        self.goal_while_off = False  # the last goal was sent with the motors off
        n.create_subscription(JointState, api.TENDON_STATES, self._on_state, m.RECORD_QOS)
        n.create_subscription(DiagnosticArray, api.DIAGNOSTICS, self._on_diag,
                              m.DIAGNOSTICS_QOS)
        n.create_subscription(JointTrajectory, api.EXECUTED_TRAJECTORY, self._on_executed,
                              m.PLAN_QOS)
        self.command_pub = n.create_publisher(JointState, api.TENSION_COMMAND, m.COMMAND_QOS)
        self.clients = {name: n.create_client(kind, name) for name, kind in (
            (api.ENABLE, SetBool), (api.ESTOP, Trigger), (api.RESET_FAULT, Trigger),
            (api.TARE, Trigger), (api.EXECUTE, Trigger), (api.MOCK_CLEAR_FAULTS, Trigger),
            (api.PLAN, GetPlan))}
        self.action = SafeActionClient(n, FollowTensionTrajectory, api.FOLLOW_TENSION_TRAJECTORY)
        self.Goal = FollowTensionTrajectory.Goal
        self.Result = FollowTensionTrajectory.Result
        self._params: dict[str, object] = {}
        self._spun.start()

    def close(self) -> None:
        self._spun.close()

    # ---------------------------------------------------------------- invariants
    def violate(self, invariant: str, detail: str) -> None:
        with self.lock:
            self.violations.append(Violation(time.time(), invariant, detail, self.event))
        print(f"soak: VIOLATION {invariant}: {detail}", file=sys.stderr, flush=True)

    def stop(self, why: str) -> None:
        """A stop the soak caused or saw: the authority to move is gone.  The motors must
        stay off until an enable (checked once the driver reports them off: it detects a
        fault a link timeout and a diagnostics period after the soak injected it); after
        the enable, no tension may rise beyond the pretension until a new command (a
        tension that changes while the motors are off is the arm's mechanics, not the
        driver: a freed motor, a relaxing tendon)."""
        with self.lock:
            if self.stopped_at is None:
                self.confirmed = False
                self.stop_why = why
            self.stopped_at = time.time()
            self.enabled = self.commanded = False

    def _confirm(self) -> None:
        """The driver reports its motors off (lock held)."""
        self.confirmed = True

    def granted_enable(self) -> None:
        with self.lock:
            self.enabled = True
            if not self.commanded and self.stopped_at is not None:
                self.min_since_stop = None if self.latest is None else self.latest.copy()
                self.windows.append({"from": time.time(), "to": None, "why": self.stop_why,
                                     "min": None if self.latest is None
                                     else self.latest.tolist()})

    def granted_command(self, until: float) -> None:
        """The soak sent a command that may move the arm until ``until`` (s, wall)."""
        with self.lock:
            self.active_until = max(self.active_until, until)
            if self.enabled:
                self.commanded = True
                self.stopped_at = None
                if self.windows and self.windows[-1]["to"] is None:
                    self.windows[-1]["to"] = time.time()

    def _on_state(self, msg) -> None:
        stamp = self.m.stamp_to_seconds(msg.header.stamp)
        try:
            # measured: a slack tendon reads around 0 N, below it by a tare's error
            effort = self.m.tensions_from_joint_state(msg, api.JOINT_NAMES,
                                                      negative_tolerance=20.0)
        except ValueError as exc:
            self.violate("malformed tendon_states", str(exc))
            return
        problem = None
        with self.lock:
            self.stamps.append(stamp)
            self.latest, self.latest_at = effort, time.time()
            sensor_fault = stamp < self.sensor_fault_until
            if not sensor_fault and effort.max() > ABORT_TENSION:
                problem = ("tension above the abort limit",
                           f"{effort.max():.1f} N on {api.JOINT_NAMES[int(effort.argmax())]}")
            window = self.windows[-1] if self.windows else None
            if window and window["to"] is None and stamp <= window["from"]:
                # stamped before the enable, delivered after it (a loaded machine delays
                # the soak's subscription by seconds): the motors were off; the tension
                # the enable found is the newest such reading
                window["min"] = effort.tolist()
                window = None
            if self.enabled and not self.commanded and not sensor_fault and window \
                    and window["to"] is None:
                settled = stamp - window["from"] > MOVE_SETTLE_S
                limit = np.full(9, PRETENSION + MOVE_SETTLED) if settled else \
                    _transient_limit(window["min"])
                over = effort > limit
                if over.any() and problem is None and not window.get("flagged"):
                    k = int(np.flatnonzero(over)[0])
                    window["flagged"] = True  # once per window
                    problem = ("unasked motion",
                               f"{api.JOINT_NAMES[k]} at {effort[k]:.1f} N "
                               f"{stamp - window['from']:.2f} s after an enable that followed "
                               f"{window['why']}, with no new command (limit {limit[k]:g} N)")
        if problem is not None:
            self.violate(*problem)

    def _on_diag(self, msg) -> None:
        now = time.time()
        problem, dropped = None, None
        mine = {s.name.removeprefix("tendon_arm driver: "): (
            s.level[0] if isinstance(s.level, bytes) else int(s.level), s.message,
            {kv.key: kv.value for kv in s.values})
            for s in msg.status if s.hardware_id == self.hardware_id}
        if "control" in mine:
            with self.lock:
                self.diag_history.append((self.m.stamp_to_seconds(msg.header.stamp),
                                          mine.get("link", (None, "", {})), mine["control"]))
        for name, (level, message, values) in mine.items():
            with self.lock:
                self.diag[name] = (level, message, values)
                self.diag_at = now
                if name == "control":
                    with contextlib.suppress(ValueError, KeyError):
                        self.loop.append((now, float(values["period_p50_ms"]),
                                          float(values["jitter_p99_ms"])))
                    motors = values.get("motors_on")
                    if motors == "False" and self.stopped_at is not None and not self.confirmed:
                        self._confirm()
                    if (motors == "True" and not (self.enabled or self.enable_pending)
                            and self.confirmed):
                        problem = ("motors on without an enable",
                                   f"after a stop ({self.stop_why}): control {message!r}")
                    if values.get("dropped", "") != self.last_dropped:
                        self.last_dropped = values.get("dropped", "")
                        if self.last_dropped and self.stopped_at is None and motors == "False":
                            dropped = self.last_dropped  # the driver stopped by itself
                    if (values.get("command") == "trajectory" and now > self.active_until + 1.0):
                        problem = ("a trajectory nobody sent is running",
                                   f"control {message!r}, dropped {values.get('dropped')!r}")
        if dropped is not None:
            self.stop(f"driver: {dropped}")
            with self.lock:
                self._confirm()
        if problem is not None:
            self.violate(*problem)

    def _on_executed(self, _msg) -> None:
        with self.lock:
            self.executed += 1

    # ---------------------------------------------------------------- reading
    def status(self, name: str) -> tuple[int | None, str, dict[str, str]]:
        with self.lock:
            return self.diag.get(name, (None, "", {}))

    def fresh_diag(self, after: float) -> bool:
        with self.lock:
            return self.diag_at > after

    def tension(self) -> np.ndarray | None:
        with self.lock:
            return None if self.latest is None else self.latest.copy()

    # ---------------------------------------------------------------- acting
    def call(self, name: str, request, timeout: float = 10.0):
        client = self.clients[name]
        if not client.wait_for_service(timeout_sec=timeout):
            return None
        future = client.call_async(request)
        if not _wait(future.done, timeout):
            return None
        return future.result()

    def trigger(self, name: str, timeout: float = 10.0):
        from std_srvs.srv import Trigger

        return self.call(name, Trigger.Request(), timeout)

    def enable(self, on: bool = True):
        from std_srvs.srv import SetBool

        with self.lock:
            self.enable_pending = on
        try:
            response = self.call(api.ENABLE, SetBool.Request(data=on))
            if on and response is not None and response.success:
                self.granted_enable()
        finally:
            with self.lock:
                self.enable_pending = False
        return response

    def publish_command(self, level: float) -> None:
        self.granted_command(time.time() + 5.0)
        self.command_pub.publish(self.m.joint_state_from_tensions(
            np.full(9, level), api.JOINT_NAMES, self.node.get_clock().now().to_msg()))

    def send_goal(self, points: list[tuple[float, list[float]]], tolerance: float = 0.0):
        """A FollowTensionTrajectory goal of (time_from_start, nine tensions) points;
        (goal handle or None, result future or None)."""
        from tendon_arm_interfaces.msg import TensionTolerance
        from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

        traj = JointTrajectory(header=self.m.header(self.node.get_clock().now().to_msg()),
                               joint_names=list(api.JOINT_NAMES))
        for t, tensions in points:
            traj.points.append(JointTrajectoryPoint(
                effort=[float(v) for v in tensions],
                time_from_start=self.m.seconds_to_duration(t)))
        goal = self.Goal(trajectory=traj)
        if tolerance > 0:
            goal.goal_tolerance = [TensionTolerance(name=n, tension=tolerance)
                                   for n in api.JOINT_NAMES]
        if not self.action.wait_for_server(timeout_sec=10.0):
            return None, None
        self.goal_while_off = self.status("control")[2].get("motors_on") != "True"
        self.granted_command(time.time() + points[-1][0] + 3.0)
        sent = self.action.send_goal_async(goal)
        if not _wait(sent.done, 10.0):
            self.violate("command lost", "the driver did not answer a goal within 10 s")
            return None, None
        handle = sent.result()
        return handle, handle.get_result_async() if handle.accepted else None

    def set_parameters(self, node: str, params: dict[str, object], timeout: float = 10.0):
        """Results (successful, reason) of setting ``node``'s parameters, or None."""
        from rclpy.parameter import Parameter
        from rclpy.parameter_client import AsyncParameterClient

        client = self._params.get(node) or AsyncParameterClient(self.node, node)
        self._params[node] = client
        if not client.wait_for_services(timeout_sec=timeout):
            return None
        future = client.set_parameters([Parameter(k, value=v) for k, v in params.items()])
        if not _wait(future.done, timeout):
            return None
        return future.result().results

    def get_parameters(self, node: str, names: list[str], timeout: float = 10.0):
        from rclpy.parameter import parameter_value_to_python
        from rclpy.parameter_client import AsyncParameterClient

        client = self._params.get(node) or AsyncParameterClient(self.node, node)
        self._params[node] = client
        if not client.wait_for_services(timeout_sec=timeout):
            return None
        future = client.get_parameters(names)
        if not _wait(future.done, timeout):
            return None
        return [parameter_value_to_python(v) for v in future.result().values]


def _wait(predicate, timeout: float, period: float = 0.01) -> bool:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(period)
    return True


# --------------------------------------------------------------------------- the run
@dataclass
class Outcome:
    """What became of one event."""

    index: int
    kind: str
    t: float
    result: str = ""
    detected_s: float | None = None
    recovered_s: float | None = None
    detail: str = ""


class Soak:
    def __init__(self, options: SoakOptions) -> None:
        self.options = options
        self.out = options.out
        self.out.mkdir(parents=True, exist_ok=True)
        self.log_dir = self.out / "logs"
        self.log_dir.mkdir(exist_ok=True)
        self.events = schedule(options)
        self.outcomes: list[Outcome] = []
        self.samples: list[tuple[float, str, int, float, float]] = []  # t, name, pid, MB, cpu s
        self.env = dict(os.environ)
        if options.domain_id is not None:
            self.env["ROS_DOMAIN_ID"] = str(options.domain_id)
        self.env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        self.env.setdefault("PYTHONUNBUFFERED", "1")
        self.stack: Stack | None = None
        self.recorder: subprocess.Popen | None = None
        self.obs: Observer | None = None
        self.rng = np.random.default_rng(options.seed)
        self._stop_sampling = threading.Event()
        self.skipped = 0  # scheduled events the duration left no time for
        self._supervise = threading.Lock()
        from ..model.factory import load_model

        self.model = load_model()

    # ---------------------------------------------------------------- helpers
    def log(self, text: str) -> None:
        print(f"soak: {text}", file=sys.stderr, flush=True)

    def supervise(self) -> None:
        with self._supervise:
            given_up = self.stack.supervise()
        if given_up:
            raise RuntimeError(f"bringup gave up on {given_up}")

    def wait(self, predicate, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while not predicate():
            self.supervise()
            if time.monotonic() > deadline:
                return False
            time.sleep(0.02)
        return True

    def mock(self, **faults) -> bool:
        results = self.obs.set_parameters(api.absolute(api.MOCK_HARDWARE_NODE,
                                                       self.options.namespace), faults)
        return bool(results) and all(r.successful for r in results)

    def device_pid(self) -> int | None:
        mock = self.stack.children.get("mock_hardware_node")
        if mock is None or mock.poll() is not None:
            return None
        with contextlib.suppress(OSError, ValueError):
            kids = Path(f"/proc/{mock.pid}/task/{mock.pid}/children").read_text().split()
            return int(kids[0]) if kids else None
        return None

    def detect(self, t0: float, signature) -> float | None:
        """Seconds from ``t0`` until the driver's /diagnostics showed
        ``signature(link, control)``, by the stamp the driver gave them; None if that is
        past the deadline, or if none came within DELIVERY_WAIT_S (a violation)."""
        stamps: list[float] = []

        def shown() -> bool:
            with self.obs.lock:
                history = list(self.obs.diag_history)
            for stamp, link, control in history:
                if stamp >= t0 and signature(link, control):
                    stamps.append(stamp)
                    return True
            return False
        if not self.wait(shown, DELIVERY_WAIT_S):
            return None
        detected = max(stamps[0] - t0, 0.0)
        return detected if detected <= DETECT_DEADLINE_S else None

    def motion(self, event: Event) -> tuple[object, object]:
        """A goal that moves the arm for the fault to strike (during_motion)."""
        t = float(event.args.get("seconds", 2.0))
        return self.obs.send_goal([(t, event.args["tensions"]), (t + 2.0, event.args["tensions"])])

    def expect_result(self, result, allowed: tuple[int, ...], what: str,
                      timeout: float = 20.0) -> int | None:
        """The goal's one result, whose code must be one ``allowed``; None if none."""
        if result is None:
            return None
        if self.obs.goal_while_off:  # the driver cannot run it: refused, with a reason
            allowed = (self.obs.Result.NOT_ENABLED, self.obs.Result.FAULTED,
                       self.obs.Result.LINK_LOST)
        if not self.wait(result.done, timeout):
            self.obs.violate("command lost", f"{what}: no result within {timeout:g} s")
            return None
        r = result.result().result
        if r.error_code not in allowed:
            self.obs.violate("command result unexplained",
                             f"{what}: code {r.error_code} ({r.error_string!r}); expected one "
                             f"of {allowed}")
        return r.error_code

    def recover(self, t_cleared: float) -> float | None:
        """As a user after a stop: wait for the link, reset_fault, enable, and prove it
        works (a probe goal that reaches its tensions); seconds from ``t_cleared``."""
        obs = self.obs
        for _attempt in range(4):
            since = time.time()
            if not self.wait(lambda t=since: obs.fresh_diag(t) and obs.status("link")[0] == 0,
                             20.0):
                continue
            control = obs.status("control")[2]
            if control.get("fault") or control.get("estop") == "True":
                self.wait(lambda: (r := obs.trigger(api.RESET_FAULT)) is not None and r.success,
                          10.0)
            enabled = obs.enable(True)
            if enabled is None or not enabled.success:
                time.sleep(0.3)
                continue
            time.sleep(1.2)  # enabled, no command: the pretension only (watched)
            _, result = obs.send_goal([(0.6, [6.0] * 9), (1.2, [6.0] * 9)], tolerance=2.0)
            code = None
            if result is not None and self.wait(result.done, 15.0):
                code = result.result().result.error_code
            if code == obs.Result.SUCCESSFUL:
                return time.time() - t_cleared
            time.sleep(0.3)
        obs.violate("no recovery", "the stack did not return to a working state (link, "
                    "reset_fault, enable and a probe goal, 4 attempts)")
        return None

    # ---------------------------------------------------------------- actions
    def execute(self, event: Event, out: Outcome) -> None:
        from geometry_msgs.msg import PoseStamped
        from nav_msgs.srv import GetPlan

        obs = self.obs
        goal = self.model.tip_pose(np.array(event.args["goal_tensions"])).position[0]
        request = GetPlan.Request()
        request.goal = PoseStamped(header=obs.m.header(obs.node.get_clock().now().to_msg()),
                                   pose=obs.m.pose(goal))
        planned = obs.call(api.PLAN, request, 30.0)
        if planned is None:
            out.result = "plan not answered (ik restarting?)"
            return
        if not planned.plan.poses:
            out.result = "plan refused (its reason on plan_status)"
            return
        before = obs.executed
        running = obs.status("control")[2].get("motors_on") == "True"
        obs.granted_command(time.time() + 15.0)
        answer = obs.trigger(api.EXECUTE, 20.0)
        if answer is None:
            out.result = "execute not answered"
            return
        if not running:  # the driver cannot run it: refused, and why
            if answer.success or "refused" not in answer.message:
                obs.violate("execute", f"with the motors off it answered {answer.success}: "
                            f"{answer.message}")
            out.result = "refused with the motors off"
            return
        if not answer.success:
            obs.violate("execute refused while the driver could run", answer.message)
            return
        if not self.wait(lambda: obs.executed > before, 5.0):
            obs.violate("command lost", "execute succeeded but no executed_trajectory")
        out.result = "executed"
        # it runs: the driver's command is a trajectory, then it holds the last point
        self.wait(lambda: obs.status("control")[2].get("command") == "holding", 20.0)

    def goal(self, event: Event, out: Outcome) -> None:
        _, result = self.motion(event)
        code = self.expect_result(result, (self.obs.Result.SUCCESSFUL,), "a goal")
        out.result = f"result {code}"

    def cancel(self, event: Event, out: Outcome) -> None:
        handle, result = self.obs.send_goal([(4.0, event.args["tensions"])])
        if handle is None or not handle.accepted:
            self.obs.violate("command lost", "a goal to cancel was not accepted")
            return
        time.sleep(event.args["delay"])
        handle.cancel_goal_async()
        self.expect_result(result, (self.obs.Result.SUCCESSFUL,), "a cancelled goal")
        if not self.wait(lambda: self.obs.status("control")[2].get("command") == "holding", 5):
            self.obs.violate("cancel did not hold", str(self.obs.status("control")))
        out.result = "cancelled, holding"

    def replace(self, event: Event, out: Outcome) -> None:
        _, first = self.obs.send_goal([(4.0, event.args["tensions"])])
        time.sleep(event.args["delay"])
        _, second = self.obs.send_goal([(1.0, [8.0] * 9), (1.5, [8.0] * 9)])
        self.expect_result(first, (self.obs.Result.REPLACED,), "a replaced goal")
        self.expect_result(second, (self.obs.Result.SUCCESSFUL,), "the replacing goal")
        out.result = "replaced"

    def command(self, event: Event, out: Outcome) -> None:
        self.obs.publish_command(event.args["level"])
        ok = self.wait(lambda: self.obs.status("control")[2].get("command") == "active", 5.0)
        stale = self.wait(lambda: self.obs.status("control")[2].get("command") == "stale", 10.0)
        if not (ok and stale):
            self.obs.violate("streamed command", f"active {ok}, then stale {stale}: "
                             f"{self.obs.status('control')}")
        out.result = "ran, then went stale"

    def estop(self, event: Event, out: Outcome) -> None:
        self.obs.stop("e-stop")
        t0 = time.time()
        response = self.obs.trigger(api.ESTOP)
        out.detected_s = self.detect(t0, lambda link, control: control[1] == "emergency stop")
        out.recovered_s = self.recover(time.time())
        out.result = "latched, reset, enabled" if response and response.success else "refused"

    def disable(self, event: Event, out: Outcome) -> None:
        self.obs.stop("disable")
        self.obs.enable(False)
        ok = self.wait(lambda: self.obs.status("control")[2].get("motors_on") == "False", 3.0)
        out.recovered_s = self.recover(time.time())
        out.result = "off, enabled again" if ok else "did not go off"
        if not ok:
            self.obs.violate("disable", str(self.obs.status("control")))

    def tare(self, event: Event, out: Outcome) -> None:
        obs = self.obs
        refused = obs.trigger(api.TARE)
        if refused is None or refused.success:
            obs.violate("tare with the motors on", "" if refused is None else refused.message)
        obs.stop("disable for a tare")
        obs.enable(False)
        self.wait(lambda: (t := obs.tension()) is not None and t.max() < 0.5, 4.0)
        done = obs.trigger(api.TARE, 10.0)
        out.result = "refused while on, tared while off" if done and done.success else \
            f"tare failed: {done.message if done else 'no answer'}"
        out.recovered_s = self.recover(time.time())

    _VALID = (("driver_node", {"command_timeout": 1.5}), ("driver_node", {"command_timeout": 1.0}),
              ("ik_node", {"speed": 0.12}), ("fk_node", {"stations_per_section": 25}),
              ("mock_hardware_node", {"marker_noise": 0.0005}))
    _INVALID = (("driver_node", {"tension_min": 400.0}), ("driver_node", {"kp": [1e-3] * 9}),
                ("ik_node", {"speed": -1.0}), ("fk_node", {"variant": "cosserat"}),
                ("mock_hardware_node", {"fault_drop_fraction": 2.0}))

    def param_valid(self, event: Event, out: Outcome) -> None:
        node, params = self._VALID[event.args["which"] % len(self._VALID)]
        full = api.absolute(node, self.options.namespace)
        results = self.obs.set_parameters(full, params)
        if results is None:
            out.result = f"{node} not answering (restarting?)"
            return
        read = self.obs.get_parameters(full, list(params))
        if not all(r.successful for r in results) or read != list(params.values()):
            self.obs.violate("a valid parameter refused",
                             f"{node} {params}: {[r.reason for r in results]}, reads {read}")
        out.result = f"{node} {params} set"

    def param_invalid(self, event: Event, out: Outcome) -> None:
        node, params = self._INVALID[event.args["which"] % len(self._INVALID)]
        full = api.absolute(node, self.options.namespace)
        before = self.obs.get_parameters(full, list(params))
        results = self.obs.set_parameters(full, params)
        if results is None or before is None:
            out.result = f"{node} not answering (restarting?)"
            return
        after = self.obs.get_parameters(full, list(params))
        if any(r.successful for r in results) or not all(r.reason for r in results) \
                or after != before:
            self.obs.violate("an invalid parameter accepted",
                             f"{node} {params}: {[(r.successful, r.reason) for r in results]}")
        out.result = f"{node} {params} refused: {results[0].reason[:60]}"

    # ---------------------------------------------------------------- faults
    def _strike(self, event: Event):
        """Start the motion the fault strikes during (if the event says so)."""
        if event.args.get("during_motion"):
            _, result = self.motion(event)
            time.sleep(event.args["delay"])
            return result
        return None

    def _link_fault(self, event: Event, out: Outcome, fault: dict, clear: dict,
                    words: tuple[str, ...]) -> None:
        result = self._strike(event)
        self.obs.stop(event.kind)
        t0 = time.time()
        self.mock(**fault)
        out.detected_s = self.detect(t0, lambda link, control: link[0] == 2
                                     and any(w in link[1] for w in words)
                                     and control[2].get("motors_on") == "False")
        time.sleep(max(event.args.get("hold", 0.5) - (time.time() - t0), 0.0))
        self.mock(**clear)
        self.expect_result(result, (self.obs.Result.LINK_LOST,), f"a goal during {event.kind}")
        out.recovered_s = self.recover(time.time())

    def fault_link_drop(self, event: Event, out: Outcome) -> None:
        self._link_fault(event, out, {"fault_drop_fraction": 1.0},
                         {"fault_drop_fraction": 0.0}, ("no reply",))

    def fault_corrupt(self, event: Event, out: Outcome) -> None:
        self._link_fault(event, out, {"fault_corrupt_fraction": 1.0},
                         {"fault_corrupt_fraction": 0.0}, ("corrupt reply",))

    def fault_truncated(self, event: Event, out: Outcome) -> None:
        self._link_fault(event, out, {"fault_truncate_fraction": 1.0},
                         {"fault_truncate_fraction": 0.0}, ("corrupt reply",))

    def fault_unplug(self, event: Event, out: Outcome) -> None:
        self._link_fault(event, out, {"fault_unplugged": True}, {"fault_unplugged": False},
                         ("vanished", "disconnected"))

    def fault_device_stall(self, event: Event, out: Outcome) -> None:
        result = self._strike(event)
        pid = self.device_pid()
        if pid is None:
            out.result = "no device process"
            return
        self.obs.stop("device stalled")
        t0 = time.time()
        os.kill(pid, signal.SIGSTOP)
        try:
            out.detected_s = self.detect(t0, lambda link, control: link[0] == 2
                                         and control[2].get("motors_on") == "False")
            time.sleep(max(event.args["hold"] - (time.time() - t0), 0.0))
        finally:
            os.kill(pid, signal.SIGCONT)
        self.expect_result(result, (self.obs.Result.LINK_LOST,), "a goal during a device stall")
        out.recovered_s = self.recover(time.time())

    def fault_stuck_motor(self, event: Event, out: Outcome) -> None:
        channel = event.args["channel"]
        self.mock(fault_stall_motor=channel)
        tensions = [6.0] * 9
        tensions[channel - 1] = 60.0  # the blocked motor is driven at full duty
        t0 = time.time()
        _, result = self.obs.send_goal([(0.5, tensions), (4.0, tensions)])
        out.detected_s = self.detect(t0, lambda link, control: control[0] == 2
                                     and "stalled" in control[1])
        self.obs.stop("stuck motor")
        self.mock(fault_stall_motor=0)
        self.expect_result(result, (self.obs.Result.FAULTED,), "a goal on a stuck motor")
        out.recovered_s = self.recover(time.time())

    def fault_load_cell_spike(self, event: Event, out: Outcome) -> None:
        result = self._strike(event)
        self.obs.stop("load-cell spike")
        t0 = time.time()
        with self.obs.lock:
            self.obs.sensor_fault_until = t0 + 5.0
        self.mock(fault_load_cell_spike=event.args["channel"])
        out.detected_s = self.detect(t0, lambda link, control: control[0] == 2
                                     and "abort limit" in control[1])
        self.expect_result(result, (self.obs.Result.FAULTED,), "a goal during a spike")
        self.wait(lambda: time.time() > t0 + 0.5, 1.0)
        out.recovered_s = self.recover(time.time())

    def fault_kill_node(self, event: Event, out: Outcome) -> None:
        name = event.args["node"]
        result = self._strike(event) if name in ("driver_node", "mock_hardware_node") else None
        proc = self.stack.children[name]
        restarts = self.stack.restarts.get(name, 0)
        if name in ("driver_node", "mock_hardware_node"):
            self.obs.stop(f"{name} killed")
        t0 = time.time()
        with contextlib.suppress(ProcessLookupError):
            proc.kill()
        ok = self.wait(lambda: self.stack.restarts.get(name, 0) > restarts, DETECT_DEADLINE_S
                       + RespawnPolicy(delay=0.5, max_delay=2.0).delay_after(restarts))
        out.detected_s = time.time() - t0 if ok else None
        if name == "driver_node":  # its goal died with it: no result ever comes
            result = None
            with self.obs.lock:
                self.obs.driver_starts.append(time.time())
        elif name == "mock_hardware_node":
            self.expect_result(result, (self.obs.Result.LINK_LOST,), "a goal as the mock died")
        if name in ("driver_node", "mock_hardware_node"):
            out.recovered_s = self.recover(time.time())
        else:
            node = api.absolute(name, self.options.namespace)
            back = self.wait(lambda: self.obs.get_parameters(node, ["use_sim_time"], 2.0)
                             is not None, RECOVER_DEADLINE_S)
            out.recovered_s = time.time() - t0 if back else None
            if not back:
                self.obs.violate("no recovery", f"{name} did not come back")
        out.result = f"{name} killed, respawned"

    # ---------------------------------------------------------------- sampling
    def _sample(self) -> None:
        while not self._stop_sampling.wait(self.options.sample_period):
            with contextlib.suppress(RuntimeError):
                self.supervise()
            pids = {n: p.pid for n, p in self.stack.children.items() if p.poll() is None}
            device = self.device_pid()
            if device:
                pids["simulated device"] = device
            if self.recorder is not None and self.recorder.poll() is None:
                pids["recorder"] = self.recorder.pid
            pids["soak"] = os.getpid()
            now = time.time()
            for name, pid in pids.items():
                with contextlib.suppress(OSError, ValueError, IndexError):
                    self.samples.append((now, name, pid, _rss_mb(pid), _cpu_s(pid)))

    # ---------------------------------------------------------------- run
    def run(self) -> dict:
        o = self.options
        (self.out / "events.json").write_text(json.dumps(
            {"seed": o.seed, "duration": o.duration, "events": [asdict(e) for e in self.events]},
            indent=1))
        self.log(f"{len(self.events)} events over {o.duration:g} s (seed {o.seed}); "
                 f"output in {self.out}")
        self.stack, self.recorder = start_stack(o, self.env, self.log_dir)
        started = time.time()
        failing_written = False
        try:
            self.obs = Observer(o, f"tendon_arm@{self.stack.config.pty_link}")
            if not self.wait(lambda: self.obs.status("control")[2].get("motors_on") == "True"
                             and self.obs.latest is not None, 90.0):
                raise RuntimeError(f"the stack did not come up; logs in {self.log_dir}")
            sampler = threading.Thread(target=self._sample, daemon=True)
            sampler.start()
            t_start = time.monotonic()
            for k, event in enumerate(self.events):
                covered = set(KINDS) <= {x.kind for x in self.outcomes} or not o.cover
                if time.monotonic() - t_start > o.duration and covered:  # events take time
                    self.skipped = len(self.events) - k
                    break
                while time.monotonic() - t_start < event.t:
                    self.supervise()
                    time.sleep(0.05)
                self.obs.event = k
                before = len(self.obs.violations)
                out = Outcome(k, event.kind, round(time.monotonic() - t_start, 2))
                self.log(f"[{k + 1}/{len(self.events)} {out.t:6.1f} s] {event.kind} "
                         f"{event.args if event.kind in FAULTS else ''}")
                handler = getattr(self, ("fault_" if event.kind in FAULTS else "") + event.kind)
                try:
                    handler(event, out)
                except Exception as exc:  # the soak's own failure is a finding too
                    self.obs.violate("soak error", f"{event.kind}: {type(exc).__name__}: {exc}")
                if event.kind in FAULTS and out.detected_s is None and "no device" not in \
                        out.result:
                    self.obs.violate("fault not reported",
                                     f"{event.kind} not on /diagnostics within "
                                     f"{DETECT_DEADLINE_S:g} s")
                self.outcomes.append(out)
                if len(self.obs.violations) > before and not failing_written:
                    failing_written = True
                    (self.out / "failing_events.json").write_text(json.dumps(
                        {"seed": o.seed, "duration": o.duration,
                         "events": [asdict(e) for e in self.events[:k + 1]]}, indent=1))
                    self.log(f"violation at event {k}: replay with tendon-arm soak --replay "
                             f"{self.out / 'failing_events.json'}")
                    if o.stop_at_violation:
                        break
            self.obs.event = len(self.events)
            time.sleep(1.0)
        finally:
            self._stop_sampling.set()
            ended = time.time()
            recorded = _stop_recorder(self.recorder)
            windows = list(self.obs.windows) if self.obs else []
            stamps = list(self.obs.stamps) if self.obs else []
            starts = list(self.obs.driver_starts) if self.obs else []
            if self.obs is not None:
                self.obs.close()
            codes = self.stack.stop()
        bag = check_bag(self.out / "bag", windows, stamps, recorded, started, ended, starts)
        for problem in bag["violations"]:
            self.obs.violations.append(Violation(ended, *problem, -1))
        report = self.report(started, ended, bag, codes)
        (self.out / "report.json").write_text(json.dumps(report, indent=1, default=str))
        # each process's memory and CPU as sampled, for a plot or a closer look
        (self.out / "processes.csv").write_text("t_s,process,pid,rss_mb,cpu_s\n" + "".join(
            f"{t - started:.2f},{name},{pid},{mb:.3f},{cpu:.3f}\n"
            for t, name, pid, mb, cpu in self.samples))
        (self.out / "report.md").write_text(report_markdown(report))
        return report

    def report(self, started: float, ended: float, bag: dict, codes: dict) -> dict:
        by_kind = Counter(o.kind for o in self.outcomes)
        faults = {}
        for kind in FAULTS:
            rows = [o for o in self.outcomes if o.kind == kind]
            det = [o.detected_s for o in rows if o.detected_s is not None]
            rec = [o.recovered_s for o in rows if o.recovered_s is not None]
            faults[kind] = {"injected": len(rows), "detected": len(det), "recovered": len(rec),
                            "detect_p50": _p(det, 50), "detect_p99": _p(det, 99),
                            "recover_p50": _p(rec, 50), "recover_p99": _p(rec, 99),
                            "how": SURVIVED[kind],
                            "nodes": dict(Counter(o.result.split()[0] for o in rows
                                                  if kind == "kill_node" and o.result))}
        memory = {}
        series: dict[tuple[str, int], list[tuple[float, float, float]]] = defaultdict(list)
        for t, name, pid, mb, cpu in self.samples:
            series[(name, pid)].append((t, mb, cpu))
        for (name, pid), rows in series.items():
            if len(rows) < 5:
                continue
            t = np.array([r[0] for r in rows])
            mb = np.array([r[1] for r in rows])
            cpu = np.array([r[2] for r in rows])
            keep = t >= t[0] + min(60.0, 0.2 * (t[-1] - t[0]))  # after the warm-up
            slope, err = _slope(t[keep], mb[keep])
            # a process that warms up and then holds shows a slope in its first half and
            # none in its second; a leak shows the same slope in both
            middle = t[keep][0] + 0.5 * (t[keep][-1] - t[keep][0]) if keep.any() else t[0]
            first, second = keep & (t <= middle), keep & (t > middle)
            halves = [_slope(t[h], mb[h])[0] * 3600 if h.sum() >= 5 else None
                      for h in (first, second)]
            entry = memory.get(name)
            if entry is None or entry["span_s"] < t[-1] - t[0]:
                memory[name] = {"pid": pid, "span_s": float(t[-1] - t[0]),
                                "rss_start_mb": float(mb[0]), "rss_end_mb": float(mb[-1]),
                                "slope_mb_per_h": slope * 3600, "slope_err_mb_per_h": err * 3600,
                                "slope_first_half_mb_per_h": halves[0],
                                "slope_second_half_mb_per_h": halves[1],
                                "cpu_pct": float(100 * (cpu[-1] - cpu[0]) / (t[-1] - t[0]))}
        loop = self.obs.loop if self.obs else []
        head = [j for t, _, j in loop if t < loop[0][0] + 120] if loop else []
        tail = [j for t, _, j in loop if t > loop[-1][0] - 120] if loop else []
        invariants = Counter(v.invariant for v in self.obs.violations)
        return {
            "seed": self.options.seed, "duration_s": ended - started,
            "events": len(self.outcomes), "events_by_kind": dict(by_kind),
            "events_skipped": self.skipped,
            "faults": faults, "violations": [asdict(v) for v in self.obs.violations],
            "violations_by_invariant": dict(invariants),
            "memory": memory,
            "loop": {"jitter_p99_start_ms": _p(head, 50), "jitter_p99_end_ms": _p(tail, 50),
                     "period_p50_ms": _p([p for _, p, _ in loop], 50), "samples": len(loop)},
            "recorder": bag["recorder"], "respawns": dict(self.stack.restarts),
            "exit_codes": codes, "outcomes": [asdict(o) for o in self.outcomes],
        }


#: how the stack survives each fault, as the soak checks it
SURVIVED = {
    "link_drop": "link ERROR 'no reply', motors off; link back, reset/enable, probe reached",
    "corrupt": "link ERROR 'corrupt reply', motors off; link back, enable, probe reached",
    "truncated": "link ERROR 'corrupt reply' (truncated frames), motors off; enable, probe",
    "device_stall": "link ERROR 'no reply' (device SIGSTOPped), watchdog on resume; enable",
    "stuck_motor": "control ERROR 'stalled', fault latched; reset_fault, enable, probe",
    "load_cell_spike": "control ERROR 'abort limit', fault latched; reset_fault, enable",
    "unplug": "link ERROR 'vanished', reconnect with backoff; enable, probe reached",
    "kill_node": "bringup respawns it; a driver/mock death stops the motors until enable",
}


def _transient_limit(at_enable) -> np.ndarray:
    """The highest tension the enable's transient may reach on each tendon: where it
    was at the enable (a tendon still wound from before the stop comes down from there),
    and the slack take-up's overshoot."""
    at = np.zeros(9) if at_enable is None else np.asarray(at_enable, dtype=float)
    return np.maximum(at + MOVE_SETTLED, MOVE_TRANSIENT)


def _p(values, q: float) -> float | None:
    return float(np.percentile(values, q)) if len(values) else None


def _slope(t: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """Least-squares slope of y(t) and its standard error."""
    if t.size < 3 or np.ptp(t) == 0:
        return 0.0, math.inf
    A = np.vstack([t - t.mean(), np.ones_like(t)]).T
    coef, res, *_ = np.linalg.lstsq(A, y, rcond=None)
    sigma2 = float(res[0]) / (t.size - 2) if res.size else 0.0
    return float(coef[0]), math.sqrt(sigma2 / float(np.sum((t - t.mean()) ** 2)))


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    raise ValueError("no VmRSS")


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _stop_recorder(proc: subprocess.Popen | None) -> dict[str, int]:
    """SIGINT the recorder (it closes its bag) and read the counts it says it wrote."""
    if proc is None:
        return {}
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    log = Path(proc.args[proc.args.index("--out") + 1]).parent / "logs" / "recorder.log"
    with contextlib.suppress(OSError, ValueError, IndexError):
        line = [ln for ln in log.read_text().splitlines() if "wrote " in ln][-1]
        return json.loads(line.split(": ", 1)[1])
    return {}


#: A subscriber discovers a new publisher in its own time; beyond this it is a loss.
DISCOVERY_LIMIT_S = 10.0


def recorder_coverage(bag_stamps: list[float], stamps: list[float], started: float,
                      ended: float, driver_starts: list[float] = ()
                      ) -> tuple[np.ndarray, list[float], list[float]]:
    """The tendon_states the soak received that the bag must hold, those it does not, and
    how late the recorder heard each driver.

    Each driver process (a respawn is a new publisher, discovered anew by every
    subscriber) is judged from the first sample the bag holds of it: before that the
    recorder had not discovered it yet (that delay is returned, and judged against
    :data:`DISCOVERY_LIMIT_S`); after it, every sample the soak received must be in the
    bag, up to the soak's last seconds (the recorder is stopped first)."""
    bag = np.sort(np.round(np.asarray(bag_stamps, dtype=float), 6))
    soak = np.round(np.asarray(stamps, dtype=float), 6)
    soak = soak[(soak > started) & (soak < ended - 5.0)]
    edges = sorted(t for t in driver_starts if t < ended) or [started]
    bounds = list(zip(edges, [*edges[1:], np.inf], strict=True))
    seen, late = [], []
    for begin, end in bounds:
        mine = soak[(soak >= begin) & (soak < end)]
        recorded = bag[(bag >= begin) & (bag < end)]
        if mine.size == 0:
            continue
        first = recorded[0] if recorded.size else np.inf
        delay = min(first, mine[-1]) - max(begin, started)
        if delay > DISCOVERY_LIMIT_S:
            late.append(float(delay))
        seen.append(mine[mine >= first])
    seen_all = np.concatenate(seen) if seen else np.empty(0)
    missing = seen_all[~np.isin(seen_all, bag)].tolist()
    return seen_all, missing, late


def check_bag(path: Path, windows: list[dict], stamps: list[float], recorded: dict[str, int],
              started: float, ended: float, driver_starts: list[float] = ()) -> dict:
    """The recorded bag, after the run: the recorder's counts, no tendon_states the soak
    received missing from it (but for the first seconds of a driver, whose publisher
    each subscriber discovers in its own time), and the stop windows' invariants on its
    samples."""
    from rosbags.highlevel import AnyReader

    from ..recordings import typestore

    topic = api.absolute(api.TENDON_STATES)
    violations: list[tuple[str, str]] = []
    bag_stamps, efforts, counts = [], [], Counter()
    try:
        with AnyReader([path], default_typestore=typestore()) as reader:
            for conn, _t, raw in reader.messages():
                counts[conn.topic] += 1
                if conn.topic == topic:
                    msg = reader.deserialize(raw, conn.msgtype)
                    bag_stamps.append(msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9)
                    efforts.append(np.asarray(msg.effort, dtype=float))
    except Exception as exc:  # an unreadable bag is a violation, with its reason
        violations.append(("recorder lost samples", f"the bag does not read: {exc}"))
        return {"violations": violations, "recorder": {"error": str(exc)}}
    if recorded and any(counts.get(t, 0) != n for t, n in recorded.items()):
        violations.append(("recorder lost samples",
                           f"it says it wrote {recorded}, the bag holds {dict(counts)}"))
    seen, missing, late = recorder_coverage(bag_stamps, stamps, started, ended, driver_starts)
    if late:
        violations.append(("recorder lost samples",
                           f"the recorder heard no tendon_states for {max(late):.1f} s after "
                           f"a driver started (limit {DISCOVERY_LIMIT_S:g} s)"))
    if missing:
        violations.append(("recorder lost samples",
                           f"{len(missing)} tendon_states the soak received are not in the "
                           f"bag (first at {missing[0]:.3f})"))
    t = np.array(bag_stamps)
    e = np.array(efforts).reshape(-1, 9)
    checked = 0
    for w in windows:
        inside = (t > w["from"]) & (t < (w["to"] or ended))
        if not inside.any():
            continue
        checked += 1
        rows, at = e[inside], t[inside] - w["from"]
        before = np.flatnonzero(t <= w["from"])  # the bag's reading the enable found
        found = e[before[-1]] if before.size else w["min"]
        limit = np.where((at > MOVE_SETTLE_S)[:, None], PRETENSION + MOVE_SETTLED,
                         _transient_limit(found)[None, :])
        over = (rows > limit).any(axis=1)
        if over.any() and "spike" not in w["why"]:
            k = int(np.flatnonzero(over)[0])
            violations.append(("unasked motion (bag)",
                               f"after an enable that followed {w['why']}: "
                               f"{rows[k].max():.1f} N {at[k]:.2f} s later"))
    return {"violations": violations,
            "recorder": {"bag_counts": dict(counts), "recorder_says": recorded,
                         "tendon_states_seen_by_soak": len(seen), "missing": len(missing),
                         "stop_windows_checked": checked}}


def report_markdown(r: dict) -> str:
    """The report table."""
    lines = [f"## soak: {r['duration_s']:.0f} s, seed {r['seed']}, {r['events']} events, "
             f"{len(r['violations'])} invariant violations", "",
             "| event | count |", "|---|---|"]
    lines += [f"| {k} | {r['events_by_kind'].get(k, 0)} |" for k in KINDS]

    def s(v):
        return "–" if v is None else f"{v:.2f}"
    lines += ["", "| fault | injected | detected | recovered | detect p50 / p99 (s) | "
              "recover p50 / p99 (s) | how it was survived |", "|---|---|---|---|---|---|---|"]
    for kind, f in r["faults"].items():
        how = f["how"] + (f" ({f['nodes']})" if f.get("nodes") else "")
        lines.append(f"| {kind} | {f['injected']} | {f['detected']} | {f['recovered']} | "
                     f"{s(f['detect_p50'])} / {s(f['detect_p99'])} | {s(f['recover_p50'])} / "
                     f"{s(f['recover_p99'])} | {how} |")
    lines += ["", "| invariant | violations |", "|---|---|"]
    for name in ("unasked motion", "unasked motion (bag)", "motors on without an enable",
                 "command lost", "command result unexplained", "a trajectory nobody sent is "
                 "running", "fault not reported", "tension above the abort limit",
                 "recorder lost samples", "no recovery"):
        lines.append(f"| {name} | {r['violations_by_invariant'].get(name, 0)} |")
    others = {k: v for k, v in r["violations_by_invariant"].items() if k not in
              {ln.split(" | ")[0][2:] for ln in lines}}
    lines += [f"| {k} | {v} |" for k, v in others.items()]
    lines += ["", "| process | lived (min) | RSS start → end (MB) | slope (MB/h) | "
              "slope, first / second half (MB/h) | CPU (% core) |",
              "|---|---|---|---|---|---|"]

    def slope(v):
        return "–" if v is None else f"{v:+.2f}"
    for name, m in sorted(r["memory"].items()):
        lines.append(f"| {name} | {m['span_s'] / 60:.1f} | {m['rss_start_mb']:.1f} → "
                     f"{m['rss_end_mb']:.1f} | {m['slope_mb_per_h']:+.2f} ± "
                     f"{m['slope_err_mb_per_h']:.2f} | "
                     f"{slope(m.get('slope_first_half_mb_per_h'))} / "
                     f"{slope(m.get('slope_second_half_mb_per_h'))} | {m['cpu_pct']:.1f} |")
    loop, rec = r["loop"], r["recorder"]
    lines += ["", f"Driver loop: period p50 {s(loop['period_p50_ms'])} ms; jitter p99 "
              f"{s(loop['jitter_p99_start_ms'])} ms over the first 2 min, "
              f"{s(loop['jitter_p99_end_ms'])} ms over the last 2 min "
              f"({loop['samples']} diagnostics).",
              f"Recorder: {rec}.", f"Respawns: {r['respawns']}."]
    if r["violations"]:
        lines += ["", "Violations:"] + [f"- event {v['event']}: {v['invariant']}: {v['detail']}"
                                        for v in r["violations"][:30]]
    return "\n".join(lines) + "\n"


def run_soak(options: SoakOptions) -> dict:
    return Soak(options).run()
