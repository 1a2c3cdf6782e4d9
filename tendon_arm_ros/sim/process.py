"""The simulated device in a process of its own (:class:`McuProcess`), as a real
microcontroller is, with its configuration (:class:`MockConfig`) and what it reports to
its parent (:class:`Telemetry`).  The child runs ``python -m tendon_arm_ros.sim``."""

from __future__ import annotations

import contextlib
import os
import threading
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..hardware.realtime import make_thread_realtime
from .mcu import Faults, SensorParams, SimulatedMcu
from .plant import PlantParams, TendonPlant
from .pty_server import PtyMcuServer
from .shape import DEFAULT_MARKER_STATIONS, shape_provider


@dataclass(frozen=True)
class MockConfig:
    """Everything the simulated device needs (picklable, for the device process)."""

    arm_file: str | None = None
    physics: bool = False
    marker_stations: tuple[tuple[float, float], ...] = tuple(map(tuple, DEFAULT_MARKER_STATIONS))
    plant: PlantParams = field(default_factory=PlantParams)
    sensors: SensorParams = field(default_factory=SensorParams)
    state_rate_hz: int = 1000
    watchdog_ms: int = 100
    shape_rate: float = 50.0
    telemetry_rate: float = 100.0
    port_link: str | None = None
    seed: int = 0
    realtime_priority: int = 20


def build_server(config: MockConfig) -> PtyMcuServer:
    from ..model.arm_file import load_arm

    arm = load_arm(config.arm_file or None)
    provider = shape_provider(arm, config.physics, np.asarray(config.marker_stations))
    plant = TendonPlant(provider, config.plant)
    mcu = SimulatedMcu(plant, config.sensors, state_rate_hz=config.state_rate_hz,
                       watchdog_ms=config.watchdog_ms, seed=config.seed)
    return PtyMcuServer(mcu, shape_rate=config.shape_rate, port_link=config.port_link,
                        realtime_priority=config.realtime_priority)


@dataclass(frozen=True)
class Telemetry:
    """What the device process reports to its parent (ground truth and mocap)."""

    port_path: str
    plugs: int
    true_tensions: np.ndarray
    duty: np.ndarray
    motors_enabled: bool
    watchdog_tripped: bool
    markers: np.ndarray
    tip_position: np.ndarray
    tip_quaternion: np.ndarray
    commands_applied: int
    tick_periods: np.ndarray   # the device loop's periods since the last report, s
    tx_overflows: int
    shape_converged: bool
    watchdog_trips: int = 0
    sample: int = 0            # device tick counter: simulated time in periods
    # wall-clock time (s) the markers' shape holds for: the tensions it was solved from
    # were sampled then (a quasi-static shape is that instant's); 0 before the first solve
    shape_time: float = 0.0


def _telemetry(server: PtyMcuServer, periods: np.ndarray) -> Telemetry:
    mcu = server.mcu
    markers, tip, quat, shape_time = server.motion_capture()
    return Telemetry(server.port_path if server.plugged else "", server.plugs,
                     mcu.plant.tension.copy(), mcu.duty.copy(),
                     bool(mcu.enabled and not mcu.watchdog_tripped), mcu.watchdog_tripped,
                     markers, tip, quat, mcu.commands_applied, periods, server.tx_overflows,
                     mcu.plant.shape.converged, mcu.watchdog_trips, mcu.sample, shape_time)


def _device_process(config: MockConfig, conn) -> None:
    """Entry point of the device process: serve the pty, report, take fault updates."""
    import sys

    sys.setswitchinterval(0.0005)
    # every thread of the device under SCHED_FIFO: a GIL holder that a normal process
    # preempts would stall the 1 kHz loop (priority inversion through the GIL)
    make_thread_realtime(max(config.realtime_priority - 5, 0))
    try:
        server = build_server(config)
        server.start()
    except Exception as exc:  # reported to the parent, which raises it with the reason
        conn.send(("error", f"{type(exc).__name__}: {exc}"))
        return
    conn.send(("ready", server.port_path))
    period = 1.0 / config.telemetry_rate
    try:
        while True:
            if conn.poll(period):
                kind, value = conn.recv()
                if kind == "stop":
                    break
                if kind == "faults":
                    for name, v in value.items():
                        setattr(server.mcu.faults, name, v)
                elif kind == "sensors":
                    for name, v in value.items():
                        setattr(server.mcu.sensors, name, v)
            periods, server.tick_periods = server.tick_periods, []
            conn.send(("telemetry", _telemetry(server, np.array(periods))))
    except (EOFError, BrokenPipeError, OSError):
        pass  # the parent is gone
    finally:
        server.stop()


def _child_env() -> dict[str, str]:
    """The environment of the device process: this package importable, one BLAS thread."""
    root = str(Path(__file__).resolve().parents[2])
    path = os.environ.get("PYTHONPATH", "")
    return {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1",
            "PYTHONPATH": root + (os.pathsep + path if path else "")}


class McuProcess:
    """The simulated device in a process of its own, as a real microcontroller is.

    Its 1 kHz loop then never waits for the ROS executor's Python work (the GIL).
    ``latest`` is the newest :class:`Telemetry`; ``set_faults`` changes faults live.
    """

    def __init__(self, config: MockConfig, start_timeout: float = 30.0) -> None:
        import socket
        import subprocess
        import sys
        from multiprocessing.connection import Connection

        # a fresh interpreter (not fork: the parent runs DDS threads; not multiprocessing
        # spawn: it re-imports the parent's __main__), talking over a socket pair
        ours, theirs = socket.socketpair()
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "tendon_arm_ros.sim", str(theirs.fileno())],
            pass_fds=[theirs.fileno()], stdin=subprocess.DEVNULL,
            env=_child_env())
        theirs.close()
        self._conn = Connection(ours.detach())
        self._conn.send(config)
        if not self._conn.poll(start_timeout):
            self._proc.kill()
            raise RuntimeError(f"simulated device did not start within {start_timeout:g} s")
        try:
            kind, value = self._conn.recv()
        except EOFError:
            kind, value = "error", f"device process exited with code {self._proc.wait(5)}"
        if kind == "error":
            self._proc.wait(timeout=5)
            raise RuntimeError(f"simulated device failed to start: {value}")
        self.port_path: str = value
        self.latest: Telemetry | None = None
        self.tick_periods: list[float] = []
        #: (device sample, true tensions) at the telemetry rate, for settle times in
        #: simulated time (immune to this process being descheduled)
        self.history: deque[tuple[int, np.ndarray]] = deque(maxlen=3000)
        self._send_lock = threading.Lock()
        self._stop = threading.Event()
        self._reader = threading.Thread(target=self._read, name="mcu-telemetry", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        while not self._stop.is_set():
            try:
                if not self._conn.poll(0.1):
                    continue
                kind, value = self._conn.recv()
            except (EOFError, OSError):
                return
            if kind == "telemetry":
                self.latest = value
                self.history.append((value.sample, value.true_tensions))
                if value.port_path:
                    self.port_path = value.port_path
                self.tick_periods.extend(value.tick_periods.tolist())
                if len(self.tick_periods) > 60000:
                    del self.tick_periods[:30000]

    def take_tick_periods(self) -> np.ndarray:
        """The device loop's periods (s) reported since the last call, and forget them."""
        periods, self.tick_periods = self.tick_periods, []
        return np.asarray(periods, dtype=float)

    def _send(self, message) -> None:
        with self._send_lock:
            self._conn.send(message)

    def set_faults(self, **faults) -> None:
        unknown = set(faults) - set(Faults.__dataclass_fields__)
        if unknown:
            raise ValueError(f"unknown fault(s) {sorted(unknown)}")
        self._send(("faults", faults))

    def set_sensors(self, **values) -> None:
        self._send(("sensors", values))

    @property
    def alive(self) -> bool:
        return self._proc.poll() is None

    def stop(self) -> None:
        self._stop.set()
        with contextlib.suppress(OSError, BrokenPipeError):
            self._send(("stop", None))
        try:
            self._proc.wait(timeout=5)
        except Exception:
            self._proc.kill()
            self._proc.wait(timeout=2)
        self._reader.join(timeout=1)
        self._conn.close()
