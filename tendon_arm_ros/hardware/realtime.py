"""Real-time scheduling for the 1 kHz threads (device loop, driver loop)."""

from __future__ import annotations

import os


def make_thread_realtime(priority: int) -> str:
    """Put the calling thread under SCHED_FIFO at ``priority`` (1..99; 0 = leave it).

    On a loaded machine a normal thread can wait tens of milliseconds for a core, which
    a 50 ms link timeout sees as a lost link.  The loops block in ``read``/``sleep``
    every period, so a FIFO thread never starves the others.  Returns what happened,
    for the log (no privilege -> stays on the normal scheduler).
    """
    if priority <= 0:
        return "normal scheduling (realtime_priority 0)"
    if not hasattr(os, "sched_setscheduler"):
        return "normal scheduling (SCHED_FIFO not available on this OS)"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(min(priority, 99))))
    except (PermissionError, OSError) as exc:
        return f"normal scheduling (SCHED_FIFO refused: {exc})"
    return f"SCHED_FIFO priority {priority}"
