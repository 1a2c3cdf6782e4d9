"""The simulated microcontroller: plant mechanics, watchdog, faults, real bytes on a pty."""

from __future__ import annotations

import os
import time

import numpy as np
import pytest
import serial
import yaml
from conftest import wait_for
from hypothesis import given, settings
from hypothesis import strategies as st

from tendon_arm_ros import sim
from tendon_arm_ros.hardware import protocol as p
from tendon_arm_ros.model.arm_file import load_arm

ARM = load_arm()


def _mcu(**kw) -> sim.SimulatedMcu:
    return sim.SimulatedMcu(sim.TendonPlant(sim.ModelShapeProvider(ARM)), **kw)


def _settle_plant(plant: sim.TendonPlant, duty: np.ndarray, seconds: float) -> None:
    provider = plant.provider
    for k in range(int(seconds * 1000)):
        if k % 10 == 0:
            plant.set_shape(provider.solve(plant.tension))
        plant.step(duty, 1e-3)


def test_tension_emerges_from_motor_position() -> None:
    plant = sim.TendonPlant(sim.ModelShapeProvider(ARM))
    assert np.all(plant.tension == 0)  # slack at rest
    duty = np.zeros(9)
    duty[0] = 0.05  # 0.25 N m: wind tendon_1_1 in against its spring
    _settle_plant(plant, duty, 1.0)
    # quasi-static equilibrium: the motor torque balances the tension on the spool
    assert plant.tension[0] == pytest.approx(0.05 * 5.0 / 0.01, rel=0.02)
    assert np.all(plant.tension[1:] == 0)
    # the arm bent toward tendon_1_1: its markers moved off the axis
    assert np.linalg.norm(plant.shape.tip_position[:2]) > 1e-3


def test_shape_shortens_paths_and_couples_tendons() -> None:
    """Pulling all three tip tendons compresses the soft tip: the same take-up gives much
    less tension than on the stiff base tendons (spring in series with the arm)."""
    plant = sim.TendonPlant(sim.ModelShapeProvider(ARM))
    take_up = np.full(9, 0.002 + plant.params.initial_slack)
    plant.angle = take_up / plant.params.spool_radius
    for _ in range(50):  # the fixed point of shape and tension
        plant.set_shape(plant.provider.solve(plant.tension_at(plant.take_up)))
    t = plant.tension_at(plant.take_up)
    assert t[0] == pytest.approx(2e4 * 0.002, rel=0.05)  # base: the spring alone
    assert t[6] < 0.2 * t[0]                             # tip: the arm's compliance


def test_watchdog_zeroes_duty_without_commands() -> None:
    mcu = _mcu(watchdog_ms=100)
    mcu.receive(p.encode_message(p.Hello(), 0), now=0.0)
    mcu.receive(p.encode_message(p.Command(True, 0, np.full(9, 0.3)), 1), now=0.0)
    mcu.tick(0.05, 1e-3)
    assert mcu.enabled and np.all(mcu.duty == pytest.approx(0.3, abs=1e-4))
    mcu.tick(0.11, 1e-3)
    assert not mcu.enabled and np.all(mcu.duty == 0) and mcu.watchdog_tripped
    state = p.FrameDecoder().feed(mcu.tick(0.112, 1e-3))[0].message()
    assert state.status & p.StatusFlags.WATCHDOG_TRIPPED
    assert not state.status & p.StatusFlags.MOTORS_ENABLED
    mcu.receive(p.encode_message(p.Command(True, 0, np.full(9, 0.1)), 2), now=0.12)
    assert mcu.enabled and not mcu.watchdog_tripped


def test_streams_only_after_hello_and_reports_round_trip() -> None:
    mcu = _mcu()
    assert mcu.tick(0.0, 1e-3) is None
    replies = mcu.receive(p.encode_message(p.Hello(1, 77), 0), now=0.001)
    info = p.FrameDecoder().feed(replies[0])[0].message()
    assert (info.host_token, info.channels, info.state_rate_hz) == (77, 9, 1000)
    state = p.FrameDecoder().feed(mcu.tick(0.002, 1e-3))[0].message()
    mcu.receive(p.encode_message(p.Command(False, state.sample), 1), now=0.0025)
    assert mcu.round_trip_us == 500


def test_sensors_quantise_offset_and_noise() -> None:
    sensors = sim.SensorParams(load_cell_offset=np.full(9, 1000.0), load_cell_noise=0.05)
    mcu = _mcu(sensors=sensors)
    mcu.plant.angle = np.full(9, 1.2345)
    counts = mcu.encoder_counts()
    assert counts.dtype.kind == "i" and counts[0] == int(1.2345 / (2 * np.pi) * 16384)
    raw = np.array([mcu.load_cell_raw() for _ in range(400)])
    assert raw.dtype.kind == "i"
    assert raw.mean() == pytest.approx(1000.0, abs=5.0)          # offset, 0 N
    assert raw.std() == pytest.approx(0.05 / 1e-3, rel=0.2)      # noise in counts


def test_faults_drop_corrupt_stall_stuck() -> None:
    mcu = _mcu(seed=3)
    mcu.receive(p.encode_message(p.Hello(), 0), now=0.0)
    dec = p.FrameDecoder()
    mcu.faults.corrupt_fraction = 0.5
    for k in range(200):
        frame = mcu.tick(k * 1e-3, 1e-3)
        dec.feed(frame or b"")
    assert 50 < dec.stats.bad_frames < 150 and dec.stats.frames > 50
    mcu.faults.corrupt_fraction = 0.0
    mcu.faults.drop_fraction = 1.0
    assert all(mcu.tick(0.2 + k * 1e-3, 1e-3) is None for k in range(20))
    mcu.faults.drop_fraction = 0.0
    mcu.faults.stall_motor = 4
    mcu.receive(p.encode_message(p.Command(True, 0, np.full(9, 0.5)), 1), now=0.3)
    before = mcu.plant.angle.copy()
    for k in range(20):
        mcu.tick(0.3 + k * 1e-3, 1e-3)
    moved = mcu.plant.angle - before
    assert moved[3] == 0 and np.all(np.delete(moved, 3) > 0)
    mcu.faults.stuck_load_cell, mcu.faults.stuck_load_cell_newtons = 2, 400.0
    raws = np.array([mcu.load_cell_raw() for _ in range(5)])
    assert np.all(raws[:, 1] == round(400.0 / 1e-3))


def test_truncated_frames_and_a_load_cell_spike() -> None:
    """Truncated STATE frames reach the decoder as frames shorter than they say (counted,
    never decoded); a spike reads its value for its samples on its channel, then clears."""
    mcu = _mcu(seed=4)
    mcu.receive(p.encode_message(p.Hello(), 0), now=0.0)
    dec = p.FrameDecoder()
    mcu.faults.truncate_fraction = 1.0
    for k in range(100):
        dec.feed(mcu.tick(k * 1e-3, 1e-3) or b"")
    assert dec.stats.frames == 0 and dec.stats.truncated + dec.stats.bad_cobs == 100
    assert dec.stats.truncated > 50
    mcu.faults.truncate_fraction = 0.0
    assert dec.feed(mcu.tick(0.1, 1e-3))  # whole again
    mcu.faults.load_cell_spike, mcu.faults.load_cell_spike_samples = 3, 4
    raws = np.array([mcu.load_cell_raw() for _ in range(6)])
    spike = round(400.0 / 1e-3)
    assert np.all(raws[:4, 2] == spike) and np.all(raws[4:, 2] < 1000)
    assert np.all(np.abs(np.delete(raws, 2, axis=1)) < 1000)  # only that channel
    assert mcu.faults.load_cell_spike == 0  # cleared itself


def _open(path: str) -> serial.SerialBase:
    return serial.serial_for_url(path, timeout=0.01)


def _handshake(port: serial.SerialBase, token: int = 5) -> p.Info:
    dec = p.FrameDecoder()
    port.write(p.encode_message(p.Hello(1, token), 0))
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline:
        for f in dec.feed(port.read(4096)):
            if f.type == p.FrameType.INFO and f.message().host_token == token:
                return f.message()
    raise AssertionError("no INFO")


def test_real_bytes_over_a_pty_with_link_and_unplug(tmp_path) -> None:
    link = tmp_path / "tty_arm"
    server = sim.PtyMcuServer(_mcu(), port_link=str(link))
    server.start()
    try:
        assert os.path.realpath(link) == server.port_path
        port = _open(str(link))
        info = _handshake(port)
        assert info.channels == 9 and info.watchdog_ms == 100
        dec = p.FrameDecoder()
        states = []
        assert wait_for(lambda: states.extend(
            f for f in dec.feed(port.read(4096)) if f.type == p.FrameType.STATE)
            or len(states) > 100, 10.0)
        samples = [s.message().sample for s in states]
        assert np.all(np.diff(samples) > 0)
        # command one motor and see its encoder move
        for _ in range(100):
            port.write(p.encode_message(p.Command(True, 0, np.r_[0.2, np.zeros(8)]), 1))
            time.sleep(0.002)
        last = [f for f in dec.feed(port.read(8192)) if f.type == p.FrameType.STATE]
        assert last and last[-1].message().encoder_counts[0] > 0
        server.mcu.faults.unplugged = True
        assert wait_for(lambda: not link.exists(), 5.0)

        def read_fails() -> bool:
            try:
                port.read(100)
            except (serial.SerialException, OSError, TypeError):
                return True
            return False
        assert wait_for(read_fails, 5.0)
        port.close()
        server.mcu.faults.unplugged = False
        assert wait_for(lambda: link.exists(), 5.0)
        port = _open(str(link))
        assert _handshake(port, 9).channels == 9
        port.close()
    finally:
        server.stop()


def test_device_process_reports_telemetry_and_takes_faults() -> None:
    device = sim.McuProcess(sim.MockConfig(realtime_priority=0))
    try:
        assert device.port_path.startswith("/dev/")
        assert wait_for(lambda: device.latest is not None, 10.0)
        assert device.latest.markers.shape == (6, 3)
        np.testing.assert_allclose(device.latest.tip_position, [0, 0, -1.4], atol=0.01)
        port = _open(device.port_path)
        _handshake(port)
        device.set_faults(drop_fraction=1.0)
        time.sleep(0.1)
        port.reset_input_buffer()
        time.sleep(0.05)
        assert not any(f.type == p.FrameType.STATE
                       for f in p.FrameDecoder().feed(port.read(8192)))
        port.close()
        with pytest.raises(ValueError, match="unknown fault"):
            device.set_faults(bogus=1)
    finally:
        device.stop()
    assert not device.alive


def test_physics_shape_provider(tmp_path) -> None:
    """With a physics file the shape comes from the Cosserat simulator (gravity here)."""
    data = ARM.to_dict()
    data["physics"] = {"gravity": {"vector": [0.0, 0.0, -9.81],
                                   "linear_density": [0.3, 0.2, 0.1]},
                       "load_cell": {"bias": [0.5] * 9}}
    path = tmp_path / "physics_arm.yaml"
    path.write_text(yaml.safe_dump(data))
    arm = load_arm(path)
    provider = sim.shape_provider(arm, physics=True)
    assert isinstance(provider, sim.PhysicsShapeProvider)
    shape = provider.solve(np.full(9, 5.0))
    model = sim.ModelShapeProvider(arm).solve(np.full(9, 5.0))
    assert shape.converged and shape.markers.shape == (6, 3)
    assert np.isfinite(shape.tendon_lengths).all()
    plant = sim.TendonPlant(provider)
    duty = np.r_[np.zeros(6), np.full(3, 0.02)]
    for k in range(200):
        if k % 50 == 0:
            plant.set_shape(provider.solve(plant.tension))
        plant.step(duty, 1e-3)
    assert np.all(plant.tension[6:] > 0)
    # gravity on a hanging arm shortens it a little: the two shapes differ
    assert abs(shape.tip_position[2] - model.tip_position[2]) > 1e-5
    # the load cells carry the physics file's bias
    np.testing.assert_allclose(provider.reported_tensions(np.full(9, 3.0)), 3.5)


def test_physics_shape_provider_friction_follows_the_tension_history(tmp_path) -> None:
    """The mock's Cosserat arm with friction: the same tensions give different tips on
    the way up and on the way down (hysteresis), because the provider tracks whether
    each tendon is being pulled in or paid out."""
    data = ARM.to_dict()
    data["physics"] = {"friction": {"coefficient": 0.3}}
    path = tmp_path / "friction_arm.yaml"
    path.write_text(yaml.safe_dump(data))
    provider = sim.shape_provider(load_arm(path), physics=True)
    up = np.linspace(0.0, 60.0, 7)
    tips_up = {}
    for level in up:
        t = np.zeros(9)
        t[0] = level
        t[6] = level / 4
        tips_up[level] = provider.solve(t).tip_position
    assert np.all(provider.friction_direction[[0, 6]] == 1.0)
    gaps = []
    for level in up[::-1][1:-1]:
        t = np.zeros(9)
        t[0] = level
        t[6] = level / 4
        gaps.append(np.linalg.norm(provider.solve(t).tip_position - tips_up[level]))
    assert np.all(provider.friction_direction[[0, 6]] == -1.0)
    assert min(gaps) > 1e-5 and max(gaps) > 3e-4  # a loop, not a single curve


@settings(max_examples=100, deadline=None)
@given(st.binary(max_size=600))
def test_device_survives_arbitrary_host_bytes(data: bytes) -> None:
    """Whatever the host sends, the device keeps ticking and never raises."""
    mcu = _mcu()
    mcu.receive(p.encode_message(p.Hello(), 0), now=0.0)
    mcu.receive(data, now=0.001)
    frame = mcu.tick(0.002, 1e-3)
    assert frame is None or p.FrameDecoder().feed(frame)
    assert np.all(np.abs(mcu.duty) <= 1.0)


class _SlowProvider:
    """The paper's model, 40 ms a solve (as the Cosserat rod), recording each solve."""

    def __init__(self) -> None:
        self._model = sim.ModelShapeProvider(ARM)
        self.arm = ARM
        self.solves: list[tuple[float, float, np.ndarray]] = []  # (start, end, tensions)

    def solve(self, tensions):
        start = time.time()
        time.sleep(0.04)
        shape = self._model.solve(tensions)
        self.solves.append((start, time.time(), np.array(tensions)))
        return shape

    def reported_tensions(self, true_tensions):
        return self._model.reported_tensions(true_tensions)


def test_motion_capture_is_stamped_with_the_instant_its_shape_holds_for() -> None:
    """The markers of a shape solved from the tensions sampled at t carry t, not the
    later instant they are read (a solve, 40 ms here, and a publish period after t)."""
    provider = _SlowProvider()
    server = sim.PtyMcuServer(sim.SimulatedMcu(sim.TendonPlant(provider)), shape_rate=200.0)
    server.start()
    try:
        stamp, seen_at = 0.0, 0.0
        deadline = time.monotonic() + 5.0
        while stamp == 0.0 and time.monotonic() < deadline:  # the first solve's markers
            markers, tip, quat, stamp = server.motion_capture()
            seen_at = time.time()
            time.sleep(0.001)
        assert stamp > 0.0, "no shape solved within 5 s"
        assert markers.shape[1] == 3 and tip.shape == (3,) and quat.shape == (4,)
        # the plant's construction solved the straight arm before the server started
        start, end, _ = min((sv for sv in provider.solves if sv[0] >= stamp),
                            key=lambda sv: sv[0])
        # the stamp is when that shape's tensions were sampled: just before its solve
        # started, a solve's time (40 ms) before the markers could be read
        assert 0.0 <= start - stamp < 0.01
        assert seen_at - stamp >= 0.04 and seen_at >= end
        # at rest (no re-solve) the shape still holds for the tensions of now: stamps move on
        first = server.motion_capture()[3]
        assert wait_for(lambda: server.motion_capture()[3] > first + 0.05, 2.0)
    finally:
        server.stop()
