"""BorealTC-style CSV runs: the real runs in ../shared/testdata/borealtc and malformed logs."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from stability_nav.errors import RecordingError
from stability_nav.io.csvlog import csv_run_files, read_csv_run
from stability_nav.io.readers import detect_kind, read_recording
from tests.support.io_fixtures import BOREALTC, require_shared

RUNS = {"ASPHALT": "04", "ICE": "03", "SANDY_LOAM": "01", "SNOW": "00"}


@pytest.fixture(params=sorted(RUNS))
def run(request):
    folder = require_shared(BOREALTC / request.param)
    return folder / f"imu_{RUNS[request.param]}.csv"


def test_real_run_100hz_refused_then_resampled(run):
    with pytest.raises(RecordingError, match=r"runs at 100.00 Hz, expected 200 Hz.*--resample"):
        read_recording(run)
    rec = read_recording(run, resample=True)
    raw = read_csv_run(run)
    assert raw.imu.rate_hz == pytest.approx(100.0)
    assert rec.imu.rate_hz == pytest.approx(200.0)
    assert len(rec.imu.t_ns) == 2 * len(raw.imu.t_ns) - 1
    np.testing.assert_allclose(rec.imu.gyro[::2], raw.imu.gyro, atol=1e-12)  # grid points hit the samples
    assert 9.3 < rec.imu.accel[:, 2].mean() < 10.0  # gravity on +z already
    assert rec.source == str(run) and rec.gps is None and rec.images is None


def test_real_run_wheel_velocity(run):
    rec = read_recording(run, rate_hz=None)
    pro = np.loadtxt(run.with_name(run.name.replace("imu_", "pro_")), delimiter=",", skiprows=1)
    np.testing.assert_array_equal(rec.velocity.t_ns, np.rint(pro[:, 0] * 1e9).astype(np.int64))
    np.testing.assert_allclose(rec.velocity.v_body[:, 0], (pro[:, 3] + pro[:, 4]) / 2)
    np.testing.assert_array_equal(rec.velocity.v_body[:, 1], 0.0)
    assert rec.velocity.t_ns.dtype == np.int64 and 6.0 < 1e9 / np.median(np.diff(rec.velocity.t_ns)) < 7.0


def test_pointing_at_pro_file_or_folder():
    folder = require_shared(BOREALTC / "SNOW")
    imu, pro = folder / "imu_00.csv", folder / "pro_00.csv"
    assert csv_run_files(pro) == (imu, pro) == csv_run_files(folder) == csv_run_files(imu)
    assert detect_kind(folder) == detect_kind(pro) == "csv"


def _write(path, text):
    path.write_text(text)
    return path


def test_imu_alone_and_pro_alone(tmp_path):
    imu = _write(tmp_path / "imu_07.csv", "time,wx,wy,wz,ax,ay,az\n0,0,0,0,0,0,9.8\n0.005,0,0,0,0,0,9.8\n")
    rec = read_recording(imu)
    assert rec.velocity is None and len(rec.imu.t_ns) == 2
    imu.unlink()
    pro = _write(tmp_path / "pro_07.csv", "time,curL,curR,velL,velR\n0,1,1,0.5,0.5\n")
    with pytest.raises(RecordingError, match=r"has no IMU log beside it: expected .*imu_07.csv"):
        read_recording(pro)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        (
            "time,wx,wy,wz,ax,ay\n0,0,0,0,0,0\n",
            r"has columns 'time,wx,wy,wz,ax,ay', expected 'time,wx,wy,wz,ax,ay,az'",
        ),
        ("time,wx,wy,wz,ax,ay,az\n0,0,0,0,0,0,9.8\n0.01,0,zero,0,0,0,9.8\n", "cannot be read as a CSV log"),
        ("time,wx,wy,wz,ax,ay,az\n0,0,0,0,0,0,9.8\n0.01,0,0\n", "cannot be read as a CSV log"),
        ("time,wx,wy,wz,ax,ay,az\n", "has a header but no rows"),
        ("", "has columns"),
    ],
)
def test_malformed_csv(tmp_path, text, match):
    path = _write(tmp_path / "imu_01.csv", text)
    with pytest.raises(RecordingError, match=match) as info:
        read_recording(path)
    assert "\n" not in str(info.value)


def test_binary_garbage_csv(tmp_path):
    path = tmp_path / "imu_02.csv"
    path.write_bytes(b"\xff\xfe\x00garbage\x89" * 30)
    with pytest.raises(RecordingError, match="cannot be read as a CSV log"):
        read_recording(path)


def test_nan_in_csv(tmp_path):
    path = _write(tmp_path / "imu_03.csv", "time,wx,wy,wz,ax,ay,az\n0,0,0,0,0,0,9.8\n0.005,nan,0,0,0,0,9.8\n")
    with pytest.raises(RecordingError, match=r"'imu' has 1 of 2 samples with NaN/inf in 'gyro', first at index 1"):
        read_recording(path)


def test_folder_with_two_runs(tmp_path):
    folder = require_shared(BOREALTC / "ICE")
    for name in ("imu_03.csv", "pro_03.csv"):
        shutil.copy(folder / name, tmp_path / name)
    shutil.copy(folder / "imu_03.csv", tmp_path / "imu_99.csv")
    with pytest.raises(
        RecordingError, match=r"holds 2 IMU logs \(\['imu_03.csv', 'imu_99.csv'\]\); pass one imu_NN.csv"
    ):
        read_recording(tmp_path)
    assert len(read_recording(tmp_path / "imu_03.csv", resample=True).imu.t_ns) > 0


@pytest.mark.parametrize("bad", ["nan", "inf", "1e300"])
def test_nan_or_huge_stamps_are_named_as_such_not_as_unsorted(tmp_path, bad):
    """Sorting cannot repair a missing time: the error says what is wrong and does not advise --sort."""
    rows = "".join(f"{t},0,0,0,0,0,9.8\n" for t in ("0", "0.005", bad, "0.015"))
    path = _write(tmp_path / "imu_03.csv", "time,wx,wy,wz,ax,ay,az\n" + rows)
    for sort in (False, True):
        with pytest.raises(
            RecordingError, match=r"'imu' has 1 of 4 stamps that are NaN, inf or out of range, first at index 2"
        ) as info:
            read_recording(path, sort=sort)
        assert "--sort" not in str(info.value) and "sort=True" not in str(info.value)


def test_wrong_header_keeps_its_own_message(tmp_path):
    path = _write(tmp_path / "imu_03.csv", "t,wx,wy,wz,ax,ay,az\n0,0,0,0,0,0,9.8\n")
    with pytest.raises(RecordingError, match=r"has columns 't,wx,wy,wz,ax,ay,az', expected") as info:
        read_recording(path)
    assert "cannot be read as a CSV log" not in str(info.value)
