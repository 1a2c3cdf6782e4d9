"""The rclpy half of the ``hardware`` section of ``tendon-arm bench``: mock + driver as
processes, measured (the decoder half is ``bench/hardware.py``)."""

from __future__ import annotations

import os
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from ... import interfaces as api
from ...hardware.driver import JOINT_NAMES
from ...hardware.realtime import make_thread_realtime
from ...nodes.bringup import StackConfig
from ...nodes.session import StackSession
from ..common import BenchRow

SECTION = "hardware"


def _bare_sleep_loop(rate: float, stop: threading.Event, periods: list[float],
                     priority: int) -> None:
    """Baseline: an empty loop on absolute deadlines, same rate and scheduling."""
    make_thread_realtime(priority)
    period = 1.0 / rate
    next_tick = last = time.monotonic()
    while not stop.is_set():
        next_tick += period
        time.sleep(max(0.0, next_tick - time.monotonic()))
        now = time.monotonic()
        periods.append(now - last)
        last = now


def _jitter(periods: np.ndarray, nominal: float) -> tuple[float, float, float]:
    j = np.abs(periods - nominal) * 1e3
    return float(np.percentile(j, 50)), float(np.percentile(j, 99)), float(j.max())


def loop_rows(duration: float = 8.0) -> list[BenchRow]:
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState

    from ...nodes import messages as msgs

    domain = 150 + os.getpid() % 80
    config = StackConfig(nodes=("mock_hardware_node", "driver_node"),
                         overrides={"driver_node": {"diagnostics_rate": 2.0}})
    with tempfile.TemporaryDirectory(prefix="tendon_arm_bench_") as logs, \
            StackSession(config, domain_id=domain, log_dir=Path(logs),
                         node_name="bench_hardware") as session:
        node = session.node
        lock = threading.Lock()
        states: list[float] = []
        echo: list[float] = []
        control: dict[str, str] = {}

        def on_state(_msg: JointState) -> None:
            with lock:
                states.append(time.monotonic())

        def on_diag(msg: DiagnosticArray) -> None:
            for s in msg.status:
                if s.name.endswith("control"):
                    with lock:
                        control.clear()
                        control.update({kv.key: kv.value for kv in s.values})

        def motors_on() -> bool:
            with lock:
                return control.get("motors_on") == "True"

        node.create_subscription(JointState, api.TENDON_STATES, on_state, msgs.STATE_QOS)
        node.create_subscription(DiagnosticArray, api.DIAGNOSTICS, on_diag, msgs.DIAGNOSTICS_QOS)
        qos = msgs.COMMAND_QOS
        # baseline for the latency: the same message, DDS only, into this process
        node.create_subscription(
            JointState, api.TENSION_COMMAND,
            lambda m: echo.append(time.time() - (m.header.stamp.sec
                                                 + m.header.stamp.nanosec * 1e-9)), qos)
        pub = node.create_publisher(JointState, api.TENSION_COMMAND, qos)
        session.wait(motors_on, 60.0, "the driver's motors on")
        stop = threading.Event()
        bare: list[float] = []
        baseline = threading.Thread(target=_bare_sleep_loop, args=(1000.0, stop, bare, 20),
                                    daemon=True)
        baseline.start()
        t_start = time.monotonic()
        with lock:
            n_before = len(states)
        k = 0
        while time.monotonic() - t_start < duration:
            msg = JointState()
            now = time.time()
            msg.header.stamp.sec, msg.header.stamp.nanosec = int(now), int((now % 1) * 1e9)
            msg.header.frame_id = api.FRAME_ID
            msg.name = list(JOINT_NAMES)
            msg.effort = [10.0 + 5.0 * np.sin(0.5 * k + i) for i in range(9)]
            pub.publish(msg)
            k += 1
            time.sleep(0.02)
        elapsed = time.monotonic() - t_start
        with lock:
            state_rate = (len(states) - n_before) / elapsed
        stop.set()
        baseline.join(timeout=2)
        time.sleep(0.6)  # one more diagnostics message covering the run
        with lock:
            c = dict(control)
    b50, b99, bmax = _jitter(np.array(bare[100:]), 1e-3)
    bare_rate = 1.0 / float(np.mean(bare[100:]))
    echo_ms = float(np.median(echo) * 1e3) if echo else float("nan")
    note = f"{duration:g} s run; driver window = last 2000 periods; {c.get('scheduling', '')}"
    return [
        BenchRow(SECTION, "driver loop rate (mock + driver)", float(c["loop_rate_hz"]), "ticks/s",
                 "bare sleep loop, same rate", bare_rate, "1000 Hz (floor 500)", note),
        BenchRow(SECTION, "driver loop period p50", float(c["period_p50_ms"]), "ms",
                 "bare sleep loop period p50", float(np.median(bare[100:]) * 1e3), "1.0 ms",
                 f"{c.get('skipped_states')} STATE frames answered only by a newer one"),
        BenchRow(SECTION, "driver period jitter p50", float(c["jitter_p50_ms"]), "ms",
                 "bare sleep loop p50", b50, "", note),
        BenchRow(SECTION, "driver period jitter p99", float(c["jitter_p99_ms"]), "ms",
                 "bare sleep loop p99", b99, "<= 0.5 ms", note),
        BenchRow(SECTION, "driver period jitter p99, the host's share", float(
            c["host_jitter_p99_ms"]), "ms", "bare sleep loop p99", b99, "<= 0.5 ms",
            "the period seen by the driver minus the device's own for the same STATEs "
            f"(their stamps); the simulated device's own jitter p99 "
            f"{c['device_jitter_p99_ms']} ms"),
        BenchRow(SECTION, "driver period jitter max", float(c["jitter_max_ms"]), "ms",
                 "bare sleep loop max", bmax, "", note),
        BenchRow(SECTION, "command-to-PWM latency p50 (stamp -> COMMAND frame)",
                 float(c["command_latency_wall_ms"]), "ms", "DDS pub -> sub, same message",
                 echo_ms, "", f"p99 {c.get('command_latency_wall_p99_ms')} ms; in the driver, "
                 f"callback -> COMMAND p50 {c.get('command_latency_ms')} ms"),
        BenchRow(SECTION, "device round trip p50 (STATE sent -> COMMAND back)",
                 float(c["round_trip_p50_ms"]), "ms", "one state period", 1.0, "< 1 period",
                 "measured by the simulated device's clock"),
        BenchRow(SECTION, "tendon_states publish rate", state_rate, "msgs/s",
                 "target rate", 100.0, ">= 100 Hz", "received over DDS by another process"),
    ]


def run(quick: bool = False) -> list[BenchRow]:
    return loop_rows(duration=3.0 if quick else 8.0)
