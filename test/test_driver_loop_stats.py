"""The control loop's statistics (its /diagnostics): the period jitter split by the
device's clock into the device's own and the host's share.

Lockstep (test/lockstep.py) puts the device's ticks and the loop's passes at times the
test chooses, so each share is known exactly.
"""

from __future__ import annotations

import threading

import numpy as np
import pytest
from lockstep import Lockstep

LATE = 0.0004  # s


@pytest.fixture
def rig(tmp_path):
    r = Lockstep(tmp_path)
    r.core.set_enabled(True)
    r.run(0.3)
    yield r
    r.close()


def _alternate(rig: Lockstep, n: int, **late: float) -> None:
    """``n`` periods, every second one late by the given amounts."""
    for k in range(n):
        rig.step(**{key: value * (k % 2) for key, value in late.items()})


def test_a_host_that_answers_late_is_the_hosts_jitter(rig) -> None:
    _alternate(rig, 400, host_late=LATE)
    st = rig.core.loop_stats()
    # the device ticks on the period: its own jitter is nil, the host's is the lateness
    assert st.device_jitter_p99_ms == pytest.approx(0.0, abs=1e-3)
    assert st.host_jitter_p99_ms == pytest.approx(LATE * 1e3, abs=1e-3)
    assert st.jitter_p99_ms == pytest.approx(LATE * 1e3, abs=1e-3)


def test_a_device_that_sends_late_is_the_devices_jitter(rig) -> None:
    _alternate(rig, 400, device_late=LATE)
    st = rig.core.loop_stats()
    # the loop answers each STATE as it comes: the whole jitter is the device's
    assert st.device_jitter_p99_ms == pytest.approx(LATE * 1e3, abs=1e-3)
    assert st.host_jitter_p99_ms == pytest.approx(0.0, abs=1e-3)
    assert st.jitter_p99_ms == pytest.approx(LATE * 1e3, abs=1e-3)


def test_the_statistics_are_read_safely_while_the_loop_appends(rig) -> None:
    """The node reads the statistics in its own thread while the control thread adds
    periods (here the loop runs in a helper thread): every read is consistent."""
    errors: list[BaseException] = []
    stop = threading.Event()

    def read() -> None:
        while not stop.is_set():
            try:
                st = rig.core.loop_stats()
                assert np.isfinite(st.host_jitter_p99_ms)
            except BaseException as exc:  # reported below
                errors.append(exc)
                return
    reader = threading.Thread(target=read, daemon=True)
    rig.core._periods.clear()  # from the first periods on, as after a reconnect
    reader.start()
    try:
        _alternate(rig, 600, host_late=LATE)
    finally:
        stop.set()
        reader.join(2.0)
    assert not errors, errors[0]
