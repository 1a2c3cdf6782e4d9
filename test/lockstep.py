"""The driver's core and a simulated device on a real pty, advanced in lockstep.

:class:`Lockstep` runs a :class:`~tendon_arm_ros.sim.SimulatedMcu` (the mock's device:
plant, sensors, watchdog, faults) behind a real pty and a
:class:`~tendon_arm_ros.hardware.driver.DriverCore` on the other end, both on one
simulated clock, one device period at a time, in the test's thread: the device ticks
and writes its STATE frame, then the control loop's own pass (``DriverCore.service``)
reads it and answers.  Neither runs on its own, so every interleaving of the device,
the control loop and a callback is one the test writes down: a callback that is
"interrupted" by the control thread is a callback during which the test runs steps.
Only a call that blocks on the device (the handshake of a reconnect) runs in a helper
thread while the device keeps ticking.
"""

from __future__ import annotations

import array
import contextlib
import fcntl
import termios
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import serial

from tendon_arm_ros import sim
from tendon_arm_ros.hardware import defaults as d
from tendon_arm_ros.hardware.controller import ControllerConfig, take_up_compliance
from tendon_arm_ros.hardware.driver import JOINT_NAMES, DriverConfig, DriverCore
from tendon_arm_ros.hardware.sensor_calibration import Calibration
from tendon_arm_ros.model import kinematics as kin
from tendon_arm_ros.model.arm_file import load_arm

PERIOD = 1e-3  # s, the device's 1 kHz
ARM = load_arm()


class SimClock:
    """Seconds on a clock only the test advances."""

    def __init__(self, start: float = 1000.0) -> None:
        self.t = start

    def __call__(self) -> float:
        return self.t


class Lockstep:
    """Device + driver core on one simulated clock; see the module docstring."""

    def __init__(self, tmp_path: Path, *, seed: int = 0, **config: object) -> None:
        self.clock = SimClock()
        provider = sim.ModelShapeProvider(ARM)
        sensors = sim.SensorParams(
            counts_per_rev=d.COUNTS_PER_REV,
            newtons_per_count=np.asarray(d.NEWTONS_PER_COUNT, dtype=float),
            load_cell_offset=np.asarray(d.LOAD_CELL_OFFSET, dtype=float))
        self.mcu = sim.SimulatedMcu(sim.TendonPlant(provider), sensors, seed=seed)
        self.device = sim.PtyMcuServer(self.mcu, port_link=str(tmp_path / "mcu"))
        self.device.plug()
        self._solved_for: np.ndarray | None = None
        self.ticks = 0
        values = dict(d.DRIVER_DEFAULTS)
        controller = ControllerConfig.from_values(
            kp=values["kp"], kd=values["kd"], metres_per_count=values["metres_per_count"],
            tension_min=values["tension_min"], tension_max=ARM.limits.tension_max,
            abort_tension=values["abort_tension"])
        calibration = Calibration.from_values(values["metres_per_count"],
                                              values["newtons_per_count"],
                                              values["load_cell_offset"])
        config.setdefault("realtime_priority", 0)
        self.config = DriverConfig(port=str(tmp_path / "mcu"), calibration=calibration,
                                   controller=controller, **config)
        stiffness = np.asarray(values["tendon_stiffness"], dtype=float)
        self.log: list[tuple[str, str]] = []
        self.core = DriverCore(
            self.config,
            lambda t: take_up_compliance(lambda tt: kin.tendon_lengths(ARM, tt), t, stiffness),
            log=lambda level, msg: self.log.append((level, msg)),
            clock=self.clock, monotonic=self.clock)
        # what the host wrote and the device read, so that each side can wait until the
        # other's bytes have arrived (a pty delivers them asynchronously)
        self._host_bytes = self._device_read = 0
        encode, read = self.core.writer.encode, self.device._read

        def counted_encode(message) -> bytes:
            data = encode(message)
            self._host_bytes += len(data)
            return data

        def counted_read() -> bytes:
            data = read()
            self._device_read += len(data)
            return data
        self.core.writer.encode = counted_encode
        self.device._read = counted_read
        self.blocking(self.core.open)
        self.core.reset_loop()

    # ------------------------------------------------------------------ stepping
    def _deliver(self) -> None:
        """Wait (in real time, at most 50 ms) until what the host wrote has arrived."""
        master = self.device._master
        if master is None:
            self._device_read = self._host_bytes  # written to no device: lost
            return
        pending = self._host_bytes - self._device_read
        deadline = time.monotonic() + 0.05
        buf = array.array("i", [0])
        while pending > 0 and time.monotonic() < deadline:
            fcntl.ioctl(master, termios.FIONREAD, buf)
            if buf[0] >= pending:
                return
            time.sleep(0.0001)

    def _device_step(self) -> bytes | None:
        self.clock.t += PERIOD
        self.device.follow_plug()
        self._deliver()
        frame = self.device.step(self.clock())
        self.ticks += 1
        if self.ticks % 20 == 0:  # the shape thread's 50 Hz
            self._solved_for = self.device.update_shape(self._solved_for)
        return frame

    def step(self, n: int = 1, *, device_late: float = 0.0, host_late: float = 0.0) -> None:
        """``n`` device periods, each followed by one pass of the control loop.

        A pty hands bytes to the other side asynchronously (the kernel's flip buffer):
        each side waits (in real time, at most 50 ms) until what the other wrote has
        arrived, so that every pass sees the frame of its period and every period the
        commands written before it.  ``device_late`` (s): the device's tick (its STATE's
        stamp) comes that long after its period's time, and the loop's pass with it;
        ``host_late``: the loop's pass comes that long after the device's tick; the
        clock returns to the period's time after each."""
        for _ in range(n):
            self.clock.t += device_late
            try:
                self._step_once(host_late)
            finally:
                self.clock.t -= device_late

    def _step_once(self, host_late: float) -> None:
        frame = self._device_step()
        port = self.core.port
        if port is None:  # the reconnect handshakes with the device
            self.blocking(self.core.service)
            return
        if frame is not None:
            deadline = time.monotonic() + 0.05
            with contextlib.suppress(OSError, TypeError, serial.SerialException):
                while port.in_waiting < len(frame) and time.monotonic() < deadline:
                    time.sleep(0.0001)
        self.clock.t += host_late
        try:
            self.core.service()
        finally:
            self.clock.t -= host_late

    def blocking(self, fn: Callable[[], object], *, loop: bool = False) -> object:
        """Call ``fn``, which waits for the device (``loop``: for the control loop too),
        in a helper thread while the device ticks (and the loop runs); its result."""
        out: list[object] = []
        errors: list[BaseException] = []

        def run() -> None:
            try:
                out.append(fn())
            except BaseException as exc:  # re-raised in the test's thread
                errors.append(exc)
        worker = threading.Thread(target=run, daemon=True)
        worker.start()
        while worker.is_alive():
            if loop:
                self.step()
            else:
                self._device_step()
            worker.join(0.0005)
        if errors:
            raise errors[0]
        return out[0]

    def device_only(self) -> None:
        """One device period without the control loop."""
        self._device_step()

    def wait_for_host_bytes(self, n: int, timeout: float = 0.5) -> None:
        """Wait (in real time) until ``n`` bytes from the device wait for the host: frames
        the device sent while the loop did not run arrive together only once the pty has
        delivered them all (a loaded machine delivers them late)."""
        deadline = time.monotonic() + timeout
        while self.core.port.in_waiting < n and time.monotonic() < deadline:
            time.sleep(0.0001)
        assert self.core.port.in_waiting >= n, (self.core.port.in_waiting, n)

    def run(self, seconds: float) -> None:
        self.step(round(seconds / PERIOD))

    def run_until(self, predicate: Callable[[], bool], seconds: float) -> bool:
        """Step until ``predicate()``, at most ``seconds`` of simulated time."""
        for _ in range(round(seconds / PERIOD)):
            if predicate():
                return True
            self.step()
        return bool(predicate())

    # ------------------------------------------------------------------ reading
    @property
    def true_tension(self) -> np.ndarray:
        return self.mcu.plant.tension.copy()

    @property
    def device_driving(self) -> bool:
        """The device applies a non-zero duty."""
        return bool(self.mcu.enabled and np.any(self.mcu.duty != 0))

    def command(self, efforts) -> None:
        self.core.submit_command(JOINT_NAMES, [float(e) for e in np.broadcast_to(efforts, 9)])

    def trajectory(self, points: list[tuple[float, float]]):
        """Submit a trajectory of (time_from_start, tension on all nine) points, now."""
        return self.core.submit_trajectory(JOINT_NAMES, [t for t, _ in points],
                                           [[e] * 9 for _, e in points], None)[0]

    def enable(self) -> None:
        ok, why = self.core.set_enabled(True)
        assert ok, why
        assert self.run_until(lambda: self.core.snapshot.motors_on, 1.0), self.why()

    def why(self) -> str:
        c = self.core
        return (f"link {c.link_state} ({c.link_reason}); fault {c.fault!r}; estop "
                f"{c.estopped}; command {c.command_state}; motors "
                f"{c.snapshot.motors_on}; true {np.round(self.true_tension, 1).tolist()}; "
                f"log {self.log[-5:]}")

    def close(self) -> None:
        self.core.stop()
        self.device.unplug()
