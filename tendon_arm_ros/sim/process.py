"""A simulated microcontroller and the arm it drives (pure numpy, no ROS).

* :class:`TendonPlant`: nine DC motors (inertia, viscous damping, duty saturation) on
  spools; each tendon is a stiff spring between its spool and its termination, whose
  path length follows the arm's shape.  Tension emerges from the motor position:
  ``T = k (x - slack - (L_rest - L(T)))`` with ``x`` the spool take-up and ``L(T)`` the
  tendon path length of the shape that tension produces.  The shape is quasi-static:
  a :class:`ShapeProvider` solves it at ``shape_rate`` (50 Hz by default: ten times the
  bandwidth of the tension loop, whose time constant is 80 ms, and only when the tensions
  moved by more than 20 mN, so a resting arm costs nothing) and the 1 kHz
  motor step uses the linearisation ``L(T) ~ L(T0) + G (T - T0)`` around the last
  solved shape, so the stiff tendon spring never sees a delayed shape.
* :class:`SimulatedMcu`: the device side of ``protocol.py``: handshake, 1 kHz STATE
  stream, COMMAND handling, a firmware watchdog, encoder quantisation, load-cell noise
  and offset, and fault injection (:class:`Faults`).
* :class:`PtyMcuServer`: runs the MCU in a thread on the master side of a pty.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import importlib
import os
import threading
import time
import tty
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np

from ..hardware import protocol as p
from ..hardware.controller import take_up_compliance
from ..hardware.realtime import make_thread_realtime
from ..model import kinematics as kin
from ..model.base import ConstantCurvatureModel
from ..model.params import ArmParams

DEFAULT_MARKER_STATIONS = np.array([[s, f] for s in (1, 2, 3) for f in (0.5, 1.0)])


# --------------------------------------------------------------------------- shape
@dataclass(frozen=True)
class ShapeSample:
    """One quasi-static solve: the shape that ``tensions`` produce."""

    tensions: np.ndarray          # (9,) N, true tensions the shape was solved for
    tendon_lengths: np.ndarray    # (9,) m, path lengths in this shape
    length_gradient: np.ndarray   # (9, 9) dL_i/dT_j, m/N (<= 0 on the diagonal)
    markers: np.ndarray           # (K, 3) m
    tip_position: np.ndarray      # (3,)
    tip_quaternion: np.ndarray    # (4,) xyzw
    converged: bool = True


class ShapeProvider(Protocol):
    arm: ArmParams

    def solve(self, tensions: np.ndarray) -> ShapeSample: ...

    def reported_tensions(self, true_tensions: np.ndarray) -> np.ndarray: ...


class ModelShapeProvider:
    """The paper's constant-curvature model (model/kinematics.py)."""

    def __init__(self, arm: ArmParams, marker_stations: np.ndarray = DEFAULT_MARKER_STATIONS):
        self.arm = arm
        self.model = ConstantCurvatureModel(arm)
        self.marker_stations = np.asarray(marker_stations, dtype=float).reshape(-1, 2)

    def _lengths(self, t: np.ndarray) -> np.ndarray:
        return kin.tendon_lengths(self.arm, t)

    def length_gradient(self, tensions: np.ndarray) -> np.ndarray:
        # take_up_compliance = -dL/dT + diag(1/k); with k -> inf it is -dL/dT
        return -take_up_compliance(self._lengths, tensions, np.full(p.N_CHANNELS, np.inf))

    def solve(self, tensions: np.ndarray) -> ShapeSample:
        t = np.maximum(np.asarray(tensions, dtype=float), 0.0)
        step = 0.5  # N, forward difference (tensions are never negative)
        lengths = self._lengths(np.vstack([t, t + step * np.eye(p.N_CHANNELS)]))
        gradient = (lengths[1:] - lengths[0]).T / step  # column j: dL/dT_j
        # one backbone evaluation gives the markers and the tip frame
        fractions = np.unique(np.r_[self.marker_stations[:, 1], 1.0])
        bb = kin.backbone(self.arm, t, stations=fractions)
        n_frac = fractions.size
        idx = [1 + (int(sec) - 1) * n_frac + int(np.searchsorted(fractions, fr))
               for sec, fr in self.marker_stations]
        tip = kin.Pose(bb.position[:, -1], bb.rotation[:, -1])
        return ShapeSample(t, lengths[0], gradient, bb.position[0, idx], tip.position[0],
                           tip.quaternion()[0])

    def reported_tensions(self, true_tensions: np.ndarray) -> np.ndarray:
        return np.asarray(true_tensions, dtype=float)


class PhysicsShapeProvider(ModelShapeProvider):
    """The higher-fidelity simulator of ``tendon_arm_ros.physics`` (Cosserat statics).

    Path lengths, markers and the tip come from ``physics.solve``; the gradient used
    for the 1 ms linearisation comes from the constant-curvature model (cheap, and
    only the step between two shape solves depends on it).
    """

    def __init__(self, arm: ArmParams, marker_stations: np.ndarray = DEFAULT_MARKER_STATIONS):
        super().__init__(arm, marker_stations)
        self.physics = importlib.import_module("tendon_arm_ros.physics")
        self._last = None
        self._last_tensions: np.ndarray | None = None
        self._direction = np.ones(arm.n_tendons)  # +1 pulled in, -1 paid out (friction)

    # a tension change below this keeps each tendon's friction direction (the plant's
    # tensions move by small amounts while holding; only a real reversal flips it)
    FRICTION_DEADBAND_N = 0.05

    def _friction_direction(self, t: np.ndarray) -> np.ndarray:
        if self._last_tensions is not None:
            change = t - self._last_tensions
            moved = np.abs(change) > self.FRICTION_DEADBAND_N
            self._direction = np.where(moved, np.sign(change), self._direction)
            self._last_tensions = np.where(moved, t, self._last_tensions)
        else:
            self._last_tensions = t.copy()
        return self._direction

    def solve(self, tensions: np.ndarray) -> ShapeSample:
        t = np.maximum(np.asarray(tensions, dtype=float), 0.0)
        shape = self.physics.solve(self.arm, t, initial=self._last,
                                   friction_direction=self._friction_direction(t))
        if shape.converged:
            self._last = shape
        rotation = getattr(shape, "tip_rotation", None)
        if rotation is not None:
            quat = kin.Pose(np.zeros((1, 3)), np.asarray(rotation)[None]).quaternion()[0]
        else:
            positions = np.asarray(shape.positions)
            quat = _quaternion_from_tangent(positions[-1] - positions[-2])
        return ShapeSample(t, np.asarray(shape.tendon_lengths, dtype=float),
                           self.length_gradient(t),
                           np.asarray(shape.markers(self.marker_stations)),
                           np.asarray(shape.tip_position, dtype=float), quat,
                           bool(shape.converged))

    def reported_tensions(self, true_tensions: np.ndarray) -> np.ndarray:
        return np.asarray(self.physics.reported_tensions(self.arm, true_tensions), dtype=float)


def _quaternion_from_tangent(tangent: np.ndarray) -> np.ndarray:
    """xyzw rotation taking the straight-arm direction -z onto ``tangent``."""
    a = np.array([0.0, 0.0, -1.0])
    b = tangent / max(np.linalg.norm(tangent), 1e-12)
    axis = np.cross(a, b)
    q = np.array([*axis, 1.0 + float(a @ b)])
    n = np.linalg.norm(q)
    return np.array([1.0, 0, 0, 0]) if n < 1e-9 else q / n


def shape_provider(arm: ArmParams, physics: bool,
                   marker_stations: np.ndarray = DEFAULT_MARKER_STATIONS) -> ShapeProvider:
    """The physics simulator when asked for and installed, else the paper's model."""
    if physics:
        try:
            return PhysicsShapeProvider(arm, marker_stations)
        except ModuleNotFoundError as exc:
            raise RuntimeError("physics_file given but tendon_arm_ros.physics is not "
                               f"available ({exc})") from exc
    return ModelShapeProvider(arm, marker_stations)


# --------------------------------------------------------------------------- plant
@dataclass(frozen=True)
class PlantParams:
    spool_radius: float = 0.01          # m
    rotor_inertia: float = 1.0e-4       # kg m^2, at the spool (gearbox included)
    viscous_damping: float = 0.05       # N m s / rad
    stall_torque: float = 5.0           # N m at duty 1
    tendon_stiffness: float = 2.0e4     # N/m, spring of the tendon itself
    initial_slack: float = 0.001        # m of slack before each tendon is taut
    substeps: int = 2


class TendonPlant:
    """Nine motors, spools and tendon springs on the arm."""

    def __init__(self, provider: ShapeProvider, params: PlantParams | None = None) -> None:
        self.provider = provider
        self.params = params or PlantParams()
        n = p.N_CHANNELS
        self.angle = np.zeros(n)        # rad, spool angle (positive winds in)
        self.speed = np.zeros(n)        # rad/s
        self.tension = np.zeros(n)      # N, true
        self.stalled = np.zeros(n, bool)
        straight = provider.solve(np.zeros(n))
        self.rest_lengths = straight.tendon_lengths
        self.set_shape(straight)

    def set_shape(self, shape: ShapeSample) -> None:
        """Adopt a new quasi-static shape and its linearisation (a reference swap)."""
        k = self.params.tendon_stiffness
        a = np.eye(p.N_CHANNELS) - k * shape.length_gradient
        offset = k * (shape.tendon_lengths - shape.length_gradient @ shape.tensions
                      - self.rest_lengths - self.params.initial_slack)
        self._linear = (a, np.linalg.inv(a), offset)
        self.shape = shape

    @property
    def take_up(self) -> np.ndarray:
        return self.angle * self.params.spool_radius

    def tension_at(self, take_up: np.ndarray) -> np.ndarray:
        """Equilibrium tension of spring + linearised shape, slack tendons at 0 N.

        ``T = k (x - slack - L_rest + L0 + G (T - T0))``, i.e. ``(I - k G) T = rhs``.
        """
        a, a_inv, offset = self._linear
        rhs = offset + self.params.tendon_stiffness * take_up
        t = a_inv @ rhs
        if np.all(t >= 0):
            return t
        taut = t >= 0
        for _ in range(4):  # active set: slack tendons carry nothing
            t = np.zeros(p.N_CHANNELS)
            if taut.any():
                t[taut] = np.linalg.solve(a[np.ix_(taut, taut)], rhs[taut])
            slack = t < 0
            if not slack.any():
                break
            taut &= ~slack
        return np.maximum(t, 0.0)

    def step(self, duty: np.ndarray, dt: float) -> None:
        pp = self.params
        h = dt / pp.substeps
        duty = np.clip(duty, -1.0, 1.0)  # the H-bridge saturates
        for _ in range(pp.substeps):
            self.tension = self.tension_at(self.take_up)
            torque = pp.stall_torque * duty - pp.viscous_damping * self.speed \
                - pp.spool_radius * self.tension
            self.speed = np.where(self.stalled, 0.0, self.speed + h * torque / pp.rotor_inertia)
            self.angle = self.angle + h * self.speed  # semi-implicit Euler
        self.tension = self.tension_at(self.take_up)


# --------------------------------------------------------------------------- MCU
@dataclass
class Faults:
    """Faults injected on request (read by the MCU every tick)."""

    drop_fraction: float = 0.0      # STATE frames not sent and COMMAND frames ignored
    corrupt_fraction: float = 0.0   # STATE frames with one byte flipped
    stall_motor: int = 0            # 1..9: that motor's rotor is blocked; 0: none
    stuck_load_cell: int = 0        # 1..9: that load cell repeats one reading; 0: none
    stuck_load_cell_newtons: float = -1.0  # value it sticks at; < 0: its last reading
    unplugged: bool = False         # the port vanishes (pty closed) until cleared


@dataclass
class SensorParams:
    counts_per_rev: int = 16384
    newtons_per_count: np.ndarray = field(default_factory=lambda: np.full(9, 1e-3))
    load_cell_offset: np.ndarray = field(default_factory=lambda: np.zeros(9))
    load_cell_noise: float = 0.03   # N, standard deviation
    marker_noise: float = 0.0005    # m, standard deviation of simulated motion capture


class SimulatedMcu:
    """Device side of the protocol around a :class:`TendonPlant`."""

    FIRMWARE_VERSION = (1, 0, 0)

    def __init__(self, plant: TendonPlant, sensors: SensorParams | None = None, *,
                 state_rate_hz: int = 1000, watchdog_ms: int = 100, seed: int = 0) -> None:
        self.plant = plant
        self.sensors = sensors or SensorParams()
        self.state_rate_hz = int(state_rate_hz)
        self.watchdog_ms = int(watchdog_ms)
        self.faults = Faults()
        self.rng = np.random.default_rng(seed)
        self.decoder = p.FrameDecoder(accept={p.FrameType.HELLO, p.FrameType.COMMAND})
        self.writer = p.FrameWriter()
        self.sample = 0
        self.duty = np.zeros(p.N_CHANNELS)
        self.enabled = False
        self.streaming = False
        self.watchdog_tripped = False
        self.last_host_frame = -np.inf
        self.last_command = -np.inf
        self.state_sent_at: dict[int, float] = {}
        self.round_trip_us = 0
        self._stuck_raw: tuple[tuple[int, float], float] | None = None
        self.commands_applied = 0
        self.watchdog_trips = 0

    # the host's bytes
    def receive(self, data: bytes, now: float) -> list[bytes]:
        """Handle bytes from the host; returns the immediate replies (INFO)."""
        replies = []
        for frame in self.decoder.feed(data):
            self.last_host_frame = now
            msg = frame.message()
            if isinstance(msg, p.Hello):
                self.streaming = True
                replies.append(self.writer.encode(p.Info(
                    p.PROTOCOL_VERSION, self.FIRMWARE_VERSION, p.N_CHANNELS,
                    self.state_rate_hz, self.watchdog_ms, self.sensors.counts_per_rev,
                    msg.host_token)))
            elif isinstance(msg, p.Command):
                if self.faults.drop_fraction and self.rng.random() < self.faults.drop_fraction:
                    continue
                self.last_command = now
                self.enabled = msg.enable
                self.duty = np.clip(msg.duty, -1, 1) if msg.enable else np.zeros(p.N_CHANNELS)
                self.watchdog_tripped = False
                self.commands_applied += 1
                sent = self.state_sent_at.pop(msg.ack_sample, None)
                if sent is not None:
                    self.round_trip_us = int((now - sent) * 1e6)
        return replies

    def tick(self, now: float, dt: float) -> bytes | None:
        """Advance the plant one period and return the STATE frame to send (or None)."""
        if now - self.last_command > self.watchdog_ms / 1000.0:
            if self.enabled or np.any(self.duty):
                self.watchdog_tripped = True
                self.watchdog_trips += 1
            self.duty = np.zeros(p.N_CHANNELS)
            self.enabled = False
        if now - self.last_host_frame > 1.0:
            self.streaming = False  # host gone: stop streaming until the next HELLO
        self.plant.stalled = np.arange(p.N_CHANNELS) == self.faults.stall_motor - 1
        self.plant.step(self.duty, dt)
        self.sample = (self.sample + 1) & 0xFFFFFFFF
        if not self.streaming:
            return None
        state = self.state(now)
        self.state_sent_at[state.sample] = now
        if len(self.state_sent_at) > 64:
            self.state_sent_at.pop(next(iter(self.state_sent_at)))
        if self.faults.drop_fraction and self.rng.random() < self.faults.drop_fraction:
            self.writer.seq = (self.writer.seq + 1) & 0xFF  # lost on the wire
            return None
        data = self.writer.encode(state)
        if self.faults.corrupt_fraction and self.rng.random() < self.faults.corrupt_fraction:
            buf = bytearray(data)
            i = int(self.rng.integers(0, len(buf) - 1))
            buf[i] ^= int(self.rng.integers(1, 256)) or 1
            if buf[i] == 0:
                buf[i] = 0x55
            data = bytes(buf)
        return data

    def load_cell_raw(self) -> np.ndarray:
        s = self.sensors
        reported = self.plant.provider.reported_tensions(self.plant.tension)
        noisy = reported + self.rng.normal(0.0, s.load_cell_noise, p.N_CHANNELS)
        raw = np.round(noisy / s.newtons_per_count + s.load_cell_offset)
        ch = self.faults.stuck_load_cell - 1
        if 0 <= ch < p.N_CHANNELS:
            v = self.faults.stuck_load_cell_newtons
            key = (ch, v)
            if self._stuck_raw is None or self._stuck_raw[0] != key:
                value = float(raw[ch]) if v < 0 else \
                    round(v / s.newtons_per_count[ch] + s.load_cell_offset[ch])
                self._stuck_raw = (key, value)
            raw[ch] = self._stuck_raw[1]
        else:
            self._stuck_raw = None
        return raw.astype(np.int64)

    def encoder_counts(self) -> np.ndarray:
        return np.floor(self.plant.angle / (2 * np.pi) * self.sensors.counts_per_rev) \
            .astype(np.int64)

    def state(self, now: float) -> p.State:
        status = 0
        if self.enabled and not self.watchdog_tripped:
            status |= p.StatusFlags.MOTORS_ENABLED
        if self.watchdog_tripped:
            status |= p.StatusFlags.WATCHDOG_TRIPPED
        if self.decoder.stats.bad_frames:
            status |= p.StatusFlags.RX_ERROR
        return p.State(self.sample, int(now * 1e6), int(status), 0,
                       self.decoder.stats.bad_frames, self.round_trip_us,
                       self.encoder_counts(), self.load_cell_raw())

    def measured_markers(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Noisy markers (K, 3), noisy tip position (3,) and tip quaternion (4,)."""
        shape = self.plant.shape
        noise = self.sensors.marker_noise
        markers = shape.markers + self.rng.normal(0.0, noise, shape.markers.shape)
        tip = shape.tip_position + self.rng.normal(0.0, noise, 3)
        return markers, tip, shape.tip_quaternion


# --------------------------------------------------------------------------- pty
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
        self.plugs = 0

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

    def _motor_loop(self) -> None:
        self.scheduling = make_thread_realtime(self.realtime_priority)
        period = 1.0 / self.mcu.state_rate_hz
        next_tick = time.monotonic()
        last = next_tick
        while not self._stop.is_set():
            if self.mcu.faults.unplugged and self.plugged:
                self.unplug()
            elif not self.mcu.faults.unplugged and not self.plugged:
                self.plug()
            now = time.monotonic()
            ticks = 0
            while next_tick <= now and ticks < self.max_catch_up:
                data = self._read()
                with self._lock:
                    for reply in self.mcu.receive(data, now) if data else ():
                        self._write(reply)
                    frame = self.mcu.tick(now, period)
                if frame is not None and self.plugged:
                    self._write(frame)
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

    def _shape_loop(self) -> None:
        period = 1.0 / self.shape_rate
        solved_for = None
        while not self._stop.is_set():
            t0 = time.monotonic()
            tensions = self.mcu.plant.tension.copy()
            # re-solve only when the tensions moved (a resting arm costs nothing)
            if solved_for is None or np.max(np.abs(tensions - solved_for)) > 0.02:
                shape = self.mcu.plant.provider.solve(tensions)
                with self._lock:
                    self.mcu.plant.set_shape(shape)
                solved_for = tensions
                self.shape_solves += 1
            elapsed = time.monotonic() - t0
            # at most half a core for a slow solver (Cosserat: ~40 ms a solve)
            self._stop.wait(max(period - elapsed, elapsed, 0.001))


# --------------------------------------------------------------------------- process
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
    from ..model.params import load_arm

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


def _telemetry(server: PtyMcuServer, periods: np.ndarray) -> Telemetry:
    mcu = server.mcu
    markers, tip, quat = mcu.measured_markers()
    return Telemetry(server.port_path if server.plugged else "", server.plugs,
                     mcu.plant.tension.copy(), mcu.duty.copy(),
                     bool(mcu.enabled and not mcu.watchdog_tripped), mcu.watchdog_tripped,
                     markers, tip, quat, mcu.commands_applied, periods, server.tx_overflows,
                     mcu.plant.shape.converged, mcu.watchdog_trips, mcu.sample)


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

