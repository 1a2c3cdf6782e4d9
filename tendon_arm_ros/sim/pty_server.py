"""The simulated microcontroller on a pty: a host opens the slave side as it would a USB
serial port."""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import threading
import time
import tty
from pathlib import Path

import numpy as np

from ..hardware.realtime import make_thread_realtime
from .mcu import SimulatedMcu


class PtyMcuServer:
    """Serves a :class:`SimulatedMcu` on the master side of a pty, in two threads.

    The motor thread ticks at the MCU's state rate (absolute deadlines, catching up
    at most ``max_catch_up`` ticks after a stall of the process); the shape thread
    re-solves the quasi-static shape at ``shape_rate`` from the latest tensions.
    ``port_path`` is the slave side a host opens; ``port_link`` (optional) is a
    symlink to it that survives unplug/replug.
    """

    def __init__(self, mcu: SimulatedMcu, *, shape_rate: float = 50.0,
                 port_link: str | None = None, max_catch_up: int = 20,
                 realtime_priority: int = 0) -> None:
        self.mcu = mcu
        self.realtime_priority = realtime_priority
        self.scheduling = ""

        self.shape_rate = float(shape_rate)
        self.port_link = port_link or None
        self.max_catch_up = max_catch_up
        self.port_path = ""
        self._master: int | None = None
        self._slave: int | None = None
        self._stop = threading.Event()
        self._lock = threading.Lock()  # guards the MCU between the two threads' hand-offs
        self._threads: list[threading.Thread] = []
        self.tick_periods: list[float] = []
        self.tx_overflows = 0
        self.shape_solves = 0
        #: wall-clock time (s) of the tensions the current shape is the equilibrium of:
        #: the acquisition time of the motion capture that reads this shape
        self.shape_time = 0.0
        self.plugs = 0

    def motion_capture(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """Noisy markers, tip position and quaternion of the current shape, and the
        wall-clock time they hold for (:attr:`shape_time`), read together."""
        with self._lock:
            return (*self.mcu.measured_markers(), self.shape_time)

    # ------------------------------------------------------------------ port
    def plug(self) -> str:
        master, slave = os.openpty()
        tty.setraw(slave)  # no line discipline: binary frames pass untouched
        flags = fcntl.fcntl(master, fcntl.F_GETFL)
        fcntl.fcntl(master, fcntl.F_SETFL, flags | os.O_NONBLOCK)
        self._master, self._slave = master, slave
        self.port_path = os.ttyname(slave)
        if self.port_link:
            link = Path(self.port_link)
            tmp = link.with_name(link.name + ".tmp")
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
            tmp.symlink_to(self.port_path)
            tmp.replace(link)  # atomic: the link never points nowhere while plugged
        self.plugs += 1
        return self.port_path

    def unplug(self) -> None:
        if self.port_link:
            with contextlib.suppress(FileNotFoundError):
                Path(self.port_link).unlink()
        for fd in (self._master, self._slave):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._master = self._slave = None
        self.mcu.streaming = False

    @property
    def plugged(self) -> bool:
        return self._master is not None

    # ------------------------------------------------------------------ threads
    def start(self) -> None:
        if not self.plugged:
            self.plug()
        self._stop.clear()
        self._threads = [threading.Thread(target=self._motor_loop, name="mcu-motors",
                                          daemon=True),
                         threading.Thread(target=self._shape_loop, name="mcu-shape",
                                          daemon=True)]
        for t in self._threads:
            t.start()

    def stop(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2.0)
        self.unplug()

    def _write(self, data: bytes) -> None:
        if self._master is None:
            return
        try:
            os.write(self._master, data)
        except BlockingIOError:
            self.tx_overflows += 1  # host not reading: the frame is lost, as on a UART
        except OSError as exc:
            if exc.errno not in (errno.EIO, errno.EAGAIN):
                raise

    def _read(self) -> bytes:
        if self._master is None:
            return b""
        try:
            return os.read(self._master, 4096)
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError as exc:
            if exc.errno == errno.EIO:  # no host has the slave open
                return b""
            raise

    def follow_plug(self) -> None:
        """Unplug or plug the port as the ``unplugged`` fault says."""
        if self.mcu.faults.unplugged and self.plugged:
            self.unplug()
        elif not self.mcu.faults.unplugged and not self.plugged:
            self.plug()

    def step(self, now: float) -> bytes | None:
        """One device period at ``now``: take the host's bytes, advance the plant, send
        the STATE frame (returned; None when none was sent).  The motor thread calls it;
        a test may step the device itself."""
        data = self._read()
        with self._lock:
            for reply in self.mcu.receive(data, now) if data else ():
                self._write(reply)
            frame = self.mcu.tick(now, 1.0 / self.mcu.state_rate_hz)
        if frame is None or not self.plugged:
            return None
        self._write(frame)
        return frame

    def _motor_loop(self) -> None:
        self.scheduling = make_thread_realtime(self.realtime_priority)
        period = 1.0 / self.mcu.state_rate_hz
        next_tick = time.monotonic()
        last = next_tick
        while not self._stop.is_set():
            self.follow_plug()
            now = time.monotonic()
            ticks = 0
            while next_tick <= now and ticks < self.max_catch_up:
                self.step(now)
                next_tick += period
                ticks += 1
            if ticks:
                self.tick_periods.append(now - last)
                if len(self.tick_periods) > 20000:
                    del self.tick_periods[:10000]
                last = now
            if next_tick < now - period * self.max_catch_up:
                next_tick = now  # too far behind (process was stopped): drop the backlog
            time.sleep(max(0.0, next_tick - time.monotonic()))

    def update_shape(self, solved_for: np.ndarray | None) -> np.ndarray | None:
        """One pass of the shape thread: re-solve the shape if the tensions moved since
        ``solved_for``; returns the tensions the shape is now solved for."""
        sampled_at = time.time()
        tensions = self.mcu.plant.tension.copy()
        # re-solve only when the tensions moved (a resting arm costs nothing); a shape
        # that is not re-solved is still the equilibrium of the tensions sampled now
        if solved_for is None or np.max(np.abs(tensions - solved_for)) > 0.02:
            shape = self.mcu.plant.provider.solve(tensions)
            with self._lock:
                self.mcu.plant.set_shape(shape)
                self.shape_time = sampled_at
            self.shape_solves += 1
            return tensions
        with self._lock:
            self.shape_time = sampled_at
        return solved_for

    def _shape_loop(self) -> None:
        period = 1.0 / self.shape_rate
        solved_for = None
        while not self._stop.is_set():
            t0 = time.monotonic()
            solved_for = self.update_shape(solved_for)
            elapsed = time.monotonic() - t0
            # at most half a core for a slow solver (Cosserat: ~40 ms a solve)
            self._stop.wait(max(period - elapsed, elapsed, 0.001))
