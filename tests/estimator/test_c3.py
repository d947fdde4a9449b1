"""C3 label (paper Algorithm 1): circles crossed, distance scaling, window sums, labelling a recording."""

from __future__ import annotations

import functools
import pickle
from collections.abc import Iterator

import numpy as np
import pymap3d
import pytest

from stability_nav.errors import ConfigError, LabelError, RecordingError
from stability_nav.estimator.labels.aruco import DetectorConfig, MarkerDetector, render_marker_view
from stability_nav.estimator.labels.c3 import (
    C3Labeller,
    CircleSpec,
    DistanceInputs,
    FrameLabels,
    PositionTrack,
    circles_crossed,
    circles_crossed_many,
    dataset_c3_max,
    detect_frames,
    distance_scale,
    frame_cc,
    label_frames,
    label_recording,
    window_c3,
    window_labels,
)
from stability_nav.recording import CameraInfo, GpsStream, OdomStream, Recording

K_SYN = np.array([[600.0, 0.0, 320.0], [0.0, 600.0, 240.0], [0.0, 0.0, 1.0]])
Z_M = 5.0  # synthetic marker distance; 1 px of image motion = Z_M / 600 m of sideways marker offset
DT_NS = 16_666_667  # 60 Hz


def _frames(du_px: list[float], marker_id: int = 23, blank: tuple[int, ...] = ()) -> list[tuple[int, np.ndarray]]:
    """Synthetic 60 Hz frames of a 1 m marker Z_M ahead whose centre sits at u = 320 + cumsum(du_px)."""
    u = 320.0 + np.cumsum(np.concatenate([[0.0], du_px]))
    frames = []
    for i, ui in enumerate(u):
        t = np.array([(ui - 320.0) * Z_M / 600.0, 0.0, Z_M])
        img = render_marker_view("DICT_6X6_250", marker_id, K_SYN, (np.pi, 0, 0), t, 1.0)
        frames.append((1_000_000_000 + i * DT_NS, np.full_like(img, 96) if i in blank else img))
    return frames


class _ListSource:
    """A minimal ImageSource over in-memory frames."""

    def __init__(self, frames: list[tuple[int, np.ndarray]]):
        self._frames = frames

    def __len__(self) -> int:
        return len(self._frames)

    def frames(self) -> Iterator[tuple[int, np.ndarray]]:
        yield from self._frames

    def stamps(self) -> np.ndarray:
        return np.array([t for t, _ in self._frames], np.int64)


def _labels(t_ns: np.ndarray, cc_scaled: np.ndarray, coverage_min: float = 0.8) -> FrameLabels:
    n = len(t_ns)
    nan = np.full(n, np.nan)
    return FrameLabels(
        t_ns=np.asarray(t_ns, np.int64),
        u=nan,
        v=nan,
        detected=np.isfinite(cc_scaled),
        cc=cc_scaled,
        scale=np.ones(n),
        cc_scaled=np.asarray(cc_scaled, float),
        d_marker_m=nan,
        d_max_m=np.nan,
        distance_source="none",
        dictionary="DICT_6X6_250",
        marker_id=23,
        coverage_min=coverage_min,
    )


# --- circles crossed ------------------------------------------------------------------------------


def test_paper_circles() -> None:
    np.testing.assert_allclose(CircleSpec().radii(), np.arange(2.0, 41.0, 2.0))


@pytest.mark.parametrize(
    ("dist", "expected"),
    [
        (0.0, 0),
        (1.99, 0),
        (2.0, 0),
        (2.0001, 1),
        (3.0, 1),
        (4.0, 1),
        (5.0, 2),
        (39.9, 19),
        (40.0, 19),
        (40.0001, 20),
        (500.0, 20),
    ],
)
def test_cc_counts_circles_strictly_inside(dist: float, expected: int) -> None:
    angle = 0.7
    prev = np.array([100.0, 50.0])
    assert circles_crossed(prev, prev + dist * np.array([np.cos(angle), np.sin(angle)])) == expected


def test_static_marker_gives_zero() -> None:
    centres = np.tile([[312.5, 207.25]], (50, 1))
    cc = frame_cc(centres, np.ones(50, bool))
    assert np.isnan(cc[0]) and np.all(cc[1:] == 0)


def test_cc_monotone_in_jump_length() -> None:
    rng = np.random.default_rng(0)
    lengths = np.linspace(0.0, 60.0, 2001)
    angles = rng.uniform(0, 2 * np.pi, lengths.size)
    prev = rng.uniform(0, 640, (lengths.size, 2))
    cur = prev + lengths[:, None] * np.column_stack([np.cos(angles), np.sin(angles)])
    cc = circles_crossed_many(prev, cur)
    assert np.all(np.diff(cc) >= 0)
    assert cc[0] == 0 and cc[-1] == 20
    np.testing.assert_array_equal(np.unique(cc), np.arange(21))


def test_shifting_every_centre_changes_nothing() -> None:
    rng = np.random.default_rng(1)
    centres = np.cumsum(rng.normal(0, 6, (200, 2)), axis=0) + 300
    detected = rng.random(200) > 0.1
    base = frame_cc(centres, detected)
    for offset in ([13.0, -7.5], [-250.25, 400.0]):
        np.testing.assert_array_equal(frame_cc(centres + np.array(offset), detected), base)


def test_cc_needs_both_frames_detected() -> None:
    centres = np.array([[0, 0], [10, 0], [10, 0], [30, 0], [30, 0]], float)
    cc = frame_cc(centres, np.array([True, True, False, True, True]))
    np.testing.assert_array_equal(cc, [np.nan, 4, np.nan, np.nan, 0])


def test_custom_circles_and_bad_specs() -> None:
    spec = CircleSpec(n=5, r_min=1.0, r_max=5.0)
    assert circles_crossed([0, 0], [3.5, 0], spec) == 3
    assert circles_crossed([0, 0], [0, 9], CircleSpec(n=1, r_min=8.0, r_max=8.0)) == 1
    with pytest.raises(ConfigError, match=r"Circle count 0 "):
        CircleSpec(n=0)
    with pytest.raises(ConfigError, match=r"r_min=50.0, r_max=40.0"):
        CircleSpec(r_min=50.0)
    with pytest.raises(ValueError, match="must be finite"):
        circles_crossed([np.nan, 0], [0, 0])


# --- distance scaling -----------------------------------------------------------------------------


def test_distance_scale_hand_example() -> None:
    scale, d_max = distance_scale(np.array([10.0, 8.0, np.nan, 5.0]))
    assert d_max == 10.0
    np.testing.assert_array_equal(scale, [1.0, 0.8, np.nan, 0.5])
    with pytest.raises(LabelError, match="No frame has a positive"):
        distance_scale(np.array([np.nan, np.nan]))


def test_position_scaling_is_exact_through_label_frames() -> None:
    # Jumps 0, 5, 13 px -> CC 0, 2, 6. Robot drives along x at 1 m per 2 frames from 0 m; marker at x = 12 m,
    # y = 5 m: distances sqrt(12^2+5^2)=13, sqrt(11.5^2+25), sqrt(11^2+25), sqrt(10.5^2+25); d_max = 13.
    frames = _frames([0.0, 5.0, 13.0])
    t = np.array([t for t, _ in frames])
    track = PositionTrack(t_ns=t[[0, -1]], position_m=np.array([[0.0, 0, 0], [1.5, 0, 0]]), source="odom")
    dist = DistanceInputs(track=track, marker_position_m=np.array([12.0, 5.0, 0.0]))
    labels = label_frames(frames, MarkerDetector("DICT_6X6_250", 23), distance=dist)
    d = np.hypot([12.0, 11.5, 11.0, 10.5], 5.0)
    np.testing.assert_array_equal(labels.cc, [np.nan, 0, 2, 6])
    np.testing.assert_allclose(labels.d_marker_m, d, rtol=1e-12)
    np.testing.assert_allclose(labels.scale, d / 13.0, rtol=1e-12)
    np.testing.assert_allclose(labels.cc_scaled, [np.nan, 0, 2 * d[2] / 13, 6 * d[3] / 13], rtol=1e-12)
    assert labels.d_max_m == 13.0 and labels.distance_source == "odom" and labels.scaled


def test_positions_outside_track_give_no_cc() -> None:
    frames = _frames([5.0, 5.0, 5.0])
    t = np.array([t for t, _ in frames])
    track = PositionTrack(t_ns=t[:2], position_m=np.array([[0.0, 0, 0], [1.0, 0, 0]]), source="odom")
    labels = label_frames(
        frames,
        MarkerDetector(),
        distance=DistanceInputs(track, np.array([10.0, 0, 0])),
    )
    # frame 2 is 16.7 ms past the track (within 100 ms tolerance: holds the last position), frame 3 is 33 ms.
    assert np.isfinite(labels.scale[:3]).all()
    track_short = PositionTrack(t_ns=t[:2], position_m=track.position_m, source="odom")
    inputs = DistanceInputs(track_short, np.array([10.0, 0, 0]), tolerance_ns=20_000_000)
    labels = label_frames(frames, MarkerDetector(), distance=inputs)
    np.testing.assert_array_equal(np.isfinite(labels.cc_scaled), [False, True, True, False])


# --- labelling frames -----------------------------------------------------------------------------


def test_label_frames_counts_rendered_jumps() -> None:
    jumps = [0.0, 5.0, -13.0, 25.0, 50.0, 1.0, 0.0]
    labels = label_frames(_frames(jumps), MarkerDetector("DICT_6X6_250", 23))
    np.testing.assert_array_equal(labels.cc, [np.nan, 0, 2, 6, 12, 20, 0, 0])
    np.testing.assert_array_equal(labels.cc_scaled, labels.cc)
    np.testing.assert_allclose(np.diff(labels.u), jumps, atol=1.0)
    assert not labels.scaled and labels.distance_source == "none" and np.all(labels.scale == 1)
    assert set(labels.columns()) == {"t_ns", "u", "v", "detected", "cc", "scale", "cc_scaled"}


def test_missed_detection_masks_two_ccs() -> None:
    labels = label_frames(_frames([5.0, 5.0, 5.0, 5.0], blank=(2,)), MarkerDetector())
    np.testing.assert_array_equal(labels.detected, [True, True, False, True, True])
    np.testing.assert_array_equal(labels.cc, [np.nan, 2, np.nan, np.nan, 2])
    assert np.isnan(labels.u[2])


def test_detection_threads_and_lazy_decoding_change_nothing() -> None:
    frames = _frames([0.0, 5.0, -13.0, 25.0, 50.0, 1.0, 0.0, 3.0, 7.0], blank=(4,))
    detector = MarkerDetector("DICT_6X6_250", 23)
    want = detect_frames(frames, detector, threads=1)
    lazy = [(t, functools.partial(np.copy, img)) for t, img in frames]  # a decode the worker runs
    for threads in (2, 3):
        for items in (frames, lazy):
            got = detect_frames(items, detector, threads=threads)
            np.testing.assert_array_equal(got.t_ns, want.t_ns)
            np.testing.assert_array_equal(got.corners, want.corners)
            np.testing.assert_array_equal(got.detected, want.detected)
    assert want.detected.sum() == len(frames) - 1
    with pytest.raises(ConfigError, match="threads must be >= 1"):
        detect_frames(frames, detector, threads=0)


def test_tracking_finds_the_corners_a_whole_frame_search_finds() -> None:
    # Small steps (found near the last marker), a 150 px jump past the 64 px margin (whole-frame fallback), a
    # blank frame (nothing to track from: the next frame is searched whole) and a jump back.
    frames = _frames([0.0, 3.0, -7.0, 150.0, 2.0, 1.0, -260.0, 4.0, 5.0, 120.0, 90.0], blank=(5,))
    tracked = MarkerDetector()
    whole = MarkerDetector(config=DetectorConfig(search_margin_px=None))
    assert tracked.tracks and not whole.tracks
    for threads in (1, 2):
        got, want = detect_frames(frames, tracked, threads=threads), detect_frames(frames, whole, threads=threads)
        np.testing.assert_array_equal(got.detected, want.detected)
        np.testing.assert_array_equal(got.corners, want.corners)  # bit for bit, NaN where not detected
    assert want.detected.sum() == len(frames) - 1
    region = tracked.search_region(want.corners[1], frames[2][1].shape)
    u0, v0, u1, v1 = region
    assert (u1 - u0) * (v1 - v0) < 0.5 * 640 * 480  # the search is local...
    corners, ids = tracked.detect_all(frames[2][1], region)
    np.testing.assert_array_equal(corners[ids == 23][0], want.corners[2])  # ...and finds the same corners
    # The region: the corners' box grown by the margin, clipped to the frame.
    corners = np.array([[600.0, 10.0], [630.0, 10.0], [630.0, 40.0], [600.0, 40.0]], np.float32)
    assert tracked.search_region(corners, (480, 640)) == (536, 0, 640, 105)
    assert MarkerDetector(config=DetectorConfig(use_aruco3_detection=True)).search_region(corners, (480, 640)) is None
    with pytest.raises(ConfigError, match="search_margin_px = -1 is negative"):
        MarkerDetector(config=DetectorConfig(search_margin_px=-1))


def test_a_decode_error_on_a_detection_thread_reaches_the_caller() -> None:
    def corrupt() -> np.ndarray:
        raise RecordingError("frame 3 cannot be decoded: corrupt data?")

    frames: list = list(_frames([1.0, 1.0, 1.0, 1.0]))
    frames[3] = (frames[3][0], corrupt)
    with pytest.raises(RecordingError, match="frame 3 cannot be decoded"):
        detect_frames(frames, MarkerDetector(), threads=2)


def test_never_detected_marker_names_id_dictionary_seen_ids_and_fix() -> None:
    with pytest.raises(
        LabelError,
        match=r"id 40 of 'DICT_6X6_250' was never detected in 3 frames \(ids seen: \[23\]\)"
        r".*--marker-id / --dictionary",
    ):
        label_frames(_frames([1.0, 1.0]), MarkerDetector("DICT_6X6_250", 40))
    with pytest.raises(LabelError, match="no camera frames"):
        label_frames([], MarkerDetector())


def test_unordered_stamps_rejected() -> None:
    frames = _frames([1.0, 1.0])
    frames[2] = (frames[1][0], frames[2][1])
    with pytest.raises(RecordingError, match=r"Camera frame 2 has stamp .*strictly increasing"):
        label_frames(frames, MarkerDetector())


# --- windows --------------------------------------------------------------------------------------


def test_window_c3_hand_example() -> None:
    t = np.arange(10) * 100
    cc = np.array([np.nan, 1, 2, 3, 4, np.nan, 6, 7, 8, 9])
    labels = _labels(t, cc)
    res = window_labels(labels, np.array([0, 100, 400, 1000, 600]), np.array([400, 400, 900, 2000, 600]))
    # [0,400]: frames 0..4 (inclusive ends), 4/5 valid, C3 = 10. [100,400]: 1..4 -> 10, coverage 1.
    # [400,900]: frames 4..9 -> 5/6 = 0.833 valid, C3 = 34. [1000,2000]: no frames. [600,600]: frame 6 -> 6.
    np.testing.assert_allclose(res.c3, [10, 10, 34, np.nan, 6])
    np.testing.assert_allclose(res.coverage, [0.8, 1.0, 5 / 6, 0.0, 1.0])
    np.testing.assert_array_equal(res.n_frames, [5, 4, 6, 0, 1])
    assert [(s.index, s.reason) for s in res.skipped] == [(3, "no camera frames in window")]
    c3, cov = window_c3(labels, np.array([0]), np.array([400]), coverage_min=0.81)
    assert np.isnan(c3[0]) and cov[0] == pytest.approx(0.8)
    skipped = window_labels(labels, np.array([0]), np.array([400]), coverage_min=0.81).skipped
    assert skipped[0].reason == "coverage 0.800 < 0.810 (4/5 frames with a CC)"


def test_window_c3_matches_brute_force() -> None:
    rng = np.random.default_rng(2)
    t = np.cumsum(rng.integers(10_000_000, 25_000_000, 3000))
    cc = rng.integers(0, 21, 3000).astype(float) * rng.uniform(0.2, 1.0, 3000)
    cc[rng.random(3000) < 0.15] = np.nan
    starts = rng.integers(t[0] - 10**9, t[-1], 400)
    ends = starts + rng.integers(0, 2 * 10**9, 400)
    c3, cov = window_c3(_labels(t, cc), starts, ends, coverage_min=0.8)
    for j in range(400):
        inside = (t >= starts[j]) & (t <= ends[j])
        n_valid = np.isfinite(cc[inside]).sum()
        exp_cov = n_valid / inside.sum() if inside.any() else 0.0
        assert cov[j] == pytest.approx(exp_cov)
        if inside.any() and exp_cov >= 0.8:
            assert c3[j] == pytest.approx(np.nansum(cc[inside]))
        else:
            assert np.isnan(c3[j])


def test_window_input_errors() -> None:
    labels = _labels(np.arange(5), np.ones(5))
    with pytest.raises(ValueError, match="ends at 1 ns before it starts at 3 ns"):
        window_c3(labels, np.array([3]), np.array([1]))
    with pytest.raises(ValueError, match="one shape"):
        window_c3(labels, np.array([0, 1]), np.array([3]))
    with pytest.raises(ConfigError, match=r"Coverage threshold 1.5 "):
        window_c3(labels, np.array([0]), np.array([3]), coverage_min=1.5)


def test_dataset_c3_max_over_all_terrains() -> None:
    per_terrain = [np.array([2.0, np.nan, 5.0]), np.array([10.0, 0.0]), np.array([np.nan])]
    c3_max = dataset_c3_max(per_terrain)
    assert c3_max == 10.0
    with pytest.raises(LabelError, match="from 0 labelled windows"):
        dataset_c3_max([np.array([np.nan])])


# --- label_recording ------------------------------------------------------------------------------


def _recording(frames: list[tuple[int, np.ndarray]], **kw: object) -> Recording:
    return Recording(source="synthetic", images=_ListSource(frames), **kw)  # type: ignore[arg-type]


def _odom(t: np.ndarray, pos: np.ndarray) -> OdomStream:
    n = len(t)
    return OdomStream(t, pos, np.tile([0.0, 0, 0, 1], (n, 1)), np.zeros((n, 3)), np.zeros((n, 3)))


def test_label_recording_prefers_odom_then_gps_then_pnp_then_none() -> None:
    frames = _frames([5.0, 13.0])
    t = np.array([f[0] for f in frames])
    pos = np.array([[0.0, 0, 0], [1.0, 0, 0], [2.0, 0, 0]])
    origin = {"lat_deg": 42.3765, "lon_deg": -71.1474, "alt_m": 10.0}
    meta = {
        "marker": {"position_m": [6.0, 0.0, 0.0], "size_m": 1.0, "dictionary": "DICT_6X6_250", "id": 23},
        "geodetic_origin": origin,
    }
    lat, lon, alt = pymap3d.enu2geodetic(
        pos[:, 0], pos[:, 1], pos[:, 2], origin["lat_deg"], origin["lon_deg"], origin["alt_m"]
    )
    gps = GpsStream(t, np.asarray(lat), np.asarray(lon), np.asarray(alt))
    cam = CameraInfo(640, 480, K_SYN, np.zeros(5))
    expected_scale = np.array([6.0, 5.0, 4.0]) / 6.0

    by_odom = label_recording(_recording(frames, odom=_odom(t, pos), gps=gps, camera_info=cam, metadata=meta))
    assert by_odom.distance_source == "odom" and by_odom.marker_id == 23
    np.testing.assert_allclose(by_odom.scale, expected_scale, rtol=1e-12)
    np.testing.assert_allclose(by_odom.cc_scaled, [np.nan, 2 * 5 / 6, 6 * 4 / 6], rtol=1e-12)

    by_gps = label_recording(_recording(frames, gps=gps, camera_info=cam, metadata=meta))
    assert by_gps.distance_source == "gps"
    np.testing.assert_allclose(by_gps.scale, expected_scale, rtol=1e-6)

    by_pnp = label_recording(_recording(frames, camera_info=cam, metadata={"marker": {"size_m": 1.0, "id": 23}}))
    assert by_pnp.distance_source == "pnp"
    np.testing.assert_allclose(by_pnp.d_marker_m, np.hypot(Z_M, (by_pnp.u - 320) * Z_M / 600), rtol=0.03)

    by_arg = label_recording(_recording(frames, camera_info=cam), marker_id=23, marker_size_m=2.0)
    np.testing.assert_allclose(by_arg.d_marker_m, 2 * by_pnp.d_marker_m, rtol=1e-6)

    with pytest.warns(UserWarning, match="not distance-scaled.*--marker-size"):
        unscaled = label_recording(_recording(frames), marker_id=23, coverage_min=0.5)
    assert not unscaled.scaled and unscaled.coverage_min == 0.5
    np.testing.assert_array_equal(unscaled.cc_scaled, [np.nan, 2, 6])


def test_label_recording_errors() -> None:
    with pytest.raises(ConfigError, match=r"No marker id for 'synthetic'.*--marker-id"):
        label_recording(_recording(_frames([1.0])))
    with pytest.raises(LabelError, match=r"'synthetic' has no camera images"):
        label_recording(Recording(source="synthetic"), marker_id=23)
    with pytest.raises(ConfigError, match="'DICT_FOO'"):
        label_recording(_recording(_frames([1.0])), marker_id=23, dictionary="DICT_FOO")


def test_labeller_is_a_picklable_label_fn() -> None:
    frames = _frames([5.0, 13.0, 0.0])
    rec = _recording(frames, metadata={"marker": {"id": 23}})
    t = np.array([f[0] for f in frames])
    labeller = pickle.loads(pickle.dumps(C3Labeller(coverage_min=0.5)))
    with pytest.warns(UserWarning, match="not distance-scaled"):
        c3, cov = labeller(rec, np.array([t[0], t[2]]), np.array([t[3], t[3]]))
    np.testing.assert_allclose(c3, [8.0, 6.0])
    np.testing.assert_allclose(cov, [0.75, 1.0])
