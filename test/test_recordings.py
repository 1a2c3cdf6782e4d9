"""Recordings: CSV and rosbag2 round trips, time matching, and every bad-file case."""

from __future__ import annotations

import json

import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from tendon_arm_ros.cli import main as cli_main
from tendon_arm_ros.model.arm_file import load_arm
from tendon_arm_ros.model.constant_curvature import ConstantCurvatureModel
from tendon_arm_ros.recordings import (
    Recording,
    RecordingError,
    read_bag,
    read_csv,
    read_recording,
    write_bag,
    write_csv,
)

STATIONS = np.array([[1, 0.5], [1, 1.0], [2, 1.0], [3, 0.25], [3, 1.0]])
TS = get_typestore(Stores.ROS2_JAZZY)


def make_recording(T: int = 40, seed: int = 0) -> Recording:
    rng = np.random.default_rng(seed)
    tensions = rng.uniform(0.0, 120.0, (T, 9))
    markers = ConstantCurvatureModel(load_arm()).markers(tensions, STATIONS)
    markers = markers + rng.normal(0, 1e-3, markers.shape)
    markers[3, 1] = np.nan  # a marker not seen
    # Times on a nanosecond grid, as bag stamps are.
    time = (1_700_000_000_000_000_000 + np.arange(T) * 20_000_000) / 1e9
    return Recording(time=time, tensions=tensions, marker_stations=STATIONS, markers=markers,
                     metadata={"operator": "test", "note": "seeded"}, source="made",
                     segment=np.arange(T) // 5)


def assert_same(a: Recording, b: Recording) -> None:
    np.testing.assert_array_equal(a.time, b.time)
    np.testing.assert_array_equal(a.tensions, b.tensions)
    np.testing.assert_array_equal(a.marker_stations, b.marker_stations)
    np.testing.assert_array_equal(a.markers, b.markers)  # NaN == NaN here
    np.testing.assert_array_equal(a.segment, b.segment)
    assert a.metadata == b.metadata


def test_recording_helpers():
    rec = make_recording()
    assert rec.n_samples == 40
    assert rec.marker_names == ["m_1_50", "m_1_100", "m_2_100", "m_3_25", "m_3_100"]
    assert rec.tip_index() == 4
    groups = rec.pose_groups()
    assert groups.tolist() == (np.arange(40) // 5).tolist()
    no_seg = Recording(rec.time, rec.tensions, rec.marker_stations, rec.markers)
    blocks = no_seg.pose_groups(n_blocks=4)
    assert blocks.tolist() == (np.arange(40) // 10).tolist()
    sub = rec.select(rec.segment == 2)
    assert sub.n_samples == 5 and np.all(sub.segment == 2)
    with pytest.raises(RecordingError, match="unknown marker station"):
        Recording(rec.time, rec.tensions, [[4, 1.2]], rec.markers[:, :1])
    with pytest.raises(RecordingError, match=r"tensions must be \(40, 9\)"):
        Recording(rec.time, rec.tensions[:, :8], rec.marker_stations, rec.markers)


def test_csv_round_trip_is_exact(tmp_path):
    rec = make_recording()
    path = write_csv(rec, tmp_path / "r.csv")
    text = path.read_text().splitlines()
    assert text[0] == "# operator: test"
    assert text[2].startswith("time,t_1_1,t_1_2,t_1_3,t_2_1,t_2_2,t_2_3,t_3_1,t_3_2,t_3_3,"
                              "segment,m_1_50_x,m_1_50_y,m_1_50_z,m_1_100_x")
    back = read_csv(path)
    assert_same(rec, back)
    assert back.skipped.total == 0


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_bag_round_trip_is_exact(tmp_path, storage):
    rec = make_recording()
    write_bag(rec, tmp_path / "bag", storage=storage)
    back = read_recording(tmp_path / "bag")
    assert_same(rec, back)
    assert back.skipped.total == 0
    # The tip also travelled as measured_tip; it is not used twice and we are told so.
    assert any("measured_tip" in n for n in back.skipped.notes)


def test_convert_command_bag_to_csv(tmp_path, capsys):
    rec = make_recording()
    write_bag(rec, tmp_path / "bag")
    assert cli_main(["convert", str(tmp_path / "bag"), "--csv", str(tmp_path / "o.csv")]) == 0
    assert_same(rec, read_csv(tmp_path / "o.csv"))
    assert cli_main(["convert", str(tmp_path / "o.csv"), "--bag", str(tmp_path / "b2"),
                     "--storage", "sqlite3"]) == 0
    assert_same(rec, read_bag(tmp_path / "b2"))
    assert cli_main(["convert", str(tmp_path / "missing.csv"), "--csv", "x.csv"]) == 2
    assert "missing.csv" in capsys.readouterr().err


# ----------------------------------------------------------------------------- bad CSVs

GOOD_HEADER = ("time,t_1_1,t_1_2,t_1_3,t_2_1,t_2_2,t_2_3,t_3_1,t_3_2,t_3_3,"
               "m_3_100_x,m_3_100_y,m_3_100_z")
ROW = "{t},1,1,1,1,1,1,1,1,1,0.01,0.02,-1.39"


@pytest.mark.parametrize(("body", "message"), [
    ("time,t_1_1,t_1_2\n0,1,1\n", r"line 1 \(header\): missing column 't_1_3'"),
    (GOOD_HEADER.replace("m_3_100_z", "m_3_100_w") + "\n", "unknown marker column 'm_3_100_w'"),
    (GOOD_HEADER.replace("m_3_100", "m_3_150") + "\n", "unknown station in column 'm_3_150_x'"),
    (GOOD_HEADER.replace(",m_3_100_z", "") + "\n", "missing column m_3_100_z"),
    (GOOD_HEADER + "\n" + ROW.format(t=0) + "\n" + ROW.format(t=0.1).replace(",1,1,1,1,1,1,1,1,1",
                                                                            ",1,1,nan,1,1,1,1,1,1")
     + "\n", r"line 3: column 't_1_3': NaN"),
    (GOOD_HEADER + "\n" + ROW.format(t=0.2) + "\n" + ROW.format(t=0.1) + "\n",
     r"line 3: time 0.1 is not after the previous row's 0.2"),
    (GOOD_HEADER + "\n" + ROW.format(t=0).replace("0.02", "") + "\n",
     "only some of x, y, z"),
    (GOOD_HEADER + "\n" + ROW.format(t=0).replace(",1,1,1,1,1,1,1,1,1", ",1,1,-30,1,1,1,1,1,1")
     + "\n", r"column 't_1_3': tension -30.0 N is more than 20 N below zero"),
    (GOOD_HEADER + "\n" + ROW.format(t=0) + ",7\n", "expected 13 fields, got 14"),
    (GOOD_HEADER + "\n" + ROW.format(t="abc") + "\n", "column 'time': not a number: 'abc'"),
    (GOOD_HEADER + "\n", "no data rows"),
    ("# only: metadata\n", "no header row"),
])
def test_bad_csv_names_file_row_and_problem(tmp_path, body, message):
    path = tmp_path / "bad.csv"
    path.write_text(body)
    with pytest.raises(RecordingError, match=message) as err:
        read_csv(path)
    assert str(path) in str(err.value)


def test_csv_blank_lines_are_counted_not_silently_dropped(tmp_path):
    path = tmp_path / "blank.csv"
    path.write_text("# rig: A\n" + GOOD_HEADER + "\n" + ROW.format(t=0) + "\n\n"
                    + ROW.format(t=0.1) + "\n")
    rec = read_csv(path)
    assert rec.n_samples == 2
    assert rec.skipped.counts["blank line"] == 1
    assert "line 4" in rec.skipped.examples["blank line"]
    assert rec.metadata == {"rig": "A"}


# ----------------------------------------------------------------------------- bad bags

def _write_raw_bag(path, messages, storage=StoragePlugin.MCAP):
    """messages: (topic, msgtype, t_ns, msg) tuples, written with rosbags directly."""
    with Writer(path, version=9, storage_plugin=storage) as w:
        conns = {}
        for topic, msgtype, t_ns, msg in messages:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, msgtype, typestore=TS)
            w.write(conns[topic], t_ns, TS.serialize_cdr(msg, msgtype))


def _hdr(t_ns, frame="tendon_arm_base"):
    T = TS.types
    return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](
        sec=t_ns // 10**9, nanosec=t_ns % 10**9), frame_id=frame)


def _state(t_ns, effort, names=None, frame="tendon_arm_base"):
    names = names or [f"tendon_{i}_{j}" for i in (1, 2, 3) for j in (1, 2, 3)]
    return ("/tendon_arm/tendon_states", "sensor_msgs/msg/JointState", t_ns,
            TS.types["sensor_msgs/msg/JointState"](
                header=_hdr(t_ns, frame), name=names, position=np.zeros(0),
                velocity=np.zeros(0), effort=np.asarray(effort, dtype=float)))


def _markers(t_ns, pts):
    T = TS.types
    poses = [T["geometry_msgs/msg/Pose"](
        position=T["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2]),
        orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)) for p in pts]
    return ("/tendon_arm/measured_markers", "geometry_msgs/msg/PoseArray", t_ns,
            T["geometry_msgs/msg/PoseArray"](header=_hdr(t_ns), poses=poses))


def _stations(t_ns, stations):
    return ("/tendon_arm/marker_stations", "std_msgs/msg/String", t_ns,
            TS.types["std_msgs/msg/String"](data=json.dumps({"stations": stations})))


def _tip(t_ns, p):
    T = TS.types
    return ("/tendon_arm/measured_tip", "geometry_msgs/msg/PoseStamped", t_ns,
            T["geometry_msgs/msg/PoseStamped"](header=_hdr(t_ns), pose=T["geometry_msgs/msg/Pose"](
                position=T["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2]),
                orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0))))


MS = 1_000_000


def test_bag_time_matching_and_skip_report(tmp_path):
    """States at 100 Hz, markers at 30 Hz with a gap in the states: the gap's marker samples
    are skipped and counted; matched samples get the nearest state's tensions."""
    msgs = [_stations(0, [[2, 1.0], [3, 1.0]])]
    for k in range(100):
        if 40 <= k < 60:
            continue  # the driver was silent for 200 ms
        msgs.append(_state(k * 10 * MS, np.full(9, float(k))))
    for k in range(30):
        t = k * 33 * MS + 2 * MS
        msgs.append(_markers(t, [[0.0, 0.0, -1.0], [0.01 * k, 0.0, -1.4]]))
    msgs.append(_markers(50 * MS, [[0.0, 0.0, -1.0]]))  # wrong number of poses
    msgs.append(_state(995 * MS, [1.0] * 8 + [float("nan")]))  # NaN tension
    msgs.append(_state(996 * MS, [1.0] * 9, names=["a"] * 9))  # wrong names
    msgs.append(_state(997 * MS, [1.0] * 9, frame="world"))  # wrong frame
    _write_raw_bag(tmp_path / "b", msgs)
    rec = read_bag(tmp_path / "b", tolerance=0.02)
    t_marker = np.array([k * 33 + 2 for k in range(30)]) * 1e-3
    gap = (t_marker > 0.39 + 0.02) & (t_marker < 0.60 - 0.02)
    assert rec.n_samples == int((~gap).sum())
    np.testing.assert_allclose(rec.time, t_marker[~gap])
    # The nearest existing state (ties go to the earlier one); state k carries tension k.
    ks = np.array([k for k in range(100) if not 40 <= k < 60])
    t_ms = np.array([k * 33 + 2 for k in range(30)])[~gap]
    dist = np.abs(t_ms[:, None] - ks[None, :] * 10)  # integers: exact ties
    np.testing.assert_array_equal(rec.tensions[:, 0], ks[np.argmin(dist, axis=1)])
    sk = rec.skipped.counts
    assert sk["measurements without tendon_states within 0.02 s"] == int(gap.sum())
    assert sk["measured_markers with the wrong number of poses"] == 1
    assert sk["tendon_states with NaN/inf tension"] == 1
    assert sk["tendon_states missing joint names"] == 1
    assert sk["/tendon_arm/tendon_states frame_id is not tendon_arm_base"] == 1
    assert "message" in rec.skipped.examples["tendon_states with NaN/inf tension"]


def test_bag_with_tip_only_and_tip_added_to_markers(tmp_path):
    msgs = [_state(k * 10 * MS, np.full(9, 5.0)) for k in range(10)]
    msgs += [_tip(k * 10 * MS + MS, [0.0, 0.01 * k, -1.4]) for k in range(10)]
    _write_raw_bag(tmp_path / "tip", msgs)
    rec = read_bag(tmp_path / "tip")
    assert rec.marker_names == ["m_3_100"] and rec.n_samples == 10
    msgs2 = [*msgs, _stations(0, [[1, 1.0]])]
    msgs2 += [_markers(k * 10 * MS + MS, [[0.0, 0.0, -0.6]]) for k in range(10)]
    _write_raw_bag(tmp_path / "both", msgs2, StoragePlugin.SQLITE3)
    rec2 = read_bag(tmp_path / "both")
    assert rec2.marker_names == ["m_1_100", "m_3_100"]
    np.testing.assert_allclose(rec2.markers[:, 1, 1], 0.01 * np.arange(10))


@pytest.mark.parametrize(("messages", "message"), [
    ([], "empty bag"),
    ([("/other", "std_msgs/msg/String", 0, TS.types["std_msgs/msg/String"](data="x"))],
     r"no matching topics: need /tendon_arm/tendon_states .* the bag has: /other"),
    ([_state(0, np.ones(9))], "no matching topics"),
    ([_state(0, np.ones(9)), _markers(0, [[0.0, 0.0, -1.4]])], "no marker stations"),
    ([_state(0, np.ones(9)), _stations(0, [[4, 2.0]]), _markers(0, [[0.0, 0.0, -1.4]])],
     "unknown marker station"),
    ([_state(0, np.ones(9)), _stations(0, [[3, 1.0]]), _markers(10**9, [[0.0, 0.0, -1.4]])],
     "no measurement has a /tendon_arm/tendon_states message within 0.05 s"),
    ([_state(0, [1.0] * 8 + [float("nan")]), _tip(0, [0.0, 0.0, -1.4])],
     "no usable /tendon_arm/tendon_states"),
])
def test_bad_bag_names_file_and_problem(tmp_path, messages, message):
    if messages:
        _write_raw_bag(tmp_path / "bad", messages)
    else:
        with Writer(tmp_path / "bad", version=9, storage_plugin=StoragePlugin.MCAP) as w:
            w.add_connection("/tendon_arm/tendon_states", "sensor_msgs/msg/JointState",
                             typestore=TS)
    with pytest.raises(RecordingError, match=message) as err:
        read_bag(tmp_path / "bad")
    assert str(tmp_path / "bad") in str(err.value)


def test_not_a_bag(tmp_path):
    (tmp_path / "junk").mkdir()
    with pytest.raises(RecordingError, match="not a readable rosbag2 bag"):
        read_recording(tmp_path / "junk")
    (tmp_path / "x.txt").write_text("hi")
    with pytest.raises(RecordingError, match=r"unknown recording format '\.txt'"):
        read_recording(tmp_path / "x.txt")


def test_slightly_negative_load_cell_readings_are_kept_as_zero_and_counted(tmp_path):
    msgs = [_stations(0, [[3, 1.0]])]
    msgs += [_state(k * 10 * MS, [5.0] * 8 + [-0.2]) for k in range(5)]
    msgs += [_state(50 * MS, [5.0] * 8 + [-3.0])]
    msgs += [_markers(k * 10 * MS, [[0.0, 0.0, -1.4]]) for k in range(6)]
    _write_raw_bag(tmp_path / "neg", msgs)
    rec = read_bag(tmp_path / "neg")
    assert rec.n_samples == 6 and np.all(rec.tensions[:, 8] == 0.0)
    assert rec.skipped.counts["tendon_states with a tension below -0.5 N"] == 1
    assert sum(rec.skipped.adjusted.values()) == 5
    assert "read as 0 N" in rec.skipped.summary()


def test_settled_keeps_samples_after_each_segment_start():
    rec = make_recording()  # segments of 5 samples, 20 ms apart
    keep = rec.settled(0.05)
    assert keep.tolist() == [False, False, False, True, True] * 8
    assert rec.settled(0.0).all()


def test_unclosed_bag_is_salvaged_up_to_the_last_flush(tmp_path):
    """A writer that never closes (its process was killed): no metadata.yaml, no MCAP
    summary.  read_bag scans the file, says so, and returns everything flushed."""
    from tendon_arm_ros.recordings import BagWriter

    rec = make_recording(T=30)
    bag = BagWriter(tmp_path / "killed", "mcap")
    bag.write_stations(0, rec.marker_stations)
    for i in range(30):
        t_ns = round(rec.time[i] * 1e9)
        bag.write_tensions(t_ns, rec.tensions[i])
        bag.write_markers(t_ns, rec.markers[i])
        if i == 19:
            bag.flush()
    # no close: samples 20..29 are still in memory when the "process dies"
    back = read_bag(tmp_path / "killed")
    assert back.n_samples == 20
    np.testing.assert_array_equal(back.markers, rec.markers[:20])
    np.testing.assert_array_equal(back.tensions, rec.tensions[:20])
    assert any("not closed" in n and "salvaged" in n for n in back.skipped.notes)
    mcap = tmp_path / "killed" / "killed.mcap"
    mcap.write_bytes(mcap.read_bytes()[:-7])  # and the last record cut off mid-way
    cut = read_bag(tmp_path / "killed")
    assert cut.n_samples >= 19 and any("cut off" in n for n in cut.skipped.notes)


def test_concatenate_keeps_order_offsets_segments_and_checks_the_parts():
    from tendon_arm_ros.recordings import concatenate, time_blocks

    a = make_recording(T=20, seed=1)
    b = make_recording(T=10, seed=2)
    b.time = b.time + 10.0  # the second session starts after the first
    both = concatenate([a, b], source="two sessions")
    assert both.n_samples == 30 and both.source == "two sessions"
    np.testing.assert_array_equal(both.tensions, np.vstack([a.tensions, b.tensions]))
    # no pose group spans the two sessions
    assert set(both.segment[:20]).isdisjoint(both.segment[20:])
    assert both.segment[20:].tolist() == (b.segment - b.segment.min() + a.segment.max() + 1
                                          ).tolist()
    with pytest.raises(RecordingError, match=r"starts at .* before"):
        concatenate([b, a])
    moving = Recording(a.time, a.tensions, a.marker_stations, a.markers, source="path.csv")
    with pytest.raises(RecordingError, match=r"path\.csv has no segment ids"):
        concatenate([moving, b])
    blocks = time_blocks(moving, 0.1)  # samples every 20 ms: five per block
    assert blocks.segment.tolist() == (np.arange(20) // 5).tolist()
    assert moving.segment is None  # the input is left alone
    other = Recording(b.time, b.tensions, b.marker_stations[:4], b.markers[:, :4],
                      segment=b.segment, source="fewer.csv")
    with pytest.raises(RecordingError, match=r"fewer\.csv has marker stations"):
        concatenate([a, other])


def test_a_closed_bag_whose_index_fails_is_read_by_scanning(tmp_path, monkeypatch):
    """rosbags refuses a chunk its index points into wrongly ("Truncated record"); every
    complete record is still in the file, so the reader scans it and says so."""
    from rosbags.rosbag2 import Reader
    from rosbags.rosbag2.errors import ReaderError

    rec = make_recording(T=30)
    write_bag(rec, tmp_path / "closed", "mcap")
    original = Reader.messages

    def broken(self, *args, **kwargs):
        for k, item in enumerate(original(self, *args, **kwargs)):
            if k == 7:
                raise ReaderError("Truncated record at offset 79601: expected 442 bytes, got 0.")
            yield item

    monkeypatch.setattr(Reader, "messages", broken)
    back = read_bag(tmp_path / "closed")
    np.testing.assert_array_equal(back.tensions, rec.tensions)
    np.testing.assert_array_equal(back.markers, rec.markers)
    assert any("index does not match" in n and "salvaged" in n for n in back.skipped.notes)
