"""The simulated microcontroller: the device side of ``hardware/protocol.py`` around a
:class:`~tendon_arm_ros.sim.plant.TendonPlant`: handshake, 1 kHz STATE stream, COMMAND
handling, a firmware watchdog, encoder quantisation, load-cell noise and offset, and
fault injection (:class:`Faults`)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..hardware import protocol as p
from .plant import TendonPlant


@dataclass
class Faults:
    """Faults injected on request (read by the MCU every tick)."""

    drop_fraction: float = 0.0      # STATE frames not sent and COMMAND frames ignored
    corrupt_fraction: float = 0.0   # STATE frames with one byte flipped
    truncate_fraction: float = 0.0  # STATE frames cut short (their tail lost on the wire)
    stall_motor: int = 0            # 1..9: that motor's rotor is blocked; 0: none
    stuck_load_cell: int = 0        # 1..9: that load cell repeats one reading; 0: none
    stuck_load_cell_newtons: float = -1.0  # value it sticks at; < 0: its last reading
    unplugged: bool = False         # the port vanishes (pty closed) until cleared
    load_cell_spike: int = 0        # 1..9: that load cell reads a spike, then clears itself
    load_cell_spike_newtons: float = 400.0  # the spike's reading, N
    load_cell_spike_samples: int = 5        # how many STATE samples it lasts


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
        self._spike_left = 0  # samples of the current load-cell spike still to send
        self._spike_channel = 0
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
        if self.faults.truncate_fraction and self.rng.random() < self.faults.truncate_fraction:
            # bytes lost mid-frame: the receiver sees a frame shorter than it says
            data = data[:int(self.rng.integers(1, len(data) - 1))] + p.DELIMITER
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
        ch = self.faults.load_cell_spike - 1
        if 0 <= ch < p.N_CHANNELS:  # a spike starts: it lasts its samples, then clears
            self._spike_left = max(int(self.faults.load_cell_spike_samples), 1)
            self._spike_channel = ch
            self.faults.load_cell_spike = 0
        if self._spike_left > 0:
            self._spike_left -= 1
            ch = self._spike_channel
            raw[ch] = round(self.faults.load_cell_spike_newtons / s.newtons_per_count[ch]
                            + s.load_cell_offset[ch])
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
