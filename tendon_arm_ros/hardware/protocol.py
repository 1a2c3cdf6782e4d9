"""The serial protocol between the host driver and the arm's microcontroller.

Every frame on the wire is ``COBS(body) 0x00``; the body is (little-endian)::

    offset  size  field
    0       1     type        (FrameType)
    1       1     seq         sender's sequence number, +1 per frame, wraps 255 -> 0
    2       2     length N    payload length in bytes (u16)
    4       N     payload     (layout per type, below)
    4+N     2     crc         CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection,
                              no final xor) over bytes 0 .. 4+N-1

``docs/protocol.md`` is the full specification (rates, handshake, watchdog, a worked
example).  :class:`FrameDecoder` turns an arbitrary byte stream into frames: it never
raises, resynchronises on the next ``0x00`` and counts every kind of bad frame.
"""

from __future__ import annotations

import binascii
import struct
from dataclasses import dataclass, field
from enum import IntEnum, IntFlag

import numpy as np
from cobs import cobs

try:  # the compiled tick (hardware/_kernel.pyx), where it was built
    from . import _kernel
except ImportError:
    _kernel = None

PROTOCOL_VERSION = 1
N_CHANNELS = 9
DELIMITER = b"\x00"
HEADER = struct.Struct("<BBH")
CRC = struct.Struct("<H")
MAX_PAYLOAD = 250
#: longest body (header + payload + crc) and its COBS-encoded size, delimiter excluded
MAX_BODY = HEADER.size + MAX_PAYLOAD + CRC.size
MAX_WIRE = MAX_BODY + MAX_BODY // 254 + 1
DUTY_FULL_SCALE = 32767


class FrameType(IntEnum):
    HELLO = 0x01     # host -> device: handshake request
    COMMAND = 0x02   # host -> device: nine duties + enable
    INFO = 0x81      # device -> host: handshake reply
    STATE = 0x82     # device -> host: encoder counts, load cells, status (streamed)


class StatusFlags(IntFlag):
    MOTORS_ENABLED = 0x0001    # the device is applying the commanded duties
    WATCHDOG_TRIPPED = 0x0002  # no valid COMMAND within the watchdog time: duties forced to 0
    CHANNEL_FAULT = 0x0004     # at least one bit of channel_faults is set
    RX_ERROR = 0x0008          # the device has discarded at least one bad frame since boot


def crc16(data: bytes, init: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE (``binascii.crc_hqx`` is this CRC with poly 0x1021)."""
    return binascii.crc_hqx(data, init)


@dataclass(frozen=True)
class Hello:
    protocol_version: int = PROTOCOL_VERSION
    host_token: int = 0  # echoed in INFO so the host can match the reply to its request

    TYPE = FrameType.HELLO
    _S = struct.Struct("<HI")

    def pack(self) -> bytes:
        return self._S.pack(self.protocol_version, self.host_token)

    @classmethod
    def unpack(cls, payload: bytes) -> Hello:
        return cls(*cls._S.unpack(payload))


@dataclass(frozen=True)
class Info:
    protocol_version: int
    firmware_version: tuple[int, int, int]
    channels: int
    state_rate_hz: int
    watchdog_ms: int
    encoder_counts_per_rev: int
    host_token: int

    TYPE = FrameType.INFO
    _S = struct.Struct("<HBBBBHHII")

    def pack(self) -> bytes:
        return self._S.pack(self.protocol_version, *self.firmware_version, self.channels,
                            self.state_rate_hz, self.watchdog_ms, self.encoder_counts_per_rev,
                            self.host_token)

    @classmethod
    def unpack(cls, payload: bytes) -> Info:
        v, a, b, c, ch, rate, wd, cpr, tok = cls._S.unpack(payload)
        return cls(v, (a, b, c), ch, rate, wd, cpr, tok)


@dataclass(frozen=True)
class Command:
    """Nine duties in [-1, 1] (positive winds the tendon in) and the enable flag."""

    enable: bool
    ack_sample: int          # sample counter of the STATE frame this command answers
    duty: np.ndarray = field(default_factory=lambda: np.zeros(N_CHANNELS))

    TYPE = FrameType.COMMAND
    _S = struct.Struct("<BBI9h")

    def pack(self) -> bytes:
        d = np.asarray(self.duty, dtype=float)
        if np.count_nonzero(np.isfinite(d)) != d.size:
            d = np.nan_to_num(d)
        q = np.rint(np.minimum(np.maximum(d, -1.0), 1.0) * DUTY_FULL_SCALE).astype(int)
        return self._S.pack(1 if self.enable else 0, 0, self.ack_sample & 0xFFFFFFFF,
                            *q.tolist())

    @classmethod
    def unpack(cls, payload: bytes) -> Command:
        vals = cls._S.unpack(payload)
        return cls(bool(vals[0] & 1), vals[2],
                   np.asarray(vals[3:], dtype=float) / DUTY_FULL_SCALE)


@dataclass(frozen=True)
class State:
    sample: int               # +1 per STATE frame since boot (u32, wraps)
    timestamp_us: int         # device clock, microseconds (u32, wraps)
    status: int               # StatusFlags
    channel_faults: int       # bit i set: channel i (0-based) has a device-detected fault
    rx_errors: int            # bad frames the device has discarded (u16, wraps)
    round_trip_us: int        # STATE k sent -> COMMAND with ack_sample k received (saturates)
    encoder_counts: np.ndarray  # (9,) int, spool encoder counts (positive = wound in)
    load_cell_raw: np.ndarray   # (9,) int, raw load-cell ADC counts (sign-extended)

    TYPE = FrameType.STATE
    _S = struct.Struct("<IIHHHH9i9i")

    def pack(self) -> bytes:
        return self._S.pack(self.sample & 0xFFFFFFFF, self.timestamp_us & 0xFFFFFFFF,
                            self.status, self.channel_faults, self.rx_errors & 0xFFFF,
                            min(int(self.round_trip_us), 0xFFFF),
                            *np.asarray(self.encoder_counts, dtype=np.int64).tolist(),
                            *np.asarray(self.load_cell_raw, dtype=np.int64).tolist())

    @classmethod
    def unpack(cls, payload: bytes) -> State:
        v = cls._S.unpack(payload)
        return cls(v[0], v[1], v[2], v[3], v[4], v[5],
                   np.asarray(v[6:15], dtype=np.int64), np.asarray(v[15:24], dtype=np.int64))


MESSAGE_TYPES: dict[int, type] = {m.TYPE: m for m in (Hello, Info, Command, State)}
PAYLOAD_SIZES: dict[int, int] = {t: m._S.size for t, m in MESSAGE_TYPES.items()}
#: a STATE frame's size on the wire, the delimiter excluded (COBS adds one byte)
_STATE_WIRE = HEADER.size + State._S.size + CRC.size + 1


def encode_frame(frame_type: int, seq: int, payload: bytes) -> bytes:
    """Wire bytes of one frame: COBS(type, seq, length, payload, crc) + 0x00."""
    if len(payload) > MAX_PAYLOAD:
        raise ValueError(f"payload of {len(payload)} bytes exceeds the {MAX_PAYLOAD}-byte limit")
    body = HEADER.pack(frame_type, seq & 0xFF, len(payload)) + payload
    return cobs.encode(body + CRC.pack(crc16(body))) + DELIMITER


def encode_message(message, seq: int) -> bytes:
    return encode_frame(message.TYPE, seq, message.pack())


class FrameWriter:
    """Encodes messages with this sender's running sequence number.

    ``compiled``: a COMMAND is encoded by the compiled kernel (hardware/_kernel.pyx: the
    same bytes as :func:`encode_message`, tested so); None = where it was built."""

    def __init__(self, compiled: bool | None = None) -> None:
        self.seq = 0
        self.compiled = (_kernel is not None) if compiled is None else compiled
        if self.compiled and _kernel is None:
            raise RuntimeError("the compiled kernel is not built")

    def encode(self, message) -> bytes:
        if self.compiled and type(message) is Command:
            data = _kernel.encode_command(self.seq, message.enable,
                                          message.ack_sample & 0xFFFFFFFF, message.duty,
                                          DUTY_FULL_SCALE)
        else:
            data = encode_message(message, self.seq)
        self.seq = (self.seq + 1) & 0xFF
        return data


@dataclass(frozen=True)
class Frame:
    type: int
    seq: int
    payload: bytes
    #: the message, where the decoder already parsed it (the compiled STATE decoder)
    parsed: object = field(default=None, compare=False, repr=False)

    def message(self):
        """The typed message (Hello/Info/Command/State); the decoder checked the size."""
        if self.parsed is not None:
            return self.parsed
        return MESSAGE_TYPES[self.type].unpack(self.payload)


@dataclass
class DecoderStats:
    frames: int = 0          # valid frames delivered
    bytes: int = 0           # bytes fed
    bad_crc: int = 0         # right length, wrong CRC
    bad_cobs: int = 0        # not a valid COBS encoding
    truncated: int = 0       # shorter than the header or than its declared length
    length_mismatch: int = 0  # longer than its declared length, or an over-long run
    bad_type: int = 0        # valid CRC, unknown type or wrong payload size for the type
    seq_gaps: int = 0        # frames missing according to the sequence numbers
    discarded_bytes: int = 0  # bytes thrown away in bad frames

    @property
    def bad_frames(self) -> int:
        return (self.bad_crc + self.bad_cobs + self.truncated + self.length_mismatch
                + self.bad_type)

    def as_dict(self) -> dict[str, int]:
        d = {k: int(v) for k, v in self.__dict__.items()}
        d["bad_frames"] = self.bad_frames
        return d


class FrameDecoder:
    """Stream decoder: feed any bytes, get the valid frames; never raises.

    A frame ends at each ``0x00``; the bytes before it are COBS-decoded and checked
    (length, CRC, known type and payload size).  Anything wrong is counted and dropped,
    and decoding resumes after the next delimiter.  ``bytes_since_valid`` tells "no
    reply" (nothing arrived) from "corrupt reply" (bytes arrived, no valid frame).

    ``compiled``: a valid STATE frame is decoded by the compiled kernel
    (hardware/_kernel.pyx: the same frame and message, tested so); any other chunk, and
    every chunk with a fault, goes through the Python checks below, which count it.
    None = where it was built.
    """

    def __init__(self, accept: set[int] | None = None, compiled: bool | None = None) -> None:
        self.stats = DecoderStats()
        self.accept = set(MESSAGE_TYPES) if accept is None else set(accept)
        self.compiled = (_kernel is not None) if compiled is None else compiled
        if self.compiled and _kernel is None:
            raise RuntimeError("the compiled kernel is not built")
        self._fast_state = self.compiled and FrameType.STATE in self.accept
        self._buffer = bytearray()
        self._last_seq: int | None = None
        self.bytes_since_valid = 0

    def reset(self) -> None:
        """Forget the partial frame and the sequence (after a reconnect); keep the counts."""
        self._buffer.clear()
        self._last_seq = None
        self.bytes_since_valid = 0

    def feed(self, data: bytes) -> list[Frame]:
        self.stats.bytes += len(data)
        self.bytes_since_valid += len(data)
        self._buffer += data
        if DELIMITER[0] not in data:
            if len(self._buffer) > MAX_WIRE:  # no delimiter for longer than any frame
                self.stats.length_mismatch += 1
                self.stats.discarded_bytes += len(self._buffer)
                self._buffer.clear()
            return []
        *chunks, rest = bytes(self._buffer).split(DELIMITER)
        self._buffer = bytearray(rest)
        frames = []
        for chunk in chunks:
            if chunk:
                frame = self._check(chunk)
                if frame is not None:
                    frames.append(frame)
        return frames

    def _reject(self, counter: str, chunk: bytes) -> None:
        setattr(self.stats, counter, getattr(self.stats, counter) + 1)
        self.stats.discarded_bytes += len(chunk) + 1

    def _check(self, chunk: bytes) -> Frame | None:
        if self._fast_state and len(chunk) == _STATE_WIRE:
            fields = _kernel.decode_state(chunk)
            if fields is not None:
                return self._valid(FrameType.STATE, fields[0], fields[1],
                                   State(*fields[2:]))
        if len(chunk) > MAX_WIRE:
            self._reject("length_mismatch", chunk)
            return None
        try:
            body = cobs.decode(chunk)
        except cobs.DecodeError:
            self._reject("bad_cobs", chunk)
            return None
        if len(body) < HEADER.size + CRC.size:
            self._reject("truncated", chunk)
            return None
        frame_type, seq, length = HEADER.unpack_from(body)
        expected = HEADER.size + length + CRC.size
        if len(body) < expected:
            self._reject("truncated", chunk)
            return None
        if len(body) > expected:
            self._reject("length_mismatch", chunk)
            return None
        (crc,) = CRC.unpack_from(body, expected - CRC.size)
        if crc != crc16(body[: expected - CRC.size]):
            self._reject("bad_crc", chunk)
            return None
        if frame_type not in self.accept or PAYLOAD_SIZES.get(frame_type) != length:
            self._reject("bad_type", chunk)
            return None
        return self._valid(frame_type, seq, body[HEADER.size: HEADER.size + length])

    def _valid(self, frame_type: int, seq: int, payload: bytes, parsed=None) -> Frame:
        if self._last_seq is not None:
            self.stats.seq_gaps += (seq - self._last_seq - 1) & 0xFF
        self._last_seq = seq
        self.stats.frames += 1
        self.bytes_since_valid = 0
        return Frame(frame_type, seq, payload, parsed)
