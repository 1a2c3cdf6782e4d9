"""A physical robot's recordings (opencr-mujoco FTDCR v4, MIT licence, read from
../shared/data/real, not copied): the mapping reader, ``tendon-arm convert``, the
q_* columns of the CSV schema, and a calibration on a slice of ``train`` that must
improve the held-out ``val`` tip error, so a regression on real data fails CI."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from tendon_arm_ros.calibration.arm_fit import Calibrator
from tendon_arm_ros.cli import main as cli_main
from tendon_arm_ros.model import load_arm
from tendon_arm_ros.model.measurement import parse_measurement
from tendon_arm_ros.real_robot.chain import (
    center_registration,
    concatenate,
    in_base_frame,
    offset_free_rmse,
    predict,
)
from tendon_arm_ros.recordings import Recording, RecordingError, read_csv, write_csv
from tendon_arm_ros.recordings.third_party import (
    ColumnMapping,
    MappingError,
    load_mapping,
    read_third_party,
)

REPO = Path(__file__).resolve().parents[1]
ARM = REPO / "config" / "robots" / "opencr_v4.yaml"
MAPPING = REPO / "config" / "robots" / "opencr_v4_mapping.yaml"
PREFIX = "tdcr_sysid_20260511-183002_"


@pytest.fixture(scope="module")
def data_dir(shared_data) -> Path:
    d = shared_data / "real" / "opencr_mujoco_v4"
    assert (d / "LICENSE").is_file(), "the data travel with their licence"
    return d


@pytest.fixture(scope="module")
def train(data_dir) -> Recording:
    return read_third_party(data_dir / f"{PREFIX}train.csv", MAPPING)


@pytest.fixture(scope="module")
def val(data_dir) -> Recording:
    return read_third_party(data_dir / f"{PREFIX}val.csv", MAPPING)


def test_mapping_reads_the_files_in_si_and_project_order(train, val, data_dir):
    assert (train.n_samples, val.n_samples) == (1620, 443)
    assert train.displacements.shape == (1620, 9) and np.all(np.isnan(train.tensions))
    first = (data_dir / f"{PREFIX}train.csv").read_text().splitlines()[:2]
    header, row = first[0].split(","), first[1].split(",")
    cell = dict(zip(header, row, strict=True))
    # tendon_1_3 is the authors' tendon1 (servo 3), in metres; the tip in metres
    assert train.displacements[0, 2] == pytest.approx(float(cell["servo_3_mm"]) * 1e-3)
    assert train.displacements[0, 1] == pytest.approx(float(cell["servo_9_mm"]) * 1e-3)
    assert train.markers[0, 0, 2] == pytest.approx(float(cell["tip_z"]) * 1e-3)
    assert train.time[0] == pytest.approx(float(cell["timestamp"]))
    # a hold joins its pattern's pose group
    labels = dict(kv.split("=", 1)[::-1] for kv in train.metadata["groups"].split())
    assert "rep1_tendon0_id4_pull" in labels and "rep1_tendon0_id4_pull_hold" not in labels
    assert train.segment.max() + 1 == len(labels)
    assert train.metadata["tensions"] == "not measured"


def test_convert_writes_the_schema_with_displacement_columns(data_dir, tmp_path, capsys):
    out = tmp_path / "val.csv"
    assert cli_main(["convert", str(data_dir / f"{PREFIX}val.csv"), "--mapping", str(MAPPING),
                     "--csv", str(out)]) == 0
    header = next(ln for ln in out.read_text().splitlines() if not ln.startswith("#"))
    assert header.split(",")[:10] == ["time", *(f"q_{i}_{j}" for i in (1, 2, 3)
                                                for j in (1, 2, 3))]
    assert "t_1_1" not in header  # no load cells: tensions are left out, not invented
    back = read_csv(out)
    direct = read_third_party(data_dir / f"{PREFIX}val.csv", MAPPING)
    np.testing.assert_array_equal(back.displacements, direct.displacements)
    np.testing.assert_array_equal(back.markers, direct.markers)
    np.testing.assert_array_equal(back.segment, direct.segment)
    assert np.all(np.isnan(back.tensions))


def test_csv_with_tensions_and_displacements_round_trips(tmp_path):
    rng = np.random.default_rng(0)
    rec = Recording(time=np.arange(4.0), tensions=rng.uniform(0, 5, (4, 9)),
                    marker_stations=[[3, 1.0]], markers=rng.normal(size=(4, 1, 3)),
                    displacements=rng.normal(0, 0.003, (4, 9)))
    back = read_csv(write_csv(rec, tmp_path / "r.csv"))
    np.testing.assert_array_equal(back.tensions, rec.tensions)
    np.testing.assert_array_equal(back.displacements, rec.displacements)


@pytest.mark.parametrize("edit, words", [
    (lambda h, r: (h.replace(",q_2_2", ""), r.rsplit(",", 1)[0]), "missing column 'q_2_2'"),
    (lambda h, r: (h, r.replace("0.001", "", 1)), "column 'q_1_1': NaN or empty displacement"),
])
def test_bad_displacement_columns_are_named(tmp_path, edit, words):
    cols = ["time", *(f"q_{i}_{j}" for i in (1, 2, 3) for j in (1, 2, 3)),
            "m_3_100_x", "m_3_100_y", "m_3_100_z"]
    header = ",".join(cols)
    row = ",".join(["0.0"] + ["0.001"] * 9 + ["0.0", "0.0", "-0.18"])
    header, row = edit(header, row)
    if "q_2_2" not in header:
        row = ",".join(["0.0"] + ["0.001"] * 8 + ["0.0", "0.0", "-0.18"])
    p = tmp_path / "bad.csv"
    p.write_text(header + "\n" + row + "\n")
    with pytest.raises(RecordingError, match=words):
        read_csv(p)


def _mapping_dict() -> dict:
    return yaml.safe_load(MAPPING.read_text())


@pytest.mark.parametrize("change, words", [
    (lambda m: m["displacement"]["columns"].pop("tendon_2_2"), "no column for tendon_2_2"),
    (lambda m: m["displacement"].update(unit="inch"), "unknown unit 'inch'"),
    (lambda m: m["displacement"].update(sign=2), "sign: must be 1 or -1"),
    (lambda m: m["displacement"]["columns"].update(tendon_1_4="x"), "unknown joint 'tendon_1_4'"),
    # a fourth section named: every tendon of it is needed
    (lambda m: m["displacement"]["columns"].update(tendon_4_1="x"), "no column for tendon_4_2"),
    (lambda m: m["markers"][0].update(station=[3, 1.5]), "fraction in"),
    (lambda m: m.pop("time"), "missing key 'time'"),
    (lambda m: m.update(colour="red"), "unknown key 'colour'"),
    (lambda m: m.pop("displacement"), "needs a 'displacement' or a 'tension' block"),
])
def test_bad_mappings_name_the_key(change, words):
    m = _mapping_dict()
    change(m)
    with pytest.raises(MappingError, match=words):
        ColumnMapping(m, "map.yaml")


def test_a_file_that_lacks_a_mapped_column_is_refused(tmp_path, data_dir):
    lines = (data_dir / f"{PREFIX}val.csv").read_text().splitlines()[:5]
    lines[0] = lines[0].replace("servo_5_mm", "servo_five")
    p = tmp_path / "cut.csv"
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(RecordingError, match="no column 'servo_5_mm'"):
        read_third_party(p, load_mapping(MAPPING))


def test_sign_and_units_of_the_mapping_apply(tmp_path, data_dir):
    m = _mapping_dict()
    m["displacement"].update(sign=-1, unit="m")
    rec = read_third_party(data_dir / f"{PREFIX}val.csv", ColumnMapping(m, "map.yaml"))
    ref = read_third_party(data_dir / f"{PREFIX}val.csv", MAPPING)
    np.testing.assert_allclose(rec.displacements, -1e3 * ref.displacements)


def test_calibration_on_a_slice_of_train_improves_val(train, val):
    """Nominal arm file -> calibrated on every 6th training sample -> val, scored with
    the authors' measure (mean offset removed).  Measured: 10.37 mm nominal; the
    full chain reaches about 6.2 mm (docs/real_data.md)."""
    arm = center_registration(load_arm(ARM), train)
    val_slice = val.select(np.arange(0, val.n_samples, 2))
    nominal = offset_free_rmse(val_slice.markers, predict(arm, val_slice))
    assert 0.009 < nominal < 0.012
    cal = Calibrator(arm, "registration,stiffness,pretension,B,plane_offset2,plane_offset3",
                     n_folds=0, max_nfev=25).fit(train.select(np.arange(0, train.n_samples, 6)))
    after = offset_free_rmse(val_slice.markers, predict(cal.arm_, val_slice))
    assert after < 0.8 * nominal and after < 0.0075
    # the registration is reported: the arm stands up in the motion-capture frame
    m = parse_measurement(cal.arm_.measurement)
    assert np.degrees(np.linalg.norm(m.rotation_vector)) == pytest.approx(180.0, abs=10.0)


def test_base_frame_view_and_appended_validation(train, val):
    arm = center_registration(load_arm(ARM), train)
    base_arm, train_b = in_base_frame(arm, train)
    # in the base frame the straight arm hangs along -z
    assert np.nanmedian(train_b.markers[:, 0, 2]) < -0.1
    np.testing.assert_allclose(predict(base_arm, train_b.select([0, 1])),
                               train_b.markers[:2] + (predict(arm, train.select([0, 1]))
                                                      - train.markers[:2])
                               @ parse_measurement(arm.measurement).rotation, atol=1e-12)
    both, mask = concatenate(train, val)
    assert mask.sum() == val.n_samples and both.n_samples == 2063
    assert np.all(np.diff(both.time) > 0)
    assert not set(both.segment[mask]) & set(both.segment[~mask])


def _slice_csv(src: Path, dst: Path, step: int) -> Path:
    lines = src.read_text().splitlines()
    dst.write_text("\n".join([lines[0], *lines[1::step]]) + "\n")
    return dst


def test_the_whole_chain_on_a_slice(data_dir, tmp_path):
    """real-chain end to end on every 4th row of both files (a scratch copy, not
    committed): calibrated beats nominal on val, the doctor runs with one tip marker,
    selecting on a grouped fold of train (never val), and every file of the report is
    written."""
    from tendon_arm_ros.real_robot.chain import run_chain

    train = _slice_csv(data_dir / f"{PREFIX}train.csv", tmp_path / "train.csv", 4)
    val = _slice_csv(data_dir / f"{PREFIX}val.csv", tmp_path / "val.csv", 4)
    report = run_chain(train, val, MAPPING, ARM, tmp_path / "out", max_fit_samples=200,
                       doctor_options={"candidates": ["servo_play", "stiffness"]})
    rows = {r["model"]: r["val_rmse_offset_free_mm"] for r in report.rows}
    assert rows["after calibration"] < 0.8 * rows["nominal arm file"]
    assert rows["after the doctor"] <= rows["after calibration"] + 0.3
    assert report.diagnosis["verdict"] is not None and report.diagnosis["statement"]
    singles = {f["effect"] for f in report.diagnosis["findings"] if isinstance(f["effect"], str)}
    assert singles >= {"servo_play", "stiffness"}
    assert report.selection["val_seen_by_doctor"] is False
    # measured, not assumed (on every 4th row a window of five spans twenty samples of
    # the motion, so the floor reads high: 1.5 mm here, 0.27 mm on every row)
    assert report.noise_floor["measured_on"] == "train" and report.noise_floor["method"]
    for path in report.files.values():
        assert Path(path).is_file()
    again = load_arm(report.files["diagnosed_arm"])
    assert again.displacement_driven and again.measurement["registration"]
    assert abs(report.registration["rotation_deg"] - 180.0) < 10.0
