"""nodes/offload.py: the plain-thread timer the driver publishes its states with."""

from __future__ import annotations

import threading
import time

import pytest
from conftest import wait_for

from tendon_arm_ros.nodes.offload import PeriodicThread


def test_periodic_thread_runs_at_its_rate_survives_errors_and_stops():
    calls: list[float] = []
    errors: list[BaseException] = []

    def tick() -> None:
        calls.append(time.monotonic())
        if len(calls) == 3:
            raise RuntimeError("one bad publish")

    timer = PeriodicThread(0.01, tick, name="test", on_error=errors.append)
    try:
        assert wait_for(lambda: len(calls) >= 20, timeout=10.0)
    finally:
        timer.stop()
    assert [str(e) for e in errors] == ["one bad publish"]
    n = len(calls)
    time.sleep(0.05)
    assert len(calls) == n, "it kept calling after stop()"
    assert not any(t.name == "test" and t.is_alive() for t in threading.enumerate())
    timer.period_s = 0.02  # a live rate change is read by the loop (here: already stopped)
    with pytest.raises(ValueError, match="period_s must be > 0"):
        PeriodicThread(0.0, tick, name="bad")
