"""Hardware benchmarks: the frame decoder, and the driver loop with the mock running
(that half needs rclpy and lives in ``bench/ros/hardware.py``).

* decoder throughput (frames/s) against a naive per-byte decoder (a byte-at-a-time
  state machine with pure-Python COBS and a bitwise CRC), on the same stream;
* the driver's loop rate and period jitter (p50/p99/max) with mock + driver running as
  their own processes, against a bare ``time.sleep`` loop at the same rate and
  scheduling, run at the same time on the same machine;
* command-to-PWM latency (a ROS ``tension_command`` stamp -> the first COMMAND frame
  carrying it) against the plain DDS pub -> sub latency of the same message;
* the ``tendon_states`` publish rate against its 100 Hz target.
"""

from __future__ import annotations

import time

import numpy as np

from ..hardware import protocol as p
from .common import BenchRow, process_cpu_seconds

SECTION = "hardware"


def _stream(n: int) -> bytes:
    rng = np.random.default_rng(0)
    frames = []
    for k in range(n):
        state = p.State(k, k * 1000, 1, 0, 0, 500, rng.integers(-10**6, 10**6, 9),
                        rng.integers(-10**6, 10**6, 9))
        frames.append(p.encode_message(state, k))
    return b"".join(frames)


def _crc_bitwise(data: bytes) -> int:
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


class NaiveDecoder:
    """The textbook per-byte receiver (baseline only)."""

    def __init__(self) -> None:
        self.buf = bytearray()
        self.frames = 0

    def feed(self, data: bytes) -> list[tuple[int, int, bytes]]:
        out = []
        for byte in data:
            if byte != 0:
                self.buf.append(byte)
                continue
            body = bytearray()
            i, enc = 0, self.buf
            ok = True
            while i < len(enc):
                code = enc[i]
                if code == 0 or i + code > len(enc) + 1:
                    ok = False
                    break
                body += enc[i + 1:i + code]
                i += code
                if code < 0xFF and i < len(enc):
                    body.append(0)
            self.buf = bytearray()
            if not ok or len(body) < 6:
                continue
            length = body[2] | body[3] << 8
            if len(body) != 6 + length:
                continue
            if _crc_bitwise(bytes(body[:-2])) != (body[-2] | body[-1] << 8):
                continue
            out.append((body[0], body[1], bytes(body[4:-2])))
            self.frames += 1
        return out


def decoder_rows(quick: bool) -> list[BenchRow]:
    n = 2000 if quick else 20000
    stream = _stream(n)
    chunks = [stream[i:i + 4096] for i in range(0, len(stream), 4096)]

    def fast() -> int:
        dec = p.FrameDecoder()
        count = 0
        for c in chunks:
            for f in dec.feed(c):
                f.message()
                count += 1
        return count

    def naive() -> int:
        dec = NaiveDecoder()
        count = 0
        for c in chunks:
            for t, _, payload in dec.feed(c):
                p.MESSAGE_TYPES[t].unpack(payload)
                count += 1
        return count

    timings = {}
    for name, fn in (("fast", fast), ("naive", naive)):
        best = np.inf
        for _ in range(2 if quick else 3):
            t0 = time.perf_counter()
            count = fn()
            best = min(best, time.perf_counter() - t0)
        if count != n:
            raise RuntimeError(f"{name} decoder found {count} of {n} frames")
        timings[name] = n / best
    return [BenchRow(SECTION, "decoder throughput (STATE frames, parsed)", timings["fast"],
                     "frames/s", "naive per-byte decoder", timings["naive"],
                     target="> 1000 frames/s (the state stream)",
                     note=f"{n} frames of {len(stream) // n} bytes in 4 KiB reads")]


def bare_link_main(port: str) -> int:
    """A baseline process: the driver's handshake on ``port``, then a loop that answers
    every STATE the device sends with one COMMAND (motors off), as the driver's control
    thread does (one ``select``, one ``read``, one ``write`` per STATE, under the same
    scheduling) but with nothing else: what the 1 kHz link itself costs a Python thread
    on this host.  Runs until killed."""
    import os
    import select

    from ..hardware.controller import ControllerConfig
    from ..hardware.defaults import DRIVER_DEFAULTS
    from ..hardware.driver import DriverConfig, DriverCore
    from ..hardware.realtime import make_thread_realtime
    from ..hardware.sensor_calibration import Calibration
    from ..model.arm_file import load_arm

    v = DRIVER_DEFAULTS
    controller = ControllerConfig.from_values(
        kp=v["kp"], kd=v["kd"], metres_per_count=v["metres_per_count"],
        tension_min=v["tension_min"], tension_max=load_arm().limits.tension_max,
        abort_tension=v["abort_tension"])
    calibration = Calibration.from_values(v["metres_per_count"], v["newtons_per_count"],
                                          v["load_cell_offset"])
    core = DriverCore(DriverConfig(port=port, calibration=calibration, controller=controller))
    core.open()  # the handshake: the device streams STATEs from here on
    fd = core._fd
    if fd is None:
        raise RuntimeError(f"{port}: no file descriptor to read")
    make_thread_realtime(core.config.realtime_priority)
    writer = p.FrameWriter()
    while True:
        if not select.select([fd], [], [], 0.002)[0]:
            continue
        if p.DELIMITER in os.read(fd, 65536):
            os.write(fd, writer.encode(p.Command(False, 0)))


def link_floor_cpu(duration: float, repeats: int) -> list[float]:
    """% of one core of :func:`bare_link_main` answering the simulated device (in a
    process of its own, as the mock runs it) over ``repeats`` windows of ``duration`` s."""
    import subprocess
    import sys

    from ..sim.process import McuProcess, MockConfig

    device = McuProcess(MockConfig())
    code = ("import sys; from tendon_arm_ros.bench.hardware import bare_link_main; "
            "sys.exit(bare_link_main(sys.argv[1]))")
    loop = subprocess.Popen([sys.executable, "-c", code, device.port_path])
    try:
        time.sleep(3.0)  # imports, handshake, streaming
        if loop.poll() is not None:
            raise RuntimeError(f"the bare link loop exited with {loop.returncode}")
        out = []
        for _ in range(repeats):
            start, t0 = process_cpu_seconds(loop.pid), time.monotonic()
            time.sleep(duration)
            out.append(100.0 * (process_cpu_seconds(loop.pid) - start) / (time.monotonic() - t0))
        return out
    finally:
        loop.kill()
        loop.wait()
        device.stop()


def run(quick: bool = False) -> list[BenchRow]:
    """The decoder rows; the driver loop rows (rclpy) are ``bench/ros/hardware.py``'s."""
    return decoder_rows(quick)
