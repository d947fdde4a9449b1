"""Exposure motion blur of the label camera: the kernel smears content from where it was when the shutter opened
to where it is at the frame's stamp, the rotation gives the image motion at the principal point, and a RobotSim
with an exposure records blurred frames at the sharp frames' stamps (the same pixels with overlap_camera)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from stability_nav.envs.sensors import BLUR_MIN_PX, apply_motion_blur, motion_blur_kernel, rotation_blur_px
from stability_nav.envs.trial import TrialConfig
from stability_nav.envs.world import CameraSpec
from stability_nav.errors import ConfigError, RenderError
from stability_nav.marker import MarkerSpec
from stability_nav.terrain import TERRAIN_CLASSES


def _rot(axis: int, angle: float) -> np.ndarray:
    """Right-handed rotation by ``angle`` (rad) about coordinate axis ``axis``."""
    c, s = np.cos(angle), np.sin(angle)
    i, j = (axis + 1) % 3, (axis + 2) % 3
    R = np.eye(3)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


def test_kernel_smears_a_point_back_along_its_motion_and_keeps_the_brightness():
    assert motion_blur_kernel(np.array([BLUR_MIN_PX / 2, 0.0])) is None
    assert motion_blur_kernel(np.array([np.nan, 0.0])) is None
    image = np.zeros((41, 61), np.uint8)
    image[20, 30] = 200
    blurred = apply_motion_blur(image, np.array([8.0, 0.0]))  # the point moved 8 px right while exposed
    cols = np.flatnonzero(blurred[20] > 0)
    assert cols.min() >= 22 - 1 and cols.max() == 30  # from where it was (x = 22) to where it is (x = 30)
    assert abs(float((cols * blurred[20, cols]).sum() / blurred[20, cols].sum()) - 26.0) < 0.6
    assert np.flatnonzero(blurred.sum(axis=1)).tolist() == [20]  # a horizontal motion stays on its row
    wide = apply_motion_blur(np.full((30, 30), 100, np.uint8), np.array([3.0, -4.0]))
    assert np.all(np.abs(wide.astype(int) - 100) <= 1)  # a flat image stays flat (kernel sums to 1)
    kernel = motion_blur_kernel(np.array([3.0, -4.0]))
    assert kernel.shape == (9, 9) and abs(float(kernel.sum()) - 1) < 1e-6


def test_blur_of_an_rgb_view_of_a_bgr_buffer_is_the_blur_of_the_copy():
    rng = np.random.default_rng(0)
    bgr = rng.integers(0, 255, (20, 30, 3), dtype=np.uint8)
    view = bgr[:, :, ::-1]  # what LabelRenderer returns
    got = apply_motion_blur(view, np.array([2.5, 1.0]))
    want = apply_motion_blur(np.ascontiguousarray(view), np.array([2.5, 1.0]))
    np.testing.assert_array_equal(got, want)


def test_rotation_gives_the_image_motion_at_the_principal_point():
    K = np.array([[400.0, 0, 320], [0, 380.0, 240], [0, 0, 1]])
    R0 = _rot(2, 0.3) @ _rot(0, -0.2)  # any starting orientation
    np.testing.assert_allclose(rotation_blur_px(R0, R0, K), [0, 0], atol=1e-9)
    theta = 0.01
    # MuJoCo camera axes: x right, y up, looking along -z. Panning left (about +y) moves the scene right in the
    # image, tilting up (about +x) moves it down; a roll about the optical axis leaves the principal point.
    np.testing.assert_allclose(rotation_blur_px(R0, R0 @ _rot(1, theta), K), [400 * theta, 0], rtol=1e-4, atol=1e-9)
    np.testing.assert_allclose(rotation_blur_px(R0, R0 @ _rot(0, theta), K), [0, 380 * theta], rtol=1e-4, atol=1e-9)
    np.testing.assert_allclose(rotation_blur_px(R0, R0 @ _rot(2, theta), K), [0, 0], atol=1e-9)


@pytest.mark.parametrize("exposure_s", [-0.001, float("nan"), 0.02])
def test_exposure_outside_one_frame_period_is_refused(exposure_s):
    with pytest.raises(ConfigError, match="exposure_s"):
        CameraSpec(exposure_s=exposure_s)
    assert CameraSpec(exposure_s=1 / 60).exposure_s == pytest.approx(1 / 60)


def _drive(exposure_s: float, overlap: bool, sink) -> None:
    cfg = TrialConfig(
        terrain=TERRAIN_CLASSES["dirt"],
        marker=MarkerSpec(distance_m=4.0),
        camera=CameraSpec(width=424, height=240, exposure_s=exposure_s),
    )
    try:
        sim = cfg.sim(sink, overlap_camera=overlap)
    except RenderError as err:
        pytest.skip(str(err))
    sim.command(0.3, 1.5)  # turning hard: ~1.5 rad/s of yaw, ~5 px of blur over 16.7 ms at f = 212 px
    sim.advance(0.5)
    sim.close()


def _frames(exposure_s: float, overlap: bool):
    from stability_nav.envs.sim import MemorySink

    sink = MemorySink()
    _drive(exposure_s, overlap, sink)
    grey = [cv2.imdecode(np.frombuffer(b, np.uint8), cv2.IMREAD_GRAYSCALE) for b in sink.images]
    return list(sink.image_t), grey


def _sharpness(img: np.ndarray) -> float:
    return float(cv2.Laplacian(img, cv2.CV_64F).var())


def test_a_camera_with_an_exposure_records_blurred_frames_at_the_same_stamps():
    t_sharp, sharp = _frames(0.0, overlap=False)
    t_blur, blurred = _frames(1 / 60, overlap=False)
    assert t_blur == t_sharp and len(sharp) == 30
    late = slice(15, None)  # turning at full rate by then
    ratio = np.mean([_sharpness(b) / _sharpness(s) for b, s in zip(blurred[late], sharp[late], strict=True)])
    assert ratio < 0.8  # the turn smears the frames
    assert _sharpness(blurred[0]) == pytest.approx(_sharpness(sharp[0]), rel=1e-6)  # at rest: the sharp frame
    t_lap, overlapped = _frames(1 / 60, overlap=True)
    assert t_lap == t_blur
    assert all(np.array_equal(a, b) for a, b in zip(overlapped, blurred, strict=True))


def test_a_bag_blurs_on_its_writer_thread_to_the_same_jpeg_bytes(tmp_path):
    """BagSink gets the blur as ``prepare`` and applies it off the stepping thread: the bag's JPEG bytes are
    those the stepping thread makes for a sink that takes encoded frames."""
    from stability_nav.envs.sim import MemorySink
    from stability_nav.io.bag import open_bag
    from stability_nav.io.bag_writer import BagSink

    mem = MemorySink()
    _drive(1 / 60, True, mem)
    bag = BagSink(tmp_path / "trial")
    _drive(1 / 60, True, bag)
    bag.close()
    with open_bag(tmp_path / "trial") as reader:
        conns = [c for c in reader.connections if c.msgtype == "sensor_msgs/msg/CompressedImage"]
        msgs = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages(connections=conns)]
    assert len(msgs) == len(mem.images) == 30
    assert all(bytes(m.data) == b for m, b in zip(msgs, mem.images, strict=True))
