"""The driver's core (no ROS): serial link, handshake, control thread, safety state.

The control thread is paced by the device: the MCU streams STATE frames at its state
rate (1 kHz) and the thread answers every one with a COMMAND frame, so the loop rate
is the device's rate and the host never sleeps on a timer.  ROS callbacks hand over
setpoints as immutable objects by a single reference assignment (atomic in CPython):
the thread reads the latest one each tick, never waits for a callback, and only the
latest command counts.

Safety, in the thread:

* no valid frame for ``link_timeout`` (50 ms), corrupt frames only, or the port
  vanishing -> motors off, link ERROR; reconnect with exponential backoff and
  re-handshake without a restart; the motors stay off until ``enable``;
* a measured tension above ``abort_tension`` -> motors off, fault latched until
  :meth:`DriverCore.reset_fault`;  ``estop`` -> motors off at once, latched likewise;
* any of these, and ``enable false``, drops the command (a running trajectory too):
  nothing resumes by itself after a recovery;
* a streamed ``tension_command`` older than ``command_timeout`` -> hold the safe
  pretension ``tension_min``; a trajectory holds its last point instead
  (hardware/tension_trajectory.py).
"""

from __future__ import annotations

import contextlib
import math
import os
import select
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
import serial

from ..model.params import joint_names
from . import protocol as p
from .controller import ControllerConfig, TensionController
from .realtime import make_thread_realtime
from .sensor_calibration import Calibration
from .tension_trajectory import Spliced, TrajectoryError, resolve_start, splice

JOINT_NAMES: tuple[str, ...] = tuple(joint_names(3))
_READ_TIMEOUT = 0.002  # s, the longest a read waits for the device
_WRITE_TIMEOUT = 0.05  # s, the longest a write waits for the device to take a frame


class CommandError(ValueError):
    """A tension command that was rejected; the message says why."""


class LinkError(RuntimeError):
    """The port could not be opened or the device did not answer the handshake."""


# --------------------------------------------------------------------- setpoints
@dataclass(frozen=True, eq=False)
class Setpoint:
    """A streamed ``tension_command``: constant tensions, stale after ``command_timeout``."""

    tensions: np.ndarray        # (9,) N
    received: float             # DriverCore.monotonic() when accepted
    sent_wall: float | None = None  # sender's stamp (s), for latency
    epoch: int = 0              # DriverCore.epoch it was accepted in

    def expires(self, timeout: float) -> float:
        """Monotonic time after which this setpoint is stale."""
        return self.received + timeout


@dataclass(frozen=True, eq=False)
class TrajectoryCommand:
    """An accepted ``tension_trajectory``: run by hardware/tension_trajectory.py's semantics.

    Compared by identity: the control loop splices each new object once.  No points
    means "hold the command in force" (a cancelled trajectory).
    """

    times: np.ndarray           # (N,) s after ``start``
    efforts: np.ndarray         # (N, 9) N
    start: float                # node-clock time at which ``times`` are measured from
    received: float             # DriverCore.monotonic() when accepted
    sent_wall: float | None = None
    epoch: int = 0


def _order(names: Sequence[str], where: str) -> np.ndarray:
    if len(names) == 0:
        return np.arange(p.N_CHANNELS)
    unknown = [n for n in names if n not in JOINT_NAMES]
    if unknown:
        raise CommandError(f"{where}: unknown joint name(s) {unknown}; expected {JOINT_NAMES}")
    if len(set(names)) != len(names):
        raise CommandError(f"{where}: duplicate joint names in {list(names)}")
    missing = [n for n in JOINT_NAMES if n not in names]
    if missing:
        raise CommandError(f"{where}: missing joint name(s) {missing}; all nine are required")
    return np.array([list(names).index(n) for n in JOINT_NAMES])


def _check_efforts(values, where: str, tension_max: np.ndarray) -> np.ndarray:
    e = np.asarray(values, dtype=float)
    if e.shape != (p.N_CHANNELS,):
        raise CommandError(f"{where}: expected {p.N_CHANNELS} efforts, got {e.size}")
    if not np.all(np.isfinite(e)):
        raise CommandError(f"{where}: efforts must be finite, got {e.tolist()}")
    bad = np.flatnonzero((e < 0) | (e > tension_max))
    if bad.size:
        i = int(bad[0])
        raise CommandError(f"{where}: {JOINT_NAMES[i]} = {e[i]:g} N is outside "
                           f"[0, {tension_max[i]:g}] N")
    return e


def constant_setpoint(names: Sequence[str], efforts: Sequence[float], tension_max: np.ndarray,
                      now: float, sent_wall: float | None = None, epoch: int = 0) -> Setpoint:
    """Validate a JointState-style command (names + efforts); raises CommandError."""
    where = "tension_command"
    if len(names) and len(names) != len(efforts):
        raise CommandError(f"{where}: {len(names)} names but {len(efforts)} efforts")
    order = _order(names, where)
    e = _check_efforts(efforts, where, tension_max)[order]
    return Setpoint(e, now, sent_wall, epoch)


def trajectory_command(names: Sequence[str], times: Sequence[float],
                       efforts: Sequence[Sequence[float]], tension_max: np.ndarray,
                       start: float, now: float, sent_wall: float | None = None,
                       epoch: int = 0) -> TrajectoryCommand:
    """Validate a JointTrajectory-style command; raises CommandError."""
    where = "tension_trajectory"
    if len(times) == 0:
        raise CommandError(f"{where}: no points")
    if len(names) == 0:
        raise CommandError(f"{where}: joint_names is empty")
    order = _order(names, where)
    t = np.asarray(times, dtype=float)
    if not np.all(np.isfinite(t)) or np.any(t < 0) or np.any(np.diff(t) <= 0):
        raise CommandError(f"{where}: time_from_start must be >= 0 and strictly increasing, "
                           f"got {t.tolist()}")
    rows = []
    for k, e in enumerate(efforts):
        if len(e) != len(names):
            raise CommandError(f"{where}: point {k} has {len(e)} efforts for {len(names)} "
                               "joints")
        rows.append(_check_efforts(e, f"{where} point {k}", tension_max)[order])
    return TrajectoryCommand(t, np.array(rows), start, now, sent_wall, epoch)


_MOTORS_ENABLED = int(p.StatusFlags.MOTORS_ENABLED)
_NO_RATE = np.zeros(p.N_CHANNELS)  # the planned rate of a constant command
_NO_RATE.flags.writeable = False


def _p(values, q: float) -> float:
    return float(np.percentile(np.asarray(values), q)) if len(values) else math.nan


# --------------------------------------------------------------------- snapshot
@dataclass(frozen=True)
class LoopStats:
    rate_hz: float = 0.0
    period_p50_ms: float = 0.0
    jitter_p50_ms: float = 0.0
    jitter_p99_ms: float = 0.0
    jitter_max_ms: float = 0.0
    # the period jitter split by the device's own clock (each STATE's timestamp_us): the
    # device's sending (|its period - nominal|) and this host's share (|the period seen
    # here - the device's period for the same STATEs|): with a microcontroller the first
    # is microseconds, with the simulated device it is a Python process's
    device_jitter_p99_ms: float = 0.0
    host_jitter_p99_ms: float = 0.0
    compute_p99_ms: float = 0.0          # STATE read -> COMMAND written
    round_trip_p50_ms: float = 0.0       # device-measured STATE sent -> COMMAND received
    command_latency_ms: float = math.nan   # p50, setpoint accepted -> first COMMAND with it
    command_latency_p99_ms: float = math.nan
    command_latency_wall_ms: float = math.nan  # p50, sender's stamp -> first COMMAND with it
    command_latency_wall_p99_ms: float = math.nan
    skipped_states: int = 0              # STATE frames superseded before being answered


@dataclass(frozen=True)
class Snapshot:
    """What the node publishes; replaced as a whole by the control thread."""

    stamp: float = 0.0          # node-clock time of the reading (s)
    sample: int = 0
    position: np.ndarray = field(default_factory=lambda: np.zeros(p.N_CHANNELS))
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(p.N_CHANNELS))
    tension: np.ndarray = field(default_factory=lambda: np.zeros(p.N_CHANNELS))
    tension_setpoint: np.ndarray = field(default_factory=lambda: np.zeros(p.N_CHANNELS))
    duty: np.ndarray = field(default_factory=lambda: np.zeros(p.N_CHANNELS))
    desired: np.ndarray = field(default_factory=lambda: np.zeros(p.N_CHANNELS))  # N
    desired_rate: np.ndarray = field(default_factory=lambda: np.zeros(p.N_CHANNELS))  # N/s
    device_status: int = 0
    channel_faults: int = 0
    motors_on: bool = False


@dataclass
class DriverConfig:
    port: str
    calibration: Calibration
    controller: ControllerConfig
    baudrate: int = 2_000_000
    link_timeout: float = 0.05
    command_timeout: float = 1.0
    handshake_timeout: float = 0.5
    reconnect_min: float = 0.05
    reconnect_max: float = 1.0
    recovery_frames: int = 50
    stall_timeout: float = 0.5
    stuck_load_cell_samples: int = 200   # identical raw readings in a row -> fault; 0 = off
    compliance_period: int = 20           # ticks between compliance updates
    tare_samples: int = 100
    realtime_priority: int = 20
    max_start_delay: float = 5.0          # s, a trajectory starting later is rejected
    #: the tick's arithmetic compiled (hardware/_kernel.pyx): None = where it was built,
    #: False = the pure-Python reference
    compiled: bool | None = None


class DriverCore:
    """Serial link + control thread.  Thread-safe entry points for the node."""

    def __init__(self, config: DriverConfig,
                 compliance_fn: Callable[[np.ndarray], np.ndarray] | None = None,
                 log: Callable[[str, str], None] | None = None,
                 clock: Callable[[], float] | None = None,
                 monotonic: Callable[[], float] | None = None) -> None:
        self.config = config
        # trajectory times and state stamps are on this clock (the node's: sim time
        # works); the link and dead-man timeouts stay on ``monotonic`` (time.monotonic;
        # a test stepping a simulated device gives its own)
        self.clock = clock or time.monotonic
        self.monotonic = monotonic or time.monotonic
        self.calibration = config.calibration
        self.controller = TensionController(config.controller, compiled=config.compiled)
        self.compliance_fn = compliance_fn
        self._log = log or (lambda level, msg: None)
        self.decoder = p.FrameDecoder(accept={p.FrameType.INFO, p.FrameType.STATE},
                                      compiled=config.compiled)
        self.writer = p.FrameWriter(compiled=config.compiled)
        self.port: serial.SerialBase | None = None
        self._fd: int | None = None  # the port's file descriptor, if it has one
        self.info: p.Info | None = None
        self._write_lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        # hand-offs from callbacks: single reference assignments
        self.setpoint: Setpoint | TrajectoryCommand | None = None
        # every event that must stop motion (link loss, e-stop, fault, disable) starts a
        # new epoch; a command or an enable accepted in an older epoch never counts.  A
        # request reads the epoch before its checks and carries it: a drop that happens
        # between the checks and the hand-over (the control thread runs meanwhile) voids
        # it, without a lock between the callbacks and the loop
        self.epoch = 0
        self._enabled_epoch = -1  # the epoch of the last accepted enable
        self.drop_reason = ""
        self.running: tuple[TrajectoryCommand, Spliced] | None = None  # set by the thread
        self.snapshot = Snapshot()
        # safety state (written by the thread, read by the node)
        self.link_state = "closed"       # closed | ok | lost | disconnected
        self.link_reason = ""
        self.fault: str = ""             # latched: '' or the reason
        self.estopped = False
        self.command_state = "none"      # none | active | stale | trajectory | holding
        self.rejected_commands = 0
        self.last_rejection = ""
        self.reconnects = 0
        self.tx_timeouts = 0
        self.host_stalls = 0
        self._lost_cause = ""
        self.link_losses = 0
        self.safe_since: float | None = None  # monotonic time the last safe state began
        self.channel_fault_names: list[str] = []
        self._tare_request: tuple[threading.Event, list] | None = None
        # (period seen here, the device's period for the same STATEs by their stamps), s;
        # one deque of pairs: the node's thread reads it while this thread appends
        self._periods: deque[tuple[float, float]] = deque(maxlen=2000)
        self._compute: deque[float] = deque(maxlen=2000)
        self._round_trips: deque[int] = deque(maxlen=2000)
        self._latency: deque[float] = deque(maxlen=500)       # accepted -> first COMMAND, ms
        self._latency_wall: deque[float] = deque(maxlen=500)  # sender stamp -> first COMMAND
        self._skipped = 0
        self._stall_timer = np.zeros(p.N_CHANNELS)
        self._last_counts: np.ndarray | None = None
        self._last_raw: np.ndarray | None = None
        self._last_sample: int | None = None
        self._same_raw = np.zeros(p.N_CHANNELS, dtype=int)
        self._compliance_for: np.ndarray | None = None  # the t_ref of the compliance
        self._last_valid = self.monotonic()
        self._valid_streak = 0
        self.reset_loop()

    # ------------------------------------------------------------------ link
    def open(self) -> p.Info:
        """Open the port and handshake (configure); raises LinkError with the reason."""
        cfg = self.config
        try:
            port = serial.serial_for_url(cfg.port, baudrate=cfg.baudrate, timeout=_READ_TIMEOUT,
                                         write_timeout=_WRITE_TIMEOUT)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise LinkError(f"cannot open port {cfg.port!r}: {exc}") from exc
        try:
            port.reset_input_buffer()
            info = self._handshake(port)
        except (serial.SerialException, OSError) as exc:
            port.close()
            raise LinkError(f"port {cfg.port!r} failed during the handshake: {exc}") from exc
        except LinkError:
            port.close()
            raise
        self.port, self.info = port, info
        try:  # a device path or pty has a file descriptor; loop:// and socket:// do not
            self._fd: int | None = port.fileno()
        except (AttributeError, OSError, ValueError):
            self._fd = None
        self.decoder.reset()
        self.link_state, self.link_reason = "ok", ""
        self._last_valid = self.monotonic()
        self._valid_streak = cfg.recovery_frames
        return info

    def _handshake(self, port: serial.SerialBase) -> p.Info:
        token = int(time.monotonic_ns() & 0xFFFFFFFF)
        decoder = p.FrameDecoder(accept={p.FrameType.INFO, p.FrameType.STATE})
        deadline = self.monotonic() + self.config.handshake_timeout
        next_hello = 0.0
        while self.monotonic() < deadline:
            if self.monotonic() >= next_hello:
                port.write(self.writer.encode(p.Hello(p.PROTOCOL_VERSION, token)))
                next_hello = self.monotonic() + 0.05
            for frame in decoder.feed(port.read(max(1, port.in_waiting))):
                if frame.type == p.FrameType.INFO:
                    info = frame.message()
                    if info.host_token != token:
                        continue
                    if info.protocol_version != p.PROTOCOL_VERSION:
                        raise LinkError(f"device speaks protocol {info.protocol_version}, "
                                        f"this driver {p.PROTOCOL_VERSION}")
                    if info.channels != p.N_CHANNELS:
                        raise LinkError(f"device has {info.channels} channels, expected "
                                        f"{p.N_CHANNELS}")
                    return info
        what = "corrupt reply" if decoder.stats.bytes else "no reply"
        raise LinkError(f"handshake on {self.config.port!r} timed out after "
                        f"{self.config.handshake_timeout:g} s ({what}; "
                        f"{decoder.stats.bytes} bytes, {decoder.stats.bad_frames} bad frames)")

    def _close_port(self) -> None:
        with self._write_lock:  # a write in flight finishes on the open descriptor
            if self.port is not None:
                with contextlib.suppress(serial.SerialException, OSError):
                    self.port.close()
            self.port = None
            self._fd = None

    def _send(self, command: p.Command) -> None:
        self._write(self.writer.encode(command))

    def _write(self, data: bytes) -> None:
        """Write one frame: on a file descriptor with one ``write`` (pyserial's write
        with a write timeout polls the port after every write, a second system call per
        tick), waiting for room only when the device does not read; raises
        ``SerialTimeoutException`` after ``_WRITE_TIMEOUT`` as pyserial does."""
        port = self.port  # the control thread may drop it meanwhile (a closed port raises)
        if port is None:
            return
        with self._write_lock:
            fd = self._fd
            if fd is None:
                port.write(data)
                return
            view = memoryview(data)
            deadline = None
            while view:
                with contextlib.suppress(BlockingIOError):  # no room yet: wait below
                    view = view[os.write(fd, view):]
                if not view:
                    return
                now = time.monotonic()
                deadline = deadline or now + _WRITE_TIMEOUT
                if now >= deadline or not select.select([], [fd], [], deadline - now)[1]:
                    raise serial.SerialTimeoutException("Write timeout")

    # ------------------------------------------------------------------ thread
    def start(self) -> None:
        if self._thread is not None:
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="driver-control", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._drop("driver stopped")
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self._thread = None
        with contextlib.suppress(serial.SerialException, OSError):
            self._send(p.Command(False, 0))
        self._close_port()
        self.link_state = "closed"

    def _run(self) -> None:
        self.scheduling = make_thread_realtime(self.config.realtime_priority)
        self._log("info", f"control thread: {self.scheduling}")
        self.reset_loop()
        while not self._stop.is_set():
            wait = self.service()
            if wait > 0:
                self._stop.wait(wait)

    def reset_loop(self) -> None:
        """The control loop's own state, as at the start of the thread."""
        self._backoff = self.config.reconnect_min
        self._next_attempt = 0.0
        self._last_tick: float | None = None
        self._last_stamp_us = 0  # the device clock of the STATE answered at _last_tick
        self._last_read = self.monotonic()
        self._next_keepalive = 0.0

    def service(self) -> float:
        """One pass of the control thread: reconnect if the port is gone, else read what
        the device sent (waiting at most ``_READ_TIMEOUT``) and answer the newest STATE.
        Returns how long to wait before the next pass (s; 0 = at once).  The thread calls
        it in a loop; a test may call it itself, in step with a simulated device."""
        if self.port is None:
            return self._reconnect()
        try:
            data = self._read()
        except (serial.SerialException, OSError, TypeError) as exc:
            # TypeError: pyserial's posix read on a vanished pty (fd gone) may raise it
            self._port_lost(f"port {self.config.port!r} vanished: {exc}")
            return 0.0
        self._answer(data, self.monotonic())
        return 0.0

    def _read(self) -> bytes:
        """Every byte the device has sent, waiting at most ``_READ_TIMEOUT`` for the
        first: one ``select`` and one ``read`` on a file descriptor (pyserial's
        ``read(1)`` returns the first byte of a frame alone, and the rest of the frame
        took a pass of its own); a pyserial URL without one reads through pyserial."""
        fd = self._fd
        if fd is None:
            return self.port.read(max(1, self.port.in_waiting))
        if not select.select([fd], [], [], _READ_TIMEOUT)[0]:
            return b""
        try:
            data = os.read(fd, 65536)
        except (BlockingIOError, InterruptedError):
            return b""
        if not data:  # readable but empty: the device is gone (as pyserial reports it)
            raise serial.SerialException("device reports readiness to read but returned "
                                         "no data (device disconnected?)")
        return data

    def _reconnect(self) -> float:
        now = self.monotonic()
        if now < self._next_attempt:
            return min(0.01, self._next_attempt - now)
        try:
            info = self.open()
        except LinkError as exc:
            self.link_reason = (f"{self._lost_cause}; reconnecting (next try in "
                                f"{self._backoff:g} s): {exc}")
            self._next_attempt = self.monotonic() + self._backoff
            self._backoff = min(self._backoff * 2, self.config.reconnect_max)
            return 0.0
        self.reconnects += 1
        self._backoff = self.config.reconnect_min
        self._valid_streak = 0
        self.link_state = "lost"  # resumes after recovery_frames valid frames
        self.link_reason = "reconnected, waiting for a steady stream"
        self._log("info", f"reconnected to {self.config.port} (firmware "
                          f"{'.'.join(map(str, info.firmware_version))})")
        self._last_tick = None
        # the time the port was gone is no stall of this thread (its next read would
        # count it as one, and push the link timeout out by the outage)
        self._last_read = self.monotonic()
        return 0.0

    def _answer(self, data: bytes, now: float) -> None:
        """Bytes read at ``now``: answer the newest STATE, or watch the link timeout."""
        # Time this thread itself did not run (the host was stalled) is not silence
        # of the device: it does not count toward the link timeout.  The device's
        # watchdog keeps the arm safe across a host stall.
        unattended = now - self._last_read - _READ_TIMEOUT
        if unattended > 0.01:
            self._last_valid += unattended
            self.host_stalls += 1
        self._last_read = now
        states = [f for f in self.decoder.feed(data) if f.type == p.FrameType.STATE]
        if len(states) > 1:  # only the newest is answered, but every reading counts
            self._check_skipped(states[:-1], now)
        if states:
            self._last_valid = now
            self._valid_streak += len(states)
            self._skipped += len(states) - 1
            state = states[-1].message()
            if self._last_tick is not None:
                self._periods.append((now - self._last_tick, (
                    (state.timestamp_us - self._last_stamp_us) & 0xFFFFFFFF) * 1e-6))
            self._last_tick, self._last_stamp_us = now, state.timestamp_us
            try:
                self._tick(state, now)
            except serial.SerialTimeoutException:
                self.tx_timeouts += 1  # device not reading: the link timeout decides
            except (serial.SerialException, OSError) as exc:
                self._port_lost(f"port {self.config.port!r} vanished (write failed: {exc})")
                return
            self._compute.append(self.monotonic() - now)
        elif now - self._last_valid > self.config.link_timeout:
            if self.link_state == "ok":
                what = "corrupt reply" if self.decoder.bytes_since_valid else "no reply"
                self._link_lost(f"{what}: no valid frame for "
                                f"{(now - self._last_valid) * 1e3:.0f} ms "
                                f"({self.decoder.bytes_since_valid} bytes since)")
            self._valid_streak = 0
            self._last_tick = None
            if now >= self._next_keepalive:  # keep the device streaming and its motors off
                try:
                    self._send(p.Command(False, 0))
                    self._write(self.writer.encode(p.Hello(p.PROTOCOL_VERSION, 0)))
                except serial.SerialTimeoutException:
                    self.tx_timeouts += 1
                except (serial.SerialException, OSError) as exc:
                    self._port_lost(f"port {self.config.port!r} vanished (write failed: {exc})")
                self._next_keepalive = now + 0.02

    def _enter_safe(self, now: float) -> None:
        self.controller.reset()
        self.snapshot = replace(self.snapshot, motors_on=False, duty=np.zeros(p.N_CHANNELS))
        if self.safe_since is None:
            self.safe_since = now

    @property
    def enable_requested(self) -> bool:
        """An enable was accepted and nothing has dropped it since."""
        return self._enabled_epoch == self.epoch

    def _drop(self, reason: str) -> None:
        """Stop for good: motors stay off until ``enable``, no command survives."""
        self.epoch += 1  # voids the enable and every command accepted so far
        had = self.setpoint is not None
        self.setpoint = None
        self.running = None
        # what /diagnostics report: the loop sets it each tick, but no tick runs while
        # the port is gone (a dropped trajectory was reported as running meanwhile)
        self.command_state = "none"
        self.drop_reason = reason
        if had:
            self._log("warn", f"command dropped ({reason}); motors stay off until enable")

    def _link_lost(self, reason: str) -> None:
        self.link_state, self.link_reason = "lost", reason
        self.link_losses += 1
        self._drop(f"link lost: {reason}")
        self._enter_safe(self.monotonic())
        self._log("error", f"link lost, motors off: {reason}")
        with contextlib.suppress(serial.SerialException, OSError):
            self._send(p.Command(False, 0))

    def _port_lost(self, reason: str) -> None:
        self._close_port()
        if self.link_state != "disconnected":
            self.link_losses += 1
            self._log("error", f"{reason}; motors off, reconnecting")
            self._drop(f"link lost: {reason}")
        self.link_state, self.link_reason = "disconnected", reason
        self._lost_cause = reason
        self._enter_safe(self.monotonic())

    # ------------------------------------------------------------------ control
    def _tick(self, state: p.State, now: float) -> None:
        cfg = self.config
        if self.link_state != "ok" and self._valid_streak >= cfg.recovery_frames:
            self._log("info", "link recovered")
            self.link_state, self.link_reason = "ok", ""
        counts = state.encoder_counts.astype(float)
        tension = self.calibration.tension(state.load_cell_raw)
        self._round_trips.append(state.round_trip_us)
        if self._tare_request is not None:
            self._collect_tare(state.load_cell_raw)
        setpoint = self.setpoint
        if setpoint is not None and setpoint.epoch != self.epoch:
            setpoint = None  # accepted just before a drop: never run
        clock_now = self.clock()
        rate = _NO_RATE
        if setpoint is None:
            command = cfg.controller.tension_min
            self.command_state = "none"
            self.running = None
        elif isinstance(setpoint, TrajectoryCommand):
            running = self.running
            if running is None or running[0] is not setpoint:
                # spliced from the setpoint in force: the command does not step
                running = (setpoint, splice(setpoint.times, setpoint.efforts, setpoint.start,
                                            clock_now, self.controller.t_ref.copy()))
                self.running = running
            command, rate = running[1].sample(clock_now)
            self.command_state = "trajectory" if clock_now < running[1].end else "holding"
        elif now > setpoint.expires(cfg.command_timeout):
            command = cfg.controller.tension_min
            if self.command_state != "stale":
                self._log("warn", f"command older than {cfg.command_timeout:g} s: holding "
                                  "the safe pretension")
            self.command_state = "stale"
            self.running = None
        else:
            command = setpoint.tensions
            self.command_state = "active"
            self.running = None
        over = tension > cfg.controller.abort_tension
        if np.count_nonzero(over) and not self.fault:
            names = [JOINT_NAMES[i] for i in np.flatnonzero(over)]
            self._latch(f"tension above abort limit on {names}: "
                        f"{np.round(tension[over], 1).tolist()} N", now)
        # the time since the last answered STATE, from the device's tick counter: after
        # a stall several STATEs are answered by one tick, and the loop must know it
        period = 1.0 / self.info.state_rate_hz if self.info else 1e-3
        ticks = ((state.sample - self._last_sample) & 0xFFFFFFFF) \
            if self._last_sample is not None else 1
        self._last_sample = state.sample
        dt = period * ticks if 0 < ticks <= 50 else period
        self._check_stall(counts, dt, now)
        self._check_stuck_load_cells(state.load_cell_raw, now)
        motors = (self.enable_requested and not self.fault and not self.estopped
                  and self.link_state == "ok")
        if motors:
            self.safe_since = None
        elif self.safe_since is None:
            self.safe_since = now
        if (self.compliance_fn is not None and motors
                and state.sample % cfg.compliance_period == 0
                and not np.array_equal(self.controller.t_ref, self._compliance_for)):
            # the compliance is a function of the setpoint alone: at rest (a constant
            # setpoint) the last one holds exactly
            self._compliance_for = self.controller.t_ref
            self.controller.set_compliance(self.compliance_fn(self.controller.t_ref))
        # the controller runs only while the device applies its duties: after its
        # watchdog stopped the motors (this thread did not answer in time) it restarts
        # from where the arm is, as after an enable, instead of from a reference the
        # motors did not follow meanwhile (a burst of full duty when they resume)
        driving = motors and bool(state.status & _MOTORS_ENABLED)
        out = self.controller.step(counts, tension, command, dt, driving, tension_rate=rate)
        self._send(p.Command(motors, state.sample, out.duty))
        if setpoint is not None and motors and getattr(self, "_latency_for", None) is not setpoint:
            self._latency_for = setpoint
            self._latency.append((self.monotonic() - setpoint.received) * 1e3)
            if setpoint.sent_wall:
                self._latency_wall.append((time.time() - setpoint.sent_wall) * 1e3)
        self.snapshot = Snapshot(clock_now, state.sample,
                                 self.calibration.displacement(counts),
                                 self.controller.velocity * cfg.controller.metres_per_count,
                                 tension, out.tension_setpoint, out.duty,
                                 self.controller.clip_command(command), rate, state.status,
                                 state.channel_faults, motors)

    def _check_skipped(self, frames: list[p.Frame], now: float) -> None:
        """The abort rule on the STATEs a stall of this thread made it skip (it answers
        the newest only): a spike of a few samples must not pass unseen in between."""
        if self.fault:
            return
        for frame in frames:
            tension = self.calibration.tension(frame.message().load_cell_raw)
            over = tension > self.config.controller.abort_tension
            if np.count_nonzero(over):
                names = [JOINT_NAMES[i] for i in np.flatnonzero(over)]
                self._latch(f"tension above abort limit on {names}: "
                            f"{np.round(tension[over], 1).tolist()} N (in a skipped reading)",
                            now)
                return

    def _check_stall(self, counts: np.ndarray, dt: float, now: float) -> None:
        """A motor driven at full duty whose encoder does not move is stalled."""
        last = self._last_counts
        self._last_counts = counts
        duty = self.snapshot.duty
        if last is None or not self.snapshot.motors_on:
            self._stall_timer[:] = 0
            return
        stuck = np.abs(duty) > 0.9
        if np.count_nonzero(stuck):  # only a motor at full duty can be stalled
            stuck &= np.abs(counts - last) < 1
        if not np.count_nonzero(stuck):
            if np.count_nonzero(self._stall_timer):
                self._stall_timer = np.zeros(p.N_CHANNELS)
            return
        self._stall_timer = (self._stall_timer + dt) * stuck
        stalled = self._stall_timer > self.config.stall_timeout
        if np.count_nonzero(stalled) and not self.fault:
            names = [JOINT_NAMES[i] for i in np.flatnonzero(stalled)]
            self.channel_fault_names = names
            self._latch(f"motor stalled on {names}: full duty for "
                        f"{self.config.stall_timeout:g} s without encoder motion", now)

    def _check_stuck_load_cells(self, raw: np.ndarray, now: float) -> None:
        """A live load cell never repeats its raw reading for long (ADC noise is several
        counts); a frozen one would let the tension loop wind a tendon without limit."""
        limit = self.config.stuck_load_cell_samples
        if limit <= 0:
            return
        last = self._last_raw
        self._last_raw = raw
        if last is None:
            return
        self._same_raw = (self._same_raw + 1) * (raw == last)
        stuck = self._same_raw >= limit
        if np.count_nonzero(stuck) and self.snapshot.motors_on and not self.fault:
            names = [JOINT_NAMES[i] for i in np.flatnonzero(stuck)]
            self.channel_fault_names = names
            self._latch(f"load cell stuck on {names}: the same raw reading {limit} times "
                        "in a row", now)

    def _latch(self, reason: str, now: float) -> None:
        self.fault = reason
        self._drop(f"fault: {reason}")
        self._enter_safe(now)
        self._log("error", f"fault latched, motors off: {reason}")

    def _collect_tare(self, raw: np.ndarray) -> None:
        event, samples = self._tare_request
        samples.append(raw.astype(float))
        if len(samples) >= self.config.tare_samples:
            self._tare_request = None
            event.set()

    # ------------------------------------------------------------------ requests
    def set_enabled(self, enabled: bool) -> tuple[bool, str]:
        if not enabled:
            self._drop("motors disabled")
            return True, "motors disabled"
        epoch = self.epoch  # before the checks: a drop after them voids this enable
        why = self.cannot_enable()
        if why:
            return False, why
        self._enabled_epoch = epoch
        if self.epoch != epoch:
            return False, f"not enabled: {self.drop_reason} meanwhile"
        if self.link_state != "ok":
            return True, f"enabled; motors start when the link recovers ({self.link_reason})"
        return True, "motors enabled"

    def cannot_enable(self) -> str:
        """'' if ``enable`` would be accepted now, else why not."""
        if self.estopped or self.fault:
            return ("cannot enable: " + ("emergency stop" if self.estopped else
                                         f"fault latched ({self.fault})")
                    + " - call reset_fault first")
        if self.port is None or self.link_state == "disconnected":
            return f"cannot enable: link is {self.link_state} ({self.link_reason})"
        return ""

    def cannot_run(self) -> str:
        """'' if a trajectory would run now, else why not."""
        if self.estopped:
            return "emergency stop latched (reset_fault, then enable)"
        if self.fault:
            return f"fault latched: {self.fault} (reset_fault, then enable)"
        if self.port is None or self.link_state != "ok":
            return f"link {self.link_state}" + (f": {self.link_reason}" if self.link_reason
                                                 else "")
        if not self.enable_requested:
            why = f" since {self.drop_reason}" if self.drop_reason else ""
            return f"motors off{why} (call enable)"
        return ""

    def submit_command(self, names: Sequence[str], efforts: Sequence[float],
                       sent_wall: float | None = None) -> Setpoint:
        """Validate a streamed tension command and make it the one in force (a running
        trajectory ends here); raises CommandError with the reason."""
        epoch = self.epoch
        command = constant_setpoint(names, efforts, self.config.controller.tension_max,
                                    self.monotonic(), sent_wall, epoch)
        self.setpoint = command
        self._check_epoch(epoch, "tension_command")
        return command

    def _check_epoch(self, epoch: int, what: str) -> None:
        """Tell the sender when a drop came between its checks and the hand-over (the
        loop never runs such a command: it is of an older epoch)."""
        if self.epoch != epoch:
            raise CommandError(f"{what} dropped before it ran: {self.drop_reason}")

    def submit_trajectory(self, names: Sequence[str], times: Sequence[float],
                          efforts: Sequence[Sequence[float]], stamp: float | None,
                          sent_wall: float | None = None) -> tuple[TrajectoryCommand, str]:
        """Validate and hand a trajectory to the loop, replacing the running command.

        ``stamp`` is its start on :attr:`clock` (None = now).  Returns the command and a
        warning ('' if none); raises CommandError with the reason it was refused.
        """
        epoch = self.epoch  # before the checks: a drop after them voids this command
        why = self.cannot_run()
        if why:
            raise CommandError(f"tension_trajectory refused: {why}")
        now = self.clock()
        try:
            start, warning = resolve_start(stamp, now, self.config.max_start_delay)
        except TrajectoryError as exc:
            raise CommandError(f"tension_trajectory: {exc}") from exc
        command = trajectory_command(names, times, efforts, self.config.controller.tension_max,
                                     start, self.monotonic(), sent_wall, epoch)
        self.setpoint = command
        self._check_epoch(epoch, "tension_trajectory")
        return command, warning

    def hold(self) -> TrajectoryCommand | None:
        """Hold the command in force (a cancelled trajectory); None if nothing runs."""
        epoch = self.epoch  # before the check, as for a trajectory
        if self.cannot_run():
            return None
        command = TrajectoryCommand(np.zeros(0), np.zeros((0, p.N_CHANNELS)), self.clock(),
                                    self.monotonic(), None, epoch)
        self.setpoint = command
        return command if self.epoch == epoch else None

    def trajectory_status(self, command: TrajectoryCommand) -> tuple[str, str]:
        """What became of ``command``: (state, detail).

        state: ``pending`` (not adopted yet), ``running``, ``holding`` (past its last
        point), ``replaced`` (a newer command took over) or ``dropped`` (detail: why).
        """
        if command.epoch != self.epoch:
            return "dropped", self.drop_reason
        if self.setpoint is not command:
            return "replaced", "replaced by a newer command"
        running = self.running
        if running is None or running[0] is not command:
            return "pending", ""
        return ("running" if self.clock() < running[1].end else "holding"), ""

    def estop(self) -> tuple[bool, str]:
        self.estopped = True
        self._drop("emergency stop")
        self._enter_safe(self.monotonic())
        try:  # do not wait for the next tick
            self._send(p.Command(False, 0))
        except (serial.SerialException, OSError) as exc:
            return True, f"emergency stop latched (could not send the stop frame: {exc})"
        self._log("warn", "emergency stop: motors off")
        return True, "emergency stop latched: motors off; reset_fault then enable to resume"

    def reset_fault(self) -> tuple[bool, str]:
        tension = self.snapshot.tension
        over = tension > self.config.controller.abort_tension
        if over.any():
            return False, (f"cannot reset: tension still above the abort limit on "
                           f"{[JOINT_NAMES[i] for i in np.flatnonzero(over)]}")
        was = self.fault or ("emergency stop" if self.estopped else "")
        self.fault, self.estopped, self.channel_fault_names = "", False, []
        self._stall_timer[:] = 0
        self._same_raw[:] = 0
        return True, f"cleared: {was}" if was else "no fault to clear"

    def tare(self, timeout: float = 2.0) -> tuple[bool, str]:
        if self.snapshot.motors_on or self.enable_requested:
            return False, "tare needs the motors disabled and the tendons slack (enable false)"
        if self.link_state != "ok":
            return False, f"cannot tare: link is {self.link_state} ({self.link_reason})"
        event, samples = threading.Event(), []
        self._tare_request = (event, samples)
        if not event.wait(timeout):
            self._tare_request = None
            return False, f"tare timed out: only {len(samples)} readings in {timeout:g} s"
        raw = np.mean(samples, axis=0)
        self.calibration = self.calibration.tared(raw)
        self._log("info", f"tared load cells: {np.round(self.calibration.tare).tolist()}")
        return True, (f"tared {len(samples)} readings; offsets now "
                      f"{np.round(self.calibration.tare).astype(int).tolist()} counts")

    def reject(self, reason: str) -> None:
        self.rejected_commands += 1
        self.last_rejection = reason

    # ------------------------------------------------------------------ stats
    def loop_stats(self) -> LoopStats:
        # tuple(): a copy in one step while the control thread appends
        pairs = np.array(tuple(self._periods)).reshape(-1, 2)
        periods, device = pairs[:, 0], pairs[:, 1]
        compute = np.array(tuple(self._compute))
        rt = np.array(tuple(self._round_trips), dtype=float)
        if periods.size < 10:
            return replace(LoopStats(), skipped_states=self._skipped)
        nominal = 1.0 / (self.info.state_rate_hz if self.info else 1000)
        jitter = np.abs(periods - nominal) * 1e3
        return LoopStats(
            rate_hz=float(1.0 / periods.mean()),
            period_p50_ms=float(np.median(periods) * 1e3),
            jitter_p50_ms=float(np.percentile(jitter, 50)),
            jitter_p99_ms=float(np.percentile(jitter, 99)),
            jitter_max_ms=float(jitter.max()),
            device_jitter_p99_ms=float(np.percentile(np.abs(device - nominal), 99) * 1e3),
            host_jitter_p99_ms=float(np.percentile(np.abs(periods - device), 99) * 1e3),
            compute_p99_ms=float(np.percentile(compute, 99) * 1e3) if compute.size else 0.0,
            round_trip_p50_ms=float(np.median(rt) / 1e3) if rt.size else 0.0,
            command_latency_ms=_p(self._latency, 50), command_latency_p99_ms=_p(self._latency, 99),
            command_latency_wall_ms=_p(self._latency_wall, 50),
            command_latency_wall_p99_ms=_p(self._latency_wall, 99),
            skipped_states=self._skipped)

    def loop_periods(self) -> np.ndarray:
        return np.array(tuple(self._periods)).reshape(-1, 2)[:, 0]
