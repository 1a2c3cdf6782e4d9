"""Benchmark rows: every figure is measured beside a baseline in the same run."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass


@dataclass
class BenchRow:
    section: str
    name: str
    value: float
    unit: str
    baseline_name: str = ""
    baseline_value: float | None = None
    target: str = ""
    note: str = ""

    @property
    def ratio(self) -> float | None:
        """baseline / value for times (how many times faster), value / baseline for rates."""
        if self.baseline_value is None or self.value == 0:
            return None
        if self.unit.endswith("/s"):
            return self.value / self.baseline_value if self.baseline_value else None
        return self.baseline_value / self.value

    def to_dict(self) -> dict:
        d = asdict(self)
        d["ratio"] = self.ratio
        return d


def paired_median_times(baseline: Callable[[], object], candidate: Callable[[], object], *,
                        repeat: int = 10, warmup: int = 1) -> tuple[float, float]:
    """Median wall times (s) of two calls timed in alternation, so that a slow spell of
    a noisy machine falls on both sides of the ratio."""
    for _ in range(warmup):
        baseline()
        candidate()
    a, b = [], []
    for _ in range(repeat):
        for fn, samples in ((baseline, a), (candidate, b)):
            t0 = time.perf_counter()
            fn()
            samples.append(time.perf_counter() - t0)
    return statistics.median(a), statistics.median(b)


def process_cpu_seconds(pid: int) -> float:
    """User + system CPU seconds of a process and its threads so far (Linux /proc)."""
    import os

    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def median_time(fn: Callable[[], object], *, repeat: int = 200, warmup: int = 5) -> float:
    """Median wall time of one call, in seconds."""
    for _ in range(warmup):
        fn()
    samples = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - t0)
    return statistics.median(samples)
