"""Serial protocol: round trips, the documented example frame, and a fuzzed decoder."""

from __future__ import annotations

import numpy as np
import pytest
from cobs import cobs
from hypothesis import given, settings
from hypothesis import strategies as st

from tendon_arm_ros.hardware import protocol as p


def _state(sample: int = 7) -> p.State:
    return p.State(sample, 123456, int(p.StatusFlags.MOTORS_ENABLED), 0b100000001, 3, 812,
                   np.arange(9) * 1000 - 4000, np.array([1520, -830, 410, 2210, -1460, 95,
                                                         -300, 1780, 640]) + 5000)


MESSAGES = [
    p.Hello(1, 0xDEADBEEF),
    p.Info(1, (1, 2, 3), 9, 1000, 100, 16384, 0xDEADBEEF),
    p.Command(True, 41, np.linspace(-1, 1, 9)),
    _state(),
]


@pytest.mark.parametrize("message", MESSAGES, ids=lambda m: type(m).__name__)
def test_round_trip_every_frame_type(message) -> None:
    wire = p.encode_message(message, seq=200)
    assert wire.endswith(b"\x00") and wire.count(b"\x00") == 1  # COBS: one delimiter
    frames = p.FrameDecoder().feed(wire)
    assert len(frames) == 1
    assert frames[0].type == message.TYPE and frames[0].seq == 200
    back = frames[0].message()
    for name in message.__dataclass_fields__:
        a, b = getattr(message, name), getattr(back, name)
        if isinstance(a, np.ndarray):
            tol = 1.0 / p.DUTY_FULL_SCALE if name == "duty" else 0
            np.testing.assert_allclose(b, a, atol=tol)
        else:
            assert a == b, name


def test_crc_is_ccitt_false() -> None:
    assert p.crc16(b"123456789") == 0x29B1  # the catalogue check value of CRC-16/CCITT-FALSE


def test_documented_example_frame() -> None:
    """docs/protocol.md shows this exact COMMAND frame; keep the two in step."""
    duty = np.array([0.5, -0.25, 0, 0, 0, 0, 0, 0, 1.0])
    command = p.Command(True, 0x01020304, duty)
    body = p.HEADER.pack(p.FrameType.COMMAND, 5, 24) + command.pack()
    assert body.hex(" ") == ("02 05 18 00 01 00 04 03 02 01 00 40 00 e0 00 00 00 00 00 00 "
                             "00 00 00 00 00 00 ff 7f")
    assert p.crc16(body) == 0xAD32
    assert p.encode_message(command, seq=5).hex(" ") == (
        "04 02 05 18 02 01 05 04 03 02 01 02 40 02 e0 01 01 01 01 01 01 01 01 01 01 01 05 "
        "ff 7f 32 ad 00")


def test_counts_each_kind_of_bad_frame() -> None:
    good = p.encode_message(_state(1), 0)
    dec = p.FrameDecoder()
    bad_crc = bytearray(p.encode_message(_state(2), 1))
    bad_crc[10] ^= 0x01 if bad_crc[10] != 0x01 else 0x03
    truncated = p.encode_message(_state(3), 2)[:30] + b"\x00"
    wrong_type = p.encode_frame(0x55, 3, b"abc")
    frames = dec.feed(good + bytes(bad_crc) + truncated + wrong_type + b"\x01\x00" + good)
    assert [f.seq for f in frames] == [0, 0]
    s = dec.stats
    assert s.bad_crc == 1 and s.bad_type == 1 and s.truncated >= 1
    assert s.bad_frames >= 3 and s.frames == 2


def test_sequence_gaps_counted() -> None:
    dec = p.FrameDecoder()
    for seq in (0, 1, 2, 5, 6, 255, 0):
        dec.feed(p.encode_message(_state(seq), seq))
    assert dec.stats.seq_gaps == 2 + 248  # 3, 4 missing; 7 .. 254 missing
    assert dec.stats.frames == 7


def test_no_reply_vs_corrupt_reply() -> None:
    dec = p.FrameDecoder()
    dec.feed(p.encode_message(_state(), 0))
    assert dec.bytes_since_valid == 0  # silence after a good frame: "no reply"
    dec.feed(b"\x13\x37\x00\x42")
    assert dec.bytes_since_valid == 4  # bytes but no valid frame: "corrupt reply"


def test_resynchronises_mid_frame_and_after_long_garbage() -> None:
    wire = p.encode_message(_state(9), 9)
    dec = p.FrameDecoder()
    assert dec.feed(wire[5:]) == []          # joined mid-frame: that one is lost
    assert len(dec.feed(wire)) == 1          # the next is found
    assert dec.feed(bytes([0x41]) * 5000) == []  # no delimiter for longer than any frame
    assert dec.stats.length_mismatch >= 1
    assert len(dec.feed(b"\x00" + wire)) == 1


def test_split_across_reads() -> None:
    wire = b"".join(p.encode_message(_state(k), k) for k in range(20))
    dec = p.FrameDecoder()
    out = []
    for i in range(0, len(wire), 7):
        out += dec.feed(wire[i:i + 7])
    assert [f.seq for f in out] == list(range(20)) and dec.stats.bad_frames == 0


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=2000))
def test_decoder_never_raises_on_arbitrary_bytes(data: bytes) -> None:
    dec = p.FrameDecoder()
    frames = dec.feed(data)
    for f in frames:  # whatever passes the CRC must parse
        f.message()
    assert dec.stats.bytes == len(data)


@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 40), st.integers(0, 255), st.integers(0, 2)),
                max_size=12),
       st.integers(0, 2**32 - 1))
def test_decoder_recovers_every_untouched_frame(corruptions, seed) -> None:
    """Random byte flips, drops and insertions: every frame that was not touched is
    delivered intact, and the touched ones are counted, never delivered wrong."""
    rng = np.random.default_rng(seed)
    frames = [p.encode_message(_state(k), k) for k in range(40)]
    touched = set()
    wire = []
    hits = {}
    for idx, value, kind in corruptions:
        hits.setdefault(idx, []).append((value, kind))
    for k, f in enumerate(frames):
        buf = bytearray(f)
        for value, kind in hits.get(k, []):
            pos = int(rng.integers(0, len(buf)))
            if kind == 0:
                buf[pos] ^= value or 0x10
            elif kind == 1 and len(buf) > 1:
                del buf[pos]
            else:
                buf.insert(pos, value)
            touched.add(k)
        wire.append(bytes(buf))
    dec = p.FrameDecoder()
    out = dec.feed(b"".join(wire))
    seqs = [f.seq for f in out]
    # every delivered frame is an original, unmodified one
    originals = {f: k for k, f in enumerate(frames)}
    for f in out:
        assert p.encode_frame(f.type, f.seq, f.payload) in originals
    # a frame is lost only if it or (through a destroyed delimiter) its predecessor was hit
    for k in range(40):
        if k not in touched and (k - 1) not in touched:
            assert k in seqs, f"untouched frame {k} lost"
    assert dec.stats.frames == len(out)


def test_known_type_with_the_wrong_payload_size_or_not_accepted_is_rejected() -> None:
    """A frame whose CRC and length field agree is still dropped when its type is one the
    decoder does not accept, or its payload is not that type's size."""
    state_size = p.PAYLOAD_SIZES[p.FrameType.STATE]
    host = p.FrameDecoder(accept={p.FrameType.STATE})  # the host takes only STATE frames
    short_state = p.encode_frame(p.FrameType.STATE, 1, bytes(state_size - 2))
    command = p.encode_message(p.Command(True, 1), 2)  # right size, not for the host
    frames = host.feed(short_state + command + p.encode_message(_state(1), 3))
    assert [f.seq for f in frames] == [3]
    assert host.stats.bad_type == 2 and host.stats.bad_crc == 0


@settings(max_examples=300, deadline=None)
@given(st.lists(st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                          st.integers(-40000, 40000).map(lambda q: q / 2 / p.DUTY_FULL_SCALE)),
                min_size=9, max_size=9),
       st.booleans(), st.integers(0, 2 ** 40), st.integers(0, 255))
def test_the_compiled_command_frame_is_the_python_one(duty, enable, ack, seq) -> None:
    """The compiled COMMAND encoder (hardware/_kernel.pyx) gives the bytes of
    encode_message, its reference: any duty (beyond +-1, NaN, infinite, the halves that
    round to even), any sample counter (wrapped to 32 bits), any sequence number."""
    compiled, python = p.FrameWriter(compiled=True), p.FrameWriter(compiled=False)
    compiled.seq = python.seq = seq
    command = p.Command(enable, ack, np.array(duty))
    data = compiled.encode(command)
    assert data == python.encode(command) == p.encode_message(command, seq)
    assert compiled.seq == python.seq == (seq + 1) & 0xFF
    (frame,) = p.FrameDecoder().feed(data)
    assert frame.message().ack_sample == ack & 0xFFFFFFFF


def _state_fields(draw_ints) -> p.State:
    v = draw_ints
    return p.State(v[0], v[1], v[2] & 0xFFFF, v[3] & 0xFFFF, v[4] & 0xFFFF, v[5] & 0xFFFF,
                   np.array(v[6:15]), np.array(v[15:24]))


@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(
    st.lists(st.integers(-2 ** 31, 2 ** 31 - 1), min_size=24, max_size=24),
    st.integers(0, 255),
    st.sampled_from(["ok", "ok", "flip", "cut", "zero", "extra", "retype", "relength",
                     "info", "command"]),
    st.integers(0, 10 ** 6)), min_size=1, max_size=12),
    st.lists(st.integers(1, 400), min_size=1, max_size=6))
def test_the_compiled_state_decoder_is_the_python_one(frames, splits) -> None:
    """The compiled STATE decoder (hardware/_kernel.pyx) gives what the Python decoder,
    its reference, gives: the same frames and messages (every field, from any u32/i32
    value), the same counts of every kind of bad frame and the same bytes since the last
    valid one, for STATE frames intact, with a byte flipped, cut short, with a zero or a
    byte too many, of a STATE's size under another type or length (with a valid CRC),
    among INFO and COMMAND frames, fed in arbitrary pieces."""
    wire = b""
    for ints, seq, fault, at in frames:
        ints = [i & 0xFFFFFFFF for i in ints[:2]] + ints[2:]
        data = bytearray(p.encode_message(_state_fields(ints), seq))
        body = data[:-1]
        k = at % len(body)
        if fault == "flip":
            body[k] ^= 1 << (at % 8)
        elif fault == "cut":
            del body[k:]
        elif fault == "zero":
            body[k] = 0
        elif fault == "extra":
            body.insert(k, 1 + at % 255)
        elif fault in ("retype", "relength"):  # a valid CRC over a wrong type or length
            payload = p.State._S.size
            kind = (0x01, 0x02, 0x81, 0x83)[at % 4] if fault == "retype" else 0x82
            length = payload if fault == "retype" else (payload - 1, payload + 1)[at % 2]
            head = p.HEADER.pack(kind, seq, length) + bytes(data[:payload])
            body = bytearray(cobs.encode(head + p.CRC.pack(p.crc16(head))))
        elif fault == "info":
            body = bytearray(p.encode_message(p.Info(1, (1, 2, 3), 9, 1000, 100, 4096, at),
                                              seq)[:-1])
        elif fault == "command":
            body = bytearray(p.encode_message(p.Command(True, at), seq)[:-1])
        wire += bytes(body) + p.DELIMITER
    accept = {p.FrameType.INFO, p.FrameType.STATE}
    compiled = p.FrameDecoder(accept=accept, compiled=True)
    python = p.FrameDecoder(accept=accept, compiled=False)
    got, want, start = [], [], 0
    for cut in [*splits, len(wire)]:
        end = min(start + cut, len(wire))
        got += compiled.feed(wire[start:end])
        want += python.feed(wire[start:end])
        assert compiled.bytes_since_valid == python.bytes_since_valid
        start = end
    assert [(f.type, f.seq, f.payload) for f in got] == [(f.type, f.seq, f.payload)
                                                         for f in want]
    for a, b in zip(got, want, strict=True):
        ma, mb = a.message(), b.message()
        assert type(ma) is type(mb)
        if isinstance(ma, p.State):
            assert ma.encoder_counts.dtype == mb.encoder_counts.dtype == np.int64
            assert ma.load_cell_raw.dtype == mb.load_cell_raw.dtype == np.int64
            for name in ("sample", "timestamp_us", "status", "channel_faults", "rx_errors",
                         "round_trip_us"):
                assert getattr(ma, name) == getattr(mb, name), name
            assert np.array_equal(ma.encoder_counts, mb.encoder_counts)
            assert np.array_equal(ma.load_cell_raw, mb.load_cell_raw)
        else:
            assert ma == mb
    assert compiled.stats == python.stats


def test_the_decoder_decodes_states_compiled_where_the_kernel_is_built() -> None:
    from tendon_arm_ros.hardware.controller import compiled_kernel_available

    assert compiled_kernel_available()
    assert p.FrameDecoder(accept={p.FrameType.STATE}).compiled
    frame, = p.FrameDecoder().feed(p.encode_message(_state(5), 1))
    assert frame.parsed is not None and frame.message().sample == 5


def test_the_compiled_state_decoder_refuses_a_zero_inside_a_frame() -> None:
    """The compiled decoder on its own (the stream decoder splits at every zero, so it
    never hands it one): a chunk with a zero anywhere is no STATE, as cobs.decode says."""
    from tendon_arm_ros.hardware import _kernel

    chunk = p.encode_message(_state(9), 4)[:-1]
    assert _kernel.decode_state(chunk) is not None
    for k in range(len(chunk)):
        bad = chunk[:k] + b"\x00" + chunk[k + 1:]
        with pytest.raises(cobs.DecodeError):
            cobs.decode(bad)
        assert _kernel.decode_state(bad) is None, k


def test_the_compiled_state_decoder_refuses_a_zero_written_into_a_run() -> None:
    """A zero of the body written as a literal inside a COBS run (two runs merged: the
    second run's code byte replaced by 0x00, the first's code extended over it) keeps the
    chunk's length and its decoded bytes, CRC included; cobs.decode refuses it, and so
    must the compiled decoder."""
    from tendon_arm_ros.hardware import _kernel

    chunk = bytearray(p.encode_message(_state(9), 4)[:-1])
    merged = 0
    at = 0
    while at < len(chunk):
        code = chunk[at]
        nxt = at + code
        if nxt < len(chunk) and code < 0xFF and code + chunk[nxt] <= 0xFF:
            bad = bytearray(chunk)
            bad[at], bad[nxt] = code + chunk[nxt], 0
            with pytest.raises(cobs.DecodeError):
                cobs.decode(bytes(bad))
            assert _kernel.decode_state(bytes(bad)) is None, at
            merged += 1
        at = nxt
    assert merged >= 3  # the STATE has zero bytes: several runs to merge
