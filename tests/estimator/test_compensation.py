"""The steering-compensated C3: pure-rotation homography, what it removes, what it keeps, missing streams, CLI."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from stability_nav.app.cli import main
from stability_nav.errors import ConfigError, LabelError
from stability_nav.estimator.labels.c3 import frame_cc
from stability_nav.estimator.labels.compensation import (
    FORWARD_CAMERA_MOUNT,
    Compensation,
    compensated_frame_cc,
    lowpass_yaw_rate,
    recording_camera_mount,
    rotation_homographies,
    steering_homographies,
    yaw_increments,
)
from stability_nav.io.mounting import parse_mounting
from stability_nav.recording import CameraInfo, ImuStream, Recording
from stability_nav.robot import RobotParams

K = np.array([[382.6, 0.0, 319.5], [0.0, 382.6, 239.5], [0.0, 0.0, 1.0]])
R_BO = np.asarray(RobotParams().camera_optical_to_body())
FPS, IMU_HZ = 60.0, 200.0


def project(dirs_body: np.ndarray, yaw: np.ndarray, pitch: np.ndarray | None = None) -> np.ndarray:
    """(N, 2) pixels of a static world direction (3,) seen by the body after yaw (N,) [and pitch (N,)] rad."""
    out = []
    for k, psi in enumerate(yaw):
        c, s = np.cos(psi), np.sin(psi)
        rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
        R = rz
        if pitch is not None:
            cp, sp = np.cos(pitch[k]), np.sin(pitch[k])
            R = rz @ np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
        d_cam = R_BO.T @ R.T @ dirs_body
        p = K @ d_cam
        out.append(p[:2] / p[2])
    return np.asarray(out)


def synthetic(
    yaw_rate, pitch=None, seconds: float = 6.0, bearing_deg: float = 3.0
) -> tuple[Recording, np.ndarray, np.ndarray]:
    """A recording (IMU gyro z = ``yaw_rate(t)``, camera info) and the centres a static marker makes that is
    ``bearing_deg`` to the left at the start."""
    t_imu = np.arange(0, seconds, 1 / IMU_HZ)
    t_cam = np.arange(0.5, seconds - 0.5, 1 / FPS)
    w = yaw_rate(t_imu)
    psi = np.concatenate([[0.0], np.cumsum(0.5 * (w[1:] + w[:-1]) / IMU_HZ)])
    yaw_cam = np.interp(t_cam, t_imu, psi)
    b = np.radians(bearing_deg)
    target = np.array([np.cos(b), np.sin(b), 0.02]) / np.linalg.norm([np.cos(b), np.sin(b), 0.02])
    centres = project(target, yaw_cam, None if pitch is None else pitch(t_cam))
    gyro = np.zeros((len(t_imu), 3))
    gyro[:, 2] = w
    imu = ImuStream((t_imu * 1e9).astype(np.int64), gyro, np.tile([0, 0, 9.81], (len(t_imu), 1)))
    rec = Recording("synthetic", imu=imu, camera_info=CameraInfo(640, 480, K))
    return rec, (t_cam * 1e9).astype(np.int64), centres


def counts(rec, t_cam, centres, comp=None):
    H = steering_homographies(rec, t_cam, comp or Compensation(camera_mount=FORWARD_CAMERA_MOUNT))
    detected = np.ones(len(t_cam), bool)
    return frame_cc(centres, detected), compensated_frame_cc(centres, detected, H)[0]


def test_forward_mount_text_is_the_simulator_camera():
    np.testing.assert_allclose(parse_mounting(FORWARD_CAMERA_MOUNT), R_BO, atol=1e-12)
    np.testing.assert_allclose(parse_mounting("rpy:-90,0,-90"), R_BO, atol=1e-12)


def test_homography_moves_a_point_as_the_rotation_does():
    target = np.array([1.0, 0.2, -0.05])
    dpsi = np.array([0.0, 0.01, -0.03])
    before = project(target, np.zeros(3))
    after = project(target, dpsi)
    from stability_nav.estimator.labels.compensation import apply_homographies

    np.testing.assert_allclose(apply_homographies(rotation_homographies(K, R_BO, dpsi), before), after, atol=1e-9)
    assert after[1, 0] > before[1, 0]  # turning left moves the marker right in the image


def test_steady_yaw_is_removed_and_the_paper_count_is_not():
    # a steady 0.5 rad/s left turn; the marker sweeps from 26 deg left to 32 deg right of the image centre
    rec, t_cam, centres = synthetic(lambda t: np.full(t.shape, 0.5), seconds=3.0, bearing_deg=40.0)
    paper, comp = counts(rec, t_cam, centres)
    assert np.all(np.abs(centres[:, 0] - 319.5) < 320)
    assert paper[1:].mean() >= 1.0  # 0.5 / 60 rad per frame = 3.2 px at 640x480: past the first circle
    assert np.nanmax(comp) == 0.0 and np.isfinite(comp[1:]).all()


def test_high_frequency_yaw_and_pitch_are_kept():
    jitter = lambda t: 0.6 * np.sin(2 * np.pi * 6.0 * t)  # noqa: E731 - 6 Hz yaw shake, far above the cut-off
    rec, t_cam, centres = synthetic(jitter)
    paper, comp = counts(rec, t_cam, centres)
    mid = (t_cam > 1.5e9) & (t_cam < 4.5e9)
    assert paper[mid].sum() > 20
    assert abs(comp[mid].sum() - paper[mid].sum()) <= 0.1 * paper[mid].sum()
    # pitch is never compensated: a pitching camera on a steady turn keeps the pitch part of its count
    rec, t_cam, centres = synthetic(lambda t: 0.0 * t, pitch=lambda t: 0.03 * np.sin(2 * np.pi * 3.0 * t))
    paper, comp = counts(rec, t_cam, centres)
    assert paper[mid].sum() > 20
    np.testing.assert_array_equal(comp[mid], paper[mid])


def test_lowpass_and_increments():
    t = np.arange(0, 20, 1 / IMU_HZ)
    w = 0.4 + 0.2 * np.sin(2 * np.pi * 5.0 * t)
    lf = lowpass_yaw_rate((t * 1e9).astype(np.int64), w, 0.3, 2)
    assert np.abs(lf[400:-400] - 0.4).max() < 0.01
    frames = (np.arange(1, 19, 1 / FPS) * 1e9).astype(np.int64)
    d = yaw_increments((t * 1e9).astype(np.int64), np.full(len(t), 0.6), frames)
    assert np.isnan(d[0]) and np.allclose(d[1:], 0.6 / FPS)
    outside = yaw_increments((t * 1e9).astype(np.int64), np.ones(len(t)), np.array([19.9e9, 20.5e9], np.int64))
    assert np.isnan(outside).all()


def test_missing_streams_are_one_clear_error():
    rec, t_cam, _ = synthetic(lambda t: 0.0 * t)
    no_imu = Recording("no_imu", camera_info=rec.camera_info)
    with pytest.raises(LabelError, match=r"no IMU gyro.*--c3 paper"):
        steering_homographies(no_imu, t_cam, Compensation(camera_mount=FORWARD_CAMERA_MOUNT))
    no_k = Recording("no_k", imu=rec.imu)
    with pytest.raises(LabelError, match=r"no camera intrinsics.*--c3 paper"):
        steering_homographies(no_k, t_cam, Compensation(camera_mount=FORWARD_CAMERA_MOUNT))
    with pytest.raises(LabelError, match=r"--camera-mount .*--c3 paper"):
        recording_camera_mount(rec)
    with pytest.raises(ConfigError, match="--c3"):
        from stability_nav.estimator.labels.compensation import check_c3_method

        check_c3_method("both")


def _windows_c3(path: Path) -> np.ndarray:
    with path.open() as fh:
        return np.array([float(r["c3"]) for r in csv.DictReader(fh)])


def test_cli_label_and_dataset_with_compensated_c3(sim_bag, tmp_path, capsys):
    assert main(["label", str(sim_bag), "--out", str(tmp_path / "paper.csv")]) == 0
    assert main(["label", str(sim_bag), "--out", str(tmp_path / "comp.csv"), "--c3", "compensated"]) == 0
    out = capsys.readouterr().out
    assert "compensated C3" in out
    paper, comp = _windows_c3(tmp_path / "paper.windows.csv"), _windows_c3(tmp_path / "comp.windows.csv")
    ok = np.isfinite(paper) & np.isfinite(comp)
    assert ok.sum() > 3 and np.corrcoef(paper[ok], comp[ok])[0, 1] > 0.9  # a straight trial: the two agree
    meta = json.loads((sim_bag / "trial.json").read_text())
    np.testing.assert_allclose(meta["camera_mount"]["R_body_optical"], R_BO)
    assert main(["dataset", str(sim_bag), "--out", str(tmp_path / "d.npz"), "--c3", "compensated"]) == 0
    from stability_nav.estimator.labels.dataset import load_dataset

    record = load_dataset(tmp_path / "d.npz").metadata["c3"]
    assert record["method"] == "compensated" and record["cutoff_hz"] > 0
    assert main(["label", str(sim_bag), "--out", str(tmp_path / "x.csv"), "--c3", "shake"]) != 0
    assert "--c3 'shake' is not known" in capsys.readouterr().err


def test_checkpoint_c3_method_reads_old_files():
    from stability_nav.estimator.checkpoint import Checkpoint

    old = Checkpoint("imunet", {}, {}, np.zeros(8, np.float32), np.ones(8, np.float32))
    assert old.c3_method == "paper"
    new = Checkpoint(
        "imunet",
        {},
        {},
        np.zeros(8, np.float32),
        np.ones(8, np.float32),
        training_data={"c3": {"method": "compensated"}},
    )
    assert new.c3_method == "compensated"


def test_lattice_centres_keep_their_knife_edge_counts():
    # centres on the 1/4 px lattice of unrefined corners, jumping exactly one radius (2.0 px): CC 0 in the paper;
    # a slow drift of a hundredth of a pixel per frame must not push them over the first circle
    centres = np.array([[100.0, 50.0], [102.0, 50.0], [102.0, 52.0], [100.25, 52.0]])
    detected = np.ones(4, bool)
    H = rotation_homographies(K, R_BO, np.full(4, 2e-5))
    paper = frame_cc(centres, detected)
    comp, predicted = compensated_frame_cc(centres, detected, H)
    np.testing.assert_array_equal(comp, paper)
    np.testing.assert_array_equal(predicted[1:], centres[:-1])
    continuous = centres + 0.1234
    assert not np.array_equal(compensated_frame_cc(continuous, detected, H)[1][1:], continuous[:-1])
