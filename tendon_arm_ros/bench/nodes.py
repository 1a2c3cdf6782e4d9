"""Node benchmarks over DDS: fk latency and throughput at 200 Hz, plan service latency,
and the driver's loop jitter with the stack as processes vs composed.

The rclpy code lives in ``tendon_arm_ros/nodes/bench_nodes.py`` and is imported
here only when the section runs.  Every row has a same-run baseline.
"""

from __future__ import annotations

from .common import BenchRow

SECTION = "nodes"


def run(quick: bool = False) -> list[BenchRow]:
    from tendon_arm_ros.nodes import bench_nodes

    rows = bench_nodes.fk_latency(duration=2.0 if quick else 10.0, rate=200.0)
    rows += bench_nodes.plan_latency(repeat=3 if quick else 10)
    if not quick:  # two stacks of four processes, ~40 s
        rows += bench_nodes.loop_jitter_rows()
    return rows
