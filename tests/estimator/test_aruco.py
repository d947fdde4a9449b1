"""ArUco detection and PnP distance: real OpenCV tutorial photo plus synthetic views at known poses."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from stability_nav.errors import ConfigError, RecordingError
from stability_nav.estimator.labels.aruco import (
    DetectorConfig,
    MarkerDetector,
    marker_distance_pnp,
    render_marker_view,
)
from stability_nav.marker import ARUCO_DICTIONARIES, get_dictionary

ARUCO_DATA = Path(__file__).resolve().parents[2] / ".." / "shared" / "testdata" / "aruco"
PHOTO = ARUCO_DATA / "singlemarkersoriginal.jpg"
GOLD = ARUCO_DATA / "singlemarkersoriginal.gold.json"
CAMERA = ARUCO_DATA / "tutorial_camera_params.yml"
needs_photo = pytest.mark.skipif(
    not (PHOTO.is_file() and GOLD.is_file() and CAMERA.is_file()),
    reason=f"real ArUco test data not found under {ARUCO_DATA} (../shared/testdata/aruco)",
)

K_SYN = np.array([[600.0, 0.0, 320.0], [0.0, 600.0, 240.0], [0.0, 0.0, 1.0]])


def _tutorial_camera() -> tuple[np.ndarray, np.ndarray]:
    fs = cv2.FileStorage(str(CAMERA), cv2.FILE_STORAGE_READ)
    K, D = fs.getNode("camera_matrix").mat(), fs.getNode("distortion_coefficients").mat().ravel()
    fs.release()
    return K, D


@needs_photo
@pytest.mark.parametrize("grey", [False, True])
def test_real_photo_centres_match_gold_corners(grey: bool) -> None:
    gold = json.loads(GOLD.read_text())
    image = cv2.imread(str(PHOTO))
    if grey:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    assert gold["dictionary"] == "DICT_6X6_250"
    _, ids = MarkerDetector(gold["dictionary"], 23).detect_all(image)
    assert sorted(ids.tolist()) == sorted(int(k) for k in gold["markers"])
    for key, corners in gold["markers"].items():
        det = MarkerDetector(gold["dictionary"], int(key)).detect(image)
        assert det is not None and det.marker_id == int(key)
        assert det.corners.shape == (4, 2)
        np.testing.assert_allclose(det.centre, np.mean(corners, axis=0), atol=gold["tolerance_px"])
        np.testing.assert_allclose(det.corners, corners, atol=gold["tolerance_px"])
        # Tracked from a frame where it sat 20 px to the left: searched near there, the same corners.
        moved = np.asarray(corners, np.float32) - np.float32([20.0, 0.0])
        found, region_ids, hit = MarkerDetector(gold["dictionary"], int(key)).detect_tracked(image, moved)
        assert hit is not None and len(region_ids) < len(ids)  # a local search: not every marker of the photo
        np.testing.assert_array_equal(hit.corners, det.corners)


@needs_photo
def test_real_photo_pnp_distance_is_plausible() -> None:
    K, D = _tutorial_camera()
    image = cv2.imread(str(PHOTO))
    for marker_id in (23, 40, 62, 98, 124, 203):
        det = MarkerDetector("DICT_6X6_250", marker_id).detect(image)
        assert det is not None
        d = marker_distance_pnp(det.corners, K, D, 0.05)
        side_px = np.mean(np.linalg.norm(np.roll(det.corners, -1, axis=0) - det.corners, axis=1))
        pinhole = K[0, 0] * 0.05 / side_px  # a tilted marker looks smaller, so PnP is at most ~this far
        assert 0.3 < d < 2.0
        assert 0.6 * pinhole < d < 1.1 * pinhole
        assert marker_distance_pnp(det.corners, K, D, 0.10) == pytest.approx(2 * d, rel=1e-6)


@pytest.mark.parametrize(
    ("rvec", "tvec"),
    [
        ((np.pi, 0.0, 0.0), (0.0, 0.0, 6.0)),
        ((np.pi + 0.3, 0.25, 0.05), (0.4, -0.2, 4.5)),
        ((np.pi - 0.2, -0.4, 0.0), (-0.6, 0.3, 9.0)),
    ],
)
def test_synthetic_pose_distance_recovered(rvec: tuple, tvec: tuple) -> None:
    image = render_marker_view("DICT_6X6_250", 62, K_SYN, np.array(rvec), np.array(tvec), 1.0)
    det = MarkerDetector("DICT_6X6_250", 62).detect(image)
    assert det is not None
    assert marker_distance_pnp(det.corners, K_SYN, None, 1.0) == pytest.approx(np.linalg.norm(tvec), rel=0.03)


def test_synthetic_fronto_parallel_centre_is_projected_centre() -> None:
    tvec = np.array([0.3, -0.2, 5.0])
    det = MarkerDetector("DICT_6X6_250", 23).detect(
        render_marker_view("DICT_6X6_250", 23, K_SYN, (np.pi, 0, 0), tvec, 1.0)
    )
    assert det is not None
    expected = (K_SYN @ tvec)[:2] / tvec[2]
    np.testing.assert_allclose(det.centre, expected, atol=1.0)


def test_absent_marker_gives_none_and_other_ids_are_reported() -> None:
    image = render_marker_view("DICT_6X6_250", 23, K_SYN, (np.pi, 0, 0), (0, 0, 5.0), 1.0)
    assert MarkerDetector("DICT_6X6_250", 40).detect(image) is None
    assert MarkerDetector("DICT_6X6_250", 40).detect_all(image)[1].tolist() == [23]
    assert MarkerDetector().detect(np.full((480, 640), 128, np.uint8)) is None


def test_duplicate_id_takes_the_largest() -> None:
    near = render_marker_view("DICT_6X6_250", 23, K_SYN, (np.pi, 0, 0), (-1.2, 0, 5.0), 1.0)
    far = render_marker_view("DICT_6X6_250", 23, K_SYN, (np.pi, 0, 0), (1.5, 0, 9.0), 1.0)
    image = np.minimum(near, np.where(far == 96, 255, far).astype(np.uint8))
    corners, ids = MarkerDetector().detect_all(image)
    assert ids.tolist() == [23, 23]
    det = MarkerDetector().detect(image)
    assert det is not None and det.centre[0] < 320  # the near (left, larger) one


def test_bgr_and_bgra_accepted_bad_images_rejected() -> None:
    grey = render_marker_view("DICT_6X6_250", 23, K_SYN, (np.pi, 0, 0), (0, 0, 5.0), 1.0)
    det = MarkerDetector().detect(grey)
    for image in (cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR), cv2.cvtColor(grey, cv2.COLOR_GRAY2BGRA)):
        other = MarkerDetector().detect(image)
        assert other is not None and det is not None
        np.testing.assert_allclose(other.centre, det.centre, atol=1e-6)
    with pytest.raises(RecordingError, match="float32.*expected uint8"):
        MarkerDetector().detect(grey.astype(np.float32))
    with pytest.raises(RecordingError, match=r"\(480, 640, 2\)"):
        MarkerDetector().detect(np.zeros((480, 640, 2), np.uint8))


def test_config_errors_name_the_value_and_the_choices() -> None:
    with pytest.raises(ConfigError, match=r"'DICT_6X6_999'.*DICT_6X6_250.*--dictionary"):
        get_dictionary("DICT_6X6_999")
    with pytest.raises(ConfigError, match=r"Marker id 250 .*'DICT_6X6_250' \(ids 0\.\.249\).*--marker-id"):
        MarkerDetector("DICT_6X6_250", 250)
    with pytest.raises(ConfigError, match=r"'sub-pixel'.*subpix"):
        MarkerDetector(config=DetectorConfig(corner_refinement="sub-pixel"))
    with pytest.raises(ConfigError, match=r"'errorCorectionRate'"):
        MarkerDetector(config=DetectorConfig(extra={"errorCorectionRate": 0.4}))
    with pytest.raises(ConfigError, match=r"Marker size -1.0 m"):
        marker_distance_pnp(np.zeros((4, 2)), K_SYN, None, -1.0)
    assert len(ARUCO_DICTIONARIES) > 16


def test_detector_config_reaches_opencv() -> None:
    cfg = DetectorConfig(
        adaptive_thresh_win_size_max=33, corner_refinement="subpix", extra={"errorCorrectionRate": 0.3}
    )
    params = cfg.to_cv()
    assert params.adaptiveThreshWinSizeMax == 33
    assert params.cornerRefinementMethod == cv2.aruco.CORNER_REFINE_SUBPIX
    assert params.errorCorrectionRate == pytest.approx(0.3)
    image = render_marker_view("DICT_6X6_250", 23, K_SYN, (np.pi + 0.2, 0.1, 0), (0.2, 0, 5.0), 1.0)
    assert MarkerDetector(config=cfg).detect(image) is not None


def test_the_labeller_finds_the_marker_the_world_paints_by_default():
    """The world's board texture (MarkerSpec) and the detector share the core's dictionary and id."""
    from stability_nav.marker import DEFAULT_DICTIONARY, DEFAULT_MARKER_ID, MarkerSpec

    spec, detector = MarkerSpec(), MarkerDetector()
    assert (spec.dictionary, spec.marker_id) == (detector.dictionary, detector.marker_id)
    assert (detector.dictionary, detector.marker_id) == (DEFAULT_DICTIONARY, DEFAULT_MARKER_ID)
    board = cv2.cvtColor(spec.board_image(px_per_cell=16), cv2.COLOR_RGB2GRAY)
    frame = cv2.copyMakeBorder(board, 40, 40, 40, 40, cv2.BORDER_CONSTANT, value=255)
    corners, ids, _ = cv2.aruco.ArucoDetector(get_dictionary(detector.dictionary)).detectMarkers(frame)
    assert ids is not None and ids.ravel().tolist() == [detector.marker_id]
