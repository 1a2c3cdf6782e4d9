"""The ``nodes`` section of ``tendon-arm bench``: the fk and ik nodes over DDS (rclpy).

* fk latency: JointState in → PoseStamped out, measured from the input stamp to
  the arrival of the tip pose whose stamp equals it, at 200 Hz input, with the fk
  node in its own process.  Same-run baselines: a plain echo node (JointState in →
  JointState out, same transport, no FK) and the bare FK call.
* plan latency: the ``plan`` service for a 150-point line (ik node in its own
  process), against the in-process ``solve_path`` of the same line and the paper's
  "10s of milliseconds" per point.
* idle CPU: each node's CPU with the stack up and at rest (the driver streaming its
  200 Hz states), and the three processes beside a real arm (driver, fk, ik) together,
  against two bare subscribers of the same stream in the same windows, one on a
  SingleThreadedExecutor and one on rclpy's MultiThreadedExecutor (what the ik node's
  own subscription cost before nodes/offload.py); three windows, the median.
* moving CPU: the same while a plan executes, with the fk node's tip and visuals
  subscribed.
* loop jitter: the driver's control-loop period jitter (its /diagnostics) with the
  stack as separate processes and composed in one process, while the ik node solves.
"""

from __future__ import annotations

import contextlib
import os
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tendon_arm_ros import interfaces as api
from tendon_arm_ros.bench.common import BenchRow, median_time, process_cpu_seconds

from ...nodes.bringup import Stack, StackConfig
from ...nodes.session import StackSession, child_env, stop_process

SECTION = "nodes"
#: The echo process republishes tendon_states here (the bare-DDS baseline).
ECHO_TOPIC = "tendon_states_echo"


def _bench_domain() -> int:
    return 150 + os.getpid() % 80


@dataclass
class LatencyStats:
    p50_ms: float
    p99_ms: float
    received: int
    sent: int
    duration_s: float

    @property
    def throughput(self) -> float:
        return self.received / self.duration_s


def _stamp_latency(session: StackSession, out_type, out_topic: str, duration: float,
                   rate: float, extra_subscriptions: tuple = ()) -> LatencyStats:
    """Publish stamped JointStates at ``rate``; time each reply carrying the same stamp."""
    from builtin_interfaces.msg import Time
    from sensor_msgs.msg import JointState

    from tendon_arm_ros.model.params import joint_names

    from ...nodes import messages as m

    node = session.node
    lock = threading.Lock()
    latencies: list[float] = []
    ready = threading.Event()

    def on_reply(msg) -> None:
        now = time.time()
        stamp = m.stamp_to_seconds(msg.header.stamp)
        ready.set()
        with lock:
            latencies.append(now - stamp)

    pub = node.create_publisher(JointState, api.TENDON_STATES, m.STATE_QOS)
    sub = node.create_subscription(out_type, out_topic, on_reply, m.STATE_QOS)
    # the other listeners (RViz) take the visuals as bytes: deserialising them here, on
    # the executor that times the replies, would add the measuring side's own work
    extras = [node.create_subscription(t, topic, lambda _msg: None, m.STATE_QOS, raw=True)
              for t, topic in extra_subscriptions]
    names = joint_names(3)
    rng = np.random.default_rng(0)

    def message():
        tensions = rng.uniform(0.0, 40.0, 9)
        t = time.time()
        stamp = Time(sec=int(t), nanosec=int((t % 1.0) * 1e9))
        return m.joint_state_from_tensions(tensions, names, stamp)

    # discovery and warm-up: until replies flow
    deadline = time.monotonic() + 30.0
    while not ready.is_set() and time.monotonic() < deadline:
        pub.publish(message())
        ready.wait(0.05)
    if not ready.is_set():
        raise RuntimeError(f"no reply on {out_topic} within 30 s")
    time.sleep(0.5)
    with lock:
        latencies.clear()
    # publish from a timer of the same single-threaded executor that receives the
    # replies: no second Python thread competes for the GIL on the measuring side
    sent = [0]

    def tick() -> None:
        pub.publish(message())
        sent[0] += 1

    start = time.perf_counter()
    timer = node.create_timer(1.0 / rate, tick)
    time.sleep(duration)
    timer.cancel()
    elapsed = time.perf_counter() - start
    node.destroy_timer(timer)
    time.sleep(0.2)  # the last replies
    sent = sent[0]
    with lock:
        lat = np.array(latencies) * 1e3
    node.destroy_subscription(sub)
    for s in extras:
        node.destroy_subscription(s)
    node.destroy_publisher(pub)
    return LatencyStats(p50_ms=float(np.percentile(lat, 50)), p99_ms=float(np.percentile(lat, 99)),
                        received=len(lat), sent=sent, duration_s=elapsed)


def fk_latency(duration: float = 10.0, rate: float = 200.0) -> list[BenchRow]:
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Path
    from sensor_msgs.msg import JointState
    from visualization_msgs.msg import MarkerArray

    from tendon_arm_ros.model.factory import load_model

    domain = _bench_domain()
    echo = _spawn_echo(domain)
    hop = _spawn_hop_listener(domain)
    try:
        with StackSession(StackConfig(nodes=("fk_node",)), domain_id=domain,
                          node_name="tendon_arm_bench") as session:
            echo_stats = _stamp_latency(session, JointState, ECHO_TOPIC, duration, rate)
            hop_p50, hop_p99 = _hop_result(hop)
            fk_stats = _stamp_latency(session, PoseStamped, api.TIP_POSE, duration, rate)
            full_stats = _stamp_latency(session, PoseStamped, api.TIP_POSE, duration, rate,
                                        ((Path, api.BACKBONE),
                                         (MarkerArray, api.BACKBONE_MARKERS)))
    finally:
        stop_process(echo)
        stop_process(hop)
    model = load_model()
    t = np.linspace(0, 40, 9)
    fk_call_ms = median_time(lambda: model.tip_pose(t), repeat=500) * 1e3
    target = "p99 <= 2 ms at 200 Hz"
    note = f"{rate:.0f} Hz input for {duration:.0f} s, fk node in its own process"
    rows = [
        BenchRow(SECTION, "fk node latency p50 (JointState -> tip_pose)", fk_stats.p50_ms, "ms",
                 "echo node round trip p50", echo_stats.p50_ms, "", note),
        BenchRow(SECTION, "fk node latency p99 (JointState -> tip_pose)", fk_stats.p99_ms, "ms",
                 "echo node round trip p99", echo_stats.p99_ms, target, note),
        BenchRow(SECTION, "one DDS hop p99 (JointState -> a subscriber's callback)", hop_p99,
                 "ms", "echo node round trip p99", echo_stats.p99_ms, "",
                 f"a bare subscriber in a process of its own, timed one way by the stamp "
                 f"(p50 {hop_p50:.3f} ms), the same messages as the echo's; a round trip is "
                 "two hops"),
        BenchRow(SECTION, "fk node latency p50, Path+MarkerArray subscribed", full_stats.p50_ms,
                 "ms", "echo node round trip p50", echo_stats.p50_ms,
                 "within 1.5x the echo node (ratio >= 0.67)",
                 "visuals on their own timer and callback group; "
                 f"{full_stats.received} of {full_stats.sent} tip poses answered"),
        BenchRow(SECTION, "fk node latency p99, Path+MarkerArray subscribed", full_stats.p99_ms,
                 "ms", "echo node round trip p99", echo_stats.p99_ms, target,
                 "RViz-like load: backbone Path (61 poses) and markers also published"),
        BenchRow(SECTION, "fk node throughput (tip poses out)", fk_stats.throughput, "msg/s",
                 "JointStates in", fk_stats.sent / fk_stats.duration_s, ">= 200 msg/s",
                 f"{fk_stats.received} of {fk_stats.sent} answered"),
        BenchRow(SECTION, "fk node latency p50 vs the bare FK call", fk_stats.p50_ms, "ms",
                 "model.tip_pose (in process)", fk_call_ms, "",
                 "ratio = share of the latency that is the mechanics"),
    ]
    return rows


def _spawn_echo(domain: int):
    import subprocess

    code = ("import sys; from tendon_arm_ros.bench.ros.nodes import echo_main; "
            "sys.exit(echo_main())")
    return subprocess.Popen([sys.executable, "-c", code], env=child_env(domain))


def _spin_until_stopped(node, *also) -> None:
    """Spin ``node`` (bounded waits, as nodes/run.py does) until SIGINT or shutdown, then
    destroy ``also`` and the node and shut rclpy down."""
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    from ...nodes.run import SHUTDOWN_POLL_S

    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        while executor.context.ok():
            executor.spin_once(timeout_sec=SHUTDOWN_POLL_S)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        executor.shutdown()
        for thing in also:
            thing.destroy()
        node.destroy_node()
        rclpy.try_shutdown()


def _spawn_hop_listener(domain: int):
    import subprocess

    code = ("import sys; from tendon_arm_ros.bench.ros.nodes import hop_listener_main; "
            "sys.exit(hop_listener_main())")
    return subprocess.Popen([sys.executable, "-c", code], env=child_env(domain),
                            stdout=subprocess.PIPE, text=True)


def _hop_result(proc) -> tuple[float, float]:
    """Stop the hop listener; its one-way latency p50 and p99 (ms) of what it got."""
    stop_process(proc)
    out = proc.stdout.read().split()
    if len(out) < 2:
        raise RuntimeError(f"the hop listener reported nothing (exit {proc.returncode})")
    return float(out[-2]), float(out[-1])


def hop_listener_main() -> int:
    """A bare subscriber of ``tendon_states`` on a SingleThreadedExecutor that times each
    message one way (its callback's wall time minus the stamp); on SIGINT it prints the
    p50 and p99 in ms."""
    import rclpy
    from sensor_msgs.msg import JointState

    from ...nodes import messages as m

    rclpy.init()
    node = rclpy.create_node("hop_listener", namespace=api.NAMESPACE)
    latencies: list[float] = []
    node.create_subscription(
        JointState, api.TENDON_STATES,
        lambda msg: latencies.append(time.time() - m.stamp_to_seconds(msg.header.stamp)),
        m.STATE_QOS)
    _spin_until_stopped(node)
    lat = np.array(latencies[len(latencies) // 10:]) * 1e3  # after the warm-up
    if lat.size:
        print(f"{np.percentile(lat, 50):.4f} {np.percentile(lat, 99):.4f}", flush=True)
    return 0


def echo_main() -> int:
    """A plain node that republishes ``tendon_states`` as ``tendon_states_echo``."""
    import rclpy
    from sensor_msgs.msg import JointState

    from ...nodes import messages as m

    rclpy.init()
    node = rclpy.create_node("echo", namespace=api.NAMESPACE)
    pub = node.create_publisher(JointState, ECHO_TOPIC, m.STATE_QOS)
    node.create_subscription(JointState, api.TENDON_STATES, pub.publish, m.STATE_QOS)
    _spin_until_stopped(node)
    return 0


def subscriber_main(executor: str) -> int:
    """A bare subscriber of ``tendon_states`` spun by a ``single`` or ``multi`` (4 threads)
    executor, or ``waited`` on a wait set of its own (offload.WaitedSubscription, as the
    fk node takes its states): the idle-CPU benchmark's baselines."""
    import rclpy
    from rclpy.executors import (
        ExternalShutdownException,
        MultiThreadedExecutor,
        SingleThreadedExecutor,
    )
    from sensor_msgs.msg import JointState

    from ...nodes import messages as m

    rclpy.init()
    node = rclpy.create_node(f"bare_subscriber_{executor}", namespace=api.NAMESPACE)
    if executor == "waited":
        from ...nodes.offload import WaitedSubscription

        _spin_until_stopped(node, WaitedSubscription(
            node, "tendon_states", JointState, api.TENDON_STATES, lambda _msg: None,
            m.STATE_QOS))
        return 0
    node.create_subscription(JointState, api.TENDON_STATES, lambda _msg: None, m.STATE_QOS)
    spinner = MultiThreadedExecutor(num_threads=4) if executor == "multi" \
        else SingleThreadedExecutor()
    spinner.add_node(node)
    try:
        spinner.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        spinner.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


#: the processes that run beside a real arm (the mock and its device stand in for it)
HOST_NODES = ("driver_node", "fk_node", "ik_node")


def _sample_cpu(pids: dict[str, int], duration: float, repeats: int) -> dict[str, list[float]]:
    """% of one core of each process over ``repeats`` consecutive windows of
    ``duration`` s (the same windows for all: a noisy spell of the machine falls on the
    baseline too)."""
    out: dict[str, list[float]] = {name: [] for name in pids}
    for _ in range(repeats):
        start = {name: process_cpu_seconds(pid) for name, pid in pids.items()}
        t0 = time.monotonic()
        time.sleep(duration)
        elapsed = time.monotonic() - t0
        for name, pid in pids.items():
            out[name].append(100.0 * (process_cpu_seconds(pid) - start[name]) / elapsed)
    return out


def _stack_pids(stack: Stack) -> dict[str, int]:
    pids = {name: proc.pid for name, proc in stack.children.items()}
    mock = pids.get("mock_hardware_node")
    if mock is not None:  # its simulated device runs in a process of its own
        with contextlib.suppress(OSError, ValueError):
            kids = Path(f"/proc/{mock}/task/{mock}/children").read_text().split()
            if kids:
                pids["simulated device"] = int(kids[0])
    return pids


def _bare_subscribers(env: dict[str, str], kinds: tuple[str, ...]) -> dict[str, object]:
    import subprocess

    code = ("import sys; from tendon_arm_ros.bench.ros.nodes import subscriber_main; "
            "sys.exit(subscriber_main(sys.argv[1]))")
    return {kind: subprocess.Popen([sys.executable, "-c", code, kind], env=env)
            for kind in kinds}


def _cpu_rows(label: str, pct: dict[str, list[float]], note: str, total_target: str,
              driver_target: str) -> list[BenchRow]:
    """Per process (median of the windows) and the host processes together, each against
    the bare subscriber of the same windows."""
    med = {name: float(np.median(v)) for name, v in pct.items()}
    spread = {name: f"{min(v):.1f}-{max(v):.1f}" for name, v in pct.items()}
    base, windows = med["bare single"], len(pct["bare single"])
    baseline = "bare subscriber, SingleThreadedExecutor"
    rows = [BenchRow(SECTION, f"{label} CPU, {name}", med[name], "% core", baseline, base,
                     driver_target if name == "driver_node" else "",
                     f"{note}; median of {windows} windows ({spread[name]}), bare "
                     f"{spread['bare single']}")
            for name in (*HOST_NODES, "mock_hardware_node", "simulated device") if name in med]
    together = [sum(pct[n][k] for n in HOST_NODES) for k in range(windows)]
    rows.append(BenchRow(SECTION, f"{label} CPU, driver + fk + ik together",
                         float(np.median(together)), "% core", baseline, base, total_target,
                         f"{note}; the three processes beside a real arm; median of "
                         f"{windows} windows ({min(together):.1f}-{max(together):.1f})"))
    return rows


def idle_cpu(duration: float = 10.0, repeats: int = 3) -> list[BenchRow]:
    """The stack at rest (mock, driver, fk, ik; nothing commanded, nobody listening to the
    fk node) and the two bare subscribers: % of a core each, over ``repeats`` windows of
    ``duration`` s after they have all started."""
    from ..hardware import link_floor_cpu

    # before the stack, whose own simulated device would share the cores with this one
    floor = link_floor_cpu(duration, repeats)
    domain = _bench_domain()
    env = child_env(domain)
    stack = Stack(StackConfig(overrides={"mock_hardware_node": {"shape_rate": 50.0,
                                                                "marker_rate": 100.0},
                                         "driver_node": {"link_timeout": 0.15}}), env=env)
    bare = {}
    try:
        stack.start()
        bare = _bare_subscribers(env, ("single", "multi", "waited"))
        time.sleep(6.0)  # every node up, discovered, streaming
        pids = _stack_pids(stack)
        pids.update({f"bare {k}": proc.pid for k, proc in bare.items()})
        pct = _sample_cpu(pids, duration, repeats)
    finally:
        for proc in bare.values():
            stop_process(proc)
        stack.stop()
    rows = _cpu_rows("idle", pct, "stack at rest, tendon_states at 200 Hz; % of one core",
                     "<= 35 % together (issue 26)", "<= 15 % (issue 26)")
    rows.append(BenchRow(SECTION, "idle CPU, bare subscriber on MultiThreadedExecutor",
                         float(np.median(pct["bare multi"])), "% core",
                         "bare subscriber, SingleThreadedExecutor",
                         float(np.median(pct["bare single"])), "",
                         "the same subscription, rclpy's executors"))
    rows.append(BenchRow(SECTION, "idle CPU, bare subscriber on a wait set of its own",
                         float(np.median(pct["bare waited"])), "% core",
                         "bare subscriber, SingleThreadedExecutor",
                         float(np.median(pct["bare single"])), "",
                         "offload.WaitedSubscription, as the fk node takes its states: no "
                         "executor"))
    rows.append(BenchRow(SECTION, "idle CPU, driver_node vs the bare 1 kHz link",
                         float(np.median(pct["driver_node"])), "% core",
                         "a bare loop answering each STATE (select, read, write)",
                         float(np.median(floor)), "",
                         "the link's own cost to a Python thread on this host (a pty to the "
                         f"simulated device; windows {min(floor):.1f}-{max(floor):.1f}), "
                         "measured before the stack: the rest is the driver's tick, its "
                         "tendon_states and DDS"))
    return rows


#: the motion of the moving benchmark: from the straight arm to this tip, slowly
MOVING_GOAL = (0.15, 0.10, -1.30)
MOVING_SPEED = 0.0075  # m/s: the 0.21 m line lasts ~28 s


def moving_cpu(duration: float = 7.0, repeats: int = 3) -> list[BenchRow]:
    """The stack while a plan executes (the driver running a trajectory, the fk node's
    tip and visuals listened to as by RViz, the mock moving): % of a core of each
    process over ``repeats`` windows of ``duration`` s inside a ~28 s motion (one
    window of a process spread by 8 points of a core between runs)."""
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Path as PathMsg
    from nav_msgs.srv import GetPlan
    from std_srvs.srv import Trigger
    from visualization_msgs.msg import MarkerArray

    from ...nodes import messages as m

    domain = _bench_domain()
    env = child_env(domain)
    stack = Stack(StackConfig(overrides={"driver_node": {"link_timeout": 0.15},
                                         "ik_node": {"speed": MOVING_SPEED}}), env=env)
    session, bare = None, {}
    try:
        stack.start()
        bare = _bare_subscribers(env, ("single",))
        session = StackSession(domain_id=domain, node_name="tendon_arm_bench")
        session.start()
        node = session.node
        for msg_type, topic in ((PoseStamped, api.TIP_POSE), (PathMsg, api.BACKBONE),
                                (MarkerArray, api.BACKBONE_MARKERS)):
            node.create_subscription(msg_type, topic, lambda _msg: None, m.STATE_QOS)
        plan = node.create_client(GetPlan, api.PLAN)
        execute = node.create_client(Trigger, api.EXECUTE)
        if not (plan.wait_for_service(timeout_sec=30) and execute.wait_for_service(30)):
            raise RuntimeError("the ik node's services did not appear within 30 s")
        time.sleep(4.0)  # the driver streaming, the ik node seeing its states
        request = GetPlan.Request()
        request.goal = PoseStamped(header=m.header(node.get_clock().now().to_msg()),
                                   pose=m.pose(np.array(MOVING_GOAL)))
        planned = _call(plan, request, 60.0)
        if not planned.plan.poses:
            raise RuntimeError("the moving benchmark's plan failed")
        done = _call(execute, Trigger.Request(), 30.0)
        if not done.success:
            raise RuntimeError(f"execute failed: {done.message}")
        time.sleep(2.0)  # the ramp to the first waypoint
        pids = _stack_pids(stack)
        pids["bare single"] = bare["single"].pid
        pct = _sample_cpu(pids, duration, repeats)
    finally:
        if session is not None:
            session.close()
        for proc in bare.values():
            stop_process(proc)
        stack.stop()
    return _cpu_rows("moving", pct, "a plan executing (the driver on a trajectory, tip "
                     "and visuals subscribed, the mock moving); % of one core",
                     "<= 60 % together (issue 26)", "")


def _call(client, request, timeout: float):
    future = client.call_async(request)
    deadline = time.monotonic() + timeout
    while not future.done():
        if time.monotonic() > deadline:
            raise RuntimeError(f"{client.srv_name} did not answer within {timeout:g} s")
        time.sleep(0.01)
    return future.result()


def plan_latency(repeat: int = 10) -> list[BenchRow]:
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.srv import GetPlan

    from tendon_arm_ros.model.arm_file import load_arm
    from tendon_arm_ros.model.ik import IKSolver
    from tendon_arm_ros.model.task_paths import straight_line

    from ...nodes import messages as m

    start, goal = (-0.05, 0.4, -1.0), (0.1, 0.2, -1.05)
    domain = _bench_domain()
    samples = []
    with StackSession(StackConfig(nodes=("ik_node",)), domain_id=domain,
                      node_name="tendon_arm_bench") as session:
        client = session.node.create_client(GetPlan, api.PLAN)
        if not client.wait_for_service(timeout_sec=30):
            raise RuntimeError("the ik node's plan service did not appear within 30 s")
        req = GetPlan.Request()
        req.start = PoseStamped(header=m.header(session.node.get_clock().now().to_msg()),
                                pose=m.pose(np.array(start)))
        req.goal = PoseStamped(header=req.start.header, pose=m.pose(np.array(goal)))
        for k in range(repeat + 1):
            t0 = time.perf_counter()
            future = client.call_async(req)
            while not future.done():
                time.sleep(0.0005)
            dt = time.perf_counter() - t0
            if len(future.result().plan.poses) != 150:
                raise RuntimeError("the benchmark plan failed")
            if k:  # the first call warms up caches and the service connection
                samples.append(dt)
    solver = IKSolver(load_arm())
    line = straight_line(start, goal, 150)
    direct = median_time(lambda: solver.solve_path(line), repeat=max(3, repeat // 2), warmup=1)
    in_process = _plan_callback_time(req, repeat)
    service = float(np.median(samples))
    paper_s = 150 * 0.010  # "10s of milliseconds" per point, read at its lowest: 10 ms
    return [
        BenchRow(SECTION, "plan service, 150 waypoints (median)", service * 1e3, "ms",
                 "paper: 10 ms/point x 150", paper_s * 1e3, "<= 150 ms",
                 f"{service / 150 * 1e3:.2f} ms per waypoint, ik node in its own process"),
        BenchRow(SECTION, "plan service vs in-process solve_path", service * 1e3, "ms",
                 "IKSolver.solve_path (same line)", direct * 1e3, "",
                 "ratio < 1: the share of the service time that is the solve"),
        BenchRow(SECTION, "plan service over DDS vs the same plan in process", service * 1e3,
                 "ms", "the ik node's plan callback, called directly", in_process * 1e3,
                 "within 1.5x (ratio >= 0.67)",
                 "in process: solve, time-parameterise, build and publish the messages"),
    ]


def _plan_callback_time(request, repeat: int) -> float:
    """Median seconds of the ik node's ``plan`` callback called in this process (its
    own context and domain): the plan without DDS between client and node."""
    import rclpy
    from nav_msgs.srv import GetPlan
    from rclpy.context import Context

    from ...nodes.ik_node import IkNode

    context = Context()
    rclpy.init(context=context, domain_id=_bench_domain())
    node = IkNode(context=context)
    try:
        return median_time(lambda: node._on_plan(request, GetPlan.Response()),
                           repeat=repeat, warmup=2)
    finally:
        node.destroy_node()
        rclpy.shutdown(context=context)


def loop_jitter(compose: bool, duration: float = 10.0) -> dict[str, float]:
    """The driver's loop jitter (its /diagnostics) while the ik node solves the helix.

    ``compose``: the whole stack in one process (bringup --compose) instead of one
    process per node.  Returns the last diagnostics' loop figures.
    """
    import subprocess

    from diagnostic_msgs.msg import DiagnosticArray
    from nav_msgs.msg import Path

    from tendon_arm_ros.model.task_paths import paper_helix

    from ...nodes import messages as m

    domain = _bench_domain()
    cmd = [sys.executable, "-c", "import sys; from tendon_arm_ros.nodes.bringup import main; "
           "sys.exit(main())"] + (["--compose"] if compose else [])
    proc = subprocess.Popen(cmd, env=child_env(domain), stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    lock = threading.Lock()
    latest: dict[str, float] = {}
    plans = []

    def on_diag(msg: DiagnosticArray) -> None:
        for st in msg.status:
            values = {kv.key: kv.value for kv in st.values}
            if "jitter_p99_ms" in values:
                with lock:
                    latest.clear()
                    latest.update({k: float(v) for k, v in values.items()
                                   if k.endswith(("_ms", "_hz"))})

    def diagnosed() -> bool:
        with lock:
            return latest.get("loop_rate_hz", 0) > 0

    try:
        # the stack is bringup's (one process per node, or composed); the session joins it
        with StackSession(domain_id=domain, node_name="tendon_arm_bench") as session:
            session.node.create_subscription(DiagnosticArray, api.DIAGNOSTICS, on_diag,
                                             m.DIAGNOSTICS_QOS)
            session.node.create_subscription(Path, api.PLANNED_PATH, plans.append,
                                             m.PLAN_QOS)
            pub = session.node.create_publisher(Path, api.PATH_REQUEST, m.COMMAND_QOS)
            session.wait(diagnosed, 60.0, "the driver's diagnostics")
            helix = m.path_from_positions(paper_helix(150), None,
                                          session.node.get_clock().now().to_msg())
            # keep the ik node busy for the whole window; the driver's stats cover the
            # last 2000 periods (2 s at 1 kHz)
            end = time.monotonic() + duration
            while time.monotonic() < end:
                n = len(plans)
                pub.publish(helix)
                while len(plans) == n and time.monotonic() < end + 30:
                    time.sleep(0.05)
            with lock:
                return dict(latest)
    finally:
        stop_process(proc)


def loop_jitter_rows(duration: float = 8.0) -> list[BenchRow]:
    """The driver's loop with the stack as processes vs composed, the ik node solving."""
    separate = loop_jitter(False, duration)
    composed = loop_jitter(True, duration)
    note = "bringup vs bringup --compose, ik node solving the helix throughout"
    return [
        BenchRow(SECTION, "driver loop jitter p99, one process per node", separate[
            "jitter_p99_ms"], "ms", "bringup --compose (one process)", composed["jitter_p99_ms"],
            "p99 <= 0.5 ms (issue 3)", note),
        BenchRow(SECTION, "driver loop jitter p99 by the device's clock, one process per "
                 "node", separate["host_jitter_p99_ms"], "ms", "bringup --compose (one process)",
                 composed["host_jitter_p99_ms"], "p99 <= 0.5 ms (issue 3)",
                 f"{note}; the period seen by the driver minus the device's own period for "
                 "the same STATEs (their timestamps): the host's share; the simulated "
                 f"device's own jitter p99 {separate['device_jitter_p99_ms']:.3f} ms "
                 f"(composed {composed['device_jitter_p99_ms']:.3f})"),
        BenchRow(SECTION, "driver loop rate, one process per node", separate["loop_rate_hz"],
                 "loops/s", "bringup --compose (one process)", composed["loop_rate_hz"],
                 "1 kHz (floor 500 Hz)", note),
    ]


def run(quick: bool = False) -> list[BenchRow]:
    """Every row of the section, each with a same-run baseline."""
    rows = fk_latency(duration=2.0 if quick else 10.0, rate=200.0)
    rows += plan_latency(repeat=3 if quick else 10)
    rows += idle_cpu(duration=3.0 if quick else 10.0, repeats=1 if quick else 3)
    rows += moving_cpu(duration=4.0, repeats=1) if quick else moving_cpu()
    if not quick:  # two stacks of four processes, ~40 s
        rows += loop_jitter_rows()
    return rows
