"""The C3 (count-circles-crossed) stability label, exactly as the paper's Algorithm 1 (Sec. III-B).

For every camera frame ``i`` whose predecessor ``i-1`` also shows the marker:

1. ``n`` concentric circles with linearly spaced radii ``r_1 .. r_n`` (paper: 20 circles, 2 to 40 px) are
   drawn around the marker centre of frame ``i-1``;
2. ``CC_i`` = number of those circles the centre of frame ``i`` lies beyond, ``#{k : r_k < |c_i - c_{i-1}|}``.
   The comparison is **strict**: a centre exactly on circle ``k`` (to 1e-9 px) has not crossed it.
   A static marker gives 0; a jump beyond ``r_max`` gives ``n``;
3. ``CC_i`` is scaled by ``d_i / d_max`` with ``d_i`` the robot's distance from the marker at frame ``i``
   and ``d_max`` the largest such distance over the trial (all frames with a known distance);
4. the C3 of a window is the sum of the scaled CCs of the frames stamped inside it (both ends inclusive);
5. the network's target is ``GT = C3 / C3_max`` with ``C3_max`` the largest window C3 over all terrains.

The steering-compensated variant (:mod:`.compensation`, ``c3="compensated"``) changes step 2 only: the
circles are drawn around the previous centre moved by the low-frequency yaw of the robot between the frames.

Frames without a CC (marker missing in ``i`` or ``i-1``, the first frame, no distance) are NaN in the
per-frame table. They count against a window's *coverage* (frames with a CC / frames stamped inside);
windows below ``coverage_min`` get no label (NaN) and are listed with the reason, never silently 0.

The distance ``d_i`` comes from, in order of preference: the robot positions (``/odom``, else GPS fixes
mapped to the ENU world frame around ``metadata["geodetic_origin"]``) interpolated at the frame stamps and
the marker position from the trial metadata; else ``cv2.solvePnP`` on the marker corners with the camera
intrinsics and the marker size; else no scaling (scale 1, ``distance_source == "none"``, with a warning).
"""

from __future__ import annotations

import functools
import os
import warnings
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from stability_nav.errors import ConfigError, LabelError, RecordingError
from stability_nav.estimator.labels.aruco import (
    DEFAULT_DICTIONARY,
    Detection,
    DetectorConfig,
    MarkerDetector,
    marker_distance_pnp,
)
from stability_nav.estimator.labels.circles import CircleSpec, circles_crossed_many
from stability_nav.geo import gps_to_enu
from stability_nav.io.trial_meta import TrialMeta
from stability_nav.parallel import prefetch
from stability_nav.recording import CameraInfo, Recording
from stability_nav.spec import COVERAGE_MIN

if TYPE_CHECKING:
    from stability_nav.estimator.labels.compensation import Compensation

#: How far (ns) outside a position stream's time span a frame may lie and still take the edge position.
POSITION_TOLERANCE_NS = 100_000_000

#: Upper bound of the default number of detection threads (:func:`detection_threads`).
MAX_DETECTION_THREADS = 4

def circles_crossed(prev_uv: np.ndarray, cur_uv: np.ndarray, spec: CircleSpec | None = None) -> int:
    """CC of one frame pair: ``#{k : r_k < |cur - prev|}`` (strict), both centres (2,) in px.

    Raises:
        ValueError: A centre is not finite (use :func:`circles_crossed_many` for masked input).
    """
    cc = circles_crossed_many(np.reshape(prev_uv, (1, 2)), np.reshape(cur_uv, (1, 2)), spec)[0]
    if not np.isfinite(cc):
        raise ValueError(f"Centres {prev_uv!r} and {cur_uv!r} must be finite to count crossed circles.")
    return int(cc)


def frame_cc(centres: np.ndarray, detected: np.ndarray, spec: CircleSpec | None = None) -> np.ndarray:
    """Raw CC of every frame against its predecessor.

    Args:
        centres: (N, 2) marker centres (px), any value where not detected.
        detected: (N,) bool, marker found in the frame.
        spec: The circles.

    Returns:
        (N,) float64: ``cc[i]`` for frames where ``i-1`` and ``i`` both show the marker, NaN elsewhere
        (always NaN for frame 0).
    """
    centres = np.where(np.asarray(detected, bool)[:, None], np.asarray(centres, np.float64), np.nan)
    cc = np.full(len(centres), np.nan)
    if len(centres) > 1:
        cc[1:] = circles_crossed_many(centres[:-1], centres[1:], spec)
    return cc


@dataclass(frozen=True)
class PositionTrack:
    """Robot positions in the world frame of the marker position.

    Attributes:
        t_ns: (M,) int64 stamps (ns), increasing.
        position_m: (M, 3) positions (m).
        source: Where they came from (``"odom"`` or ``"gps"``).
    """

    t_ns: np.ndarray
    position_m: np.ndarray
    source: str


def interpolate_positions(
    track: PositionTrack, t_ns: np.ndarray, tolerance_ns: int = POSITION_TOLERANCE_NS
) -> np.ndarray:
    """Linearly interpolate ``track`` at ``t_ns`` (N,); (N, 3) m.

    Frames up to ``tolerance_ns`` outside the track's span take its first/last position; frames further
    out get NaN (no extrapolation), so they get no distance and hence no CC.
    """
    t = np.asarray(track.t_ns, np.int64)
    q = np.asarray(t_ns, np.int64)
    rel_t, rel_q = (t - t[0]).astype(np.float64), (q - t[0]).astype(np.float64)
    pos = np.column_stack([np.interp(rel_q, rel_t, track.position_m[:, k]) for k in range(3)])
    pos[(q < t[0] - tolerance_ns) | (q > t[-1] + tolerance_ns)] = np.nan
    return pos


def distance_scale(d_marker_m: np.ndarray) -> tuple[np.ndarray, float]:
    """Algorithm 1's scaling ``d_i / d_max`` with ``d_max`` the largest finite distance of the trial.

    Args:
        d_marker_m: (N,) robot-to-marker distance per frame (m), NaN where unknown.

    Returns:
        ``(scale (N,), d_max_m)``; scale is NaN where the distance is unknown.

    Raises:
        LabelError: No frame has a positive distance.
    """
    d = np.asarray(d_marker_m, np.float64)
    finite = d[np.isfinite(d)]
    if finite.size == 0 or finite.max() <= 0.0:
        raise LabelError(
            "No frame has a positive robot-to-marker distance; check the marker position / marker size, "
            "or label without distance scaling."
        )
    d_max = float(finite.max())
    return d / d_max, d_max


@dataclass(frozen=True)
class FrameDetections:
    """Marker detections over a recording's frames.

    Attributes:
        t_ns: (N,) int64 frame stamps (ns), strictly increasing.
        centres: (N, 2) float64 marker centres (u, v) in px; NaN where not detected.
        corners: (N, 4, 2) float32 corners in px; NaN where not detected.
        detected: (N,) bool.
        ids_seen: Every id of the dictionary seen in any frame, sorted.
    """

    t_ns: np.ndarray
    centres: np.ndarray
    corners: np.ndarray
    detected: np.ndarray
    ids_seen: tuple[int, ...]


def _never_detected(detector: MarkerDetector, n_frames: int, ids_seen: set[int]) -> LabelError:
    seen = sorted(ids_seen)
    return LabelError(
        f"Marker id {detector.marker_id!r} of {detector.dictionary!r} was never detected "
        f"in {n_frames} frames "
        f"(ids seen: {seen!r}); pass the right --marker-id / --dictionary."
    )


def _check_stamps(t_ns: np.ndarray) -> None:
    bad = np.flatnonzero(np.diff(t_ns) <= 0)
    if bad.size:
        i = int(bad[0]) + 1
        raise RecordingError(
            f"Camera frame {i} has stamp {int(t_ns[i])!r} ns, "
            f"not after the previous {int(t_ns[i - 1])!r} ns; "
            "frames must be in strictly increasing time order (re-index or sort the recording)."
        )


def detection_threads() -> int:
    """Default number of detection threads: the machine's CPUs, at most :data:`MAX_DETECTION_THREADS`."""
    return max(1, min(MAX_DETECTION_THREADS, os.cpu_count() or 1))


def detect_frames(
    frames: Iterable[tuple[int, np.ndarray | Callable[[], np.ndarray]]],
    detector: MarkerDetector,
    *,
    threads: int | None = None,
) -> FrameDetections:
    """Run ``detector`` over ``(t_ns, image)`` frames (e.g. ``ImageSource.frames()``).

    The frames are read on a background thread a few frames ahead (:func:`~stability_nav.parallel.prefetch`).
    With tracking (``detector.config.search_margin_px``, the default) they are decoded on ``threads`` worker
    threads and detected in turn, each first within a margin around the marker of the frame before
    (:meth:`MarkerDetector.detect_tracked`); without it they are decoded and detected whole on ``threads``
    worker threads (``detectMarkers`` and ``cv2.imdecode`` release the GIL). Either way in order, and the result
    does not depend on ``threads``. An image may also be a zero-argument callable that returns it (e.g.
    ``BagImageSource.lazy_frames()``): a worker decodes it, so decoding runs in parallel.

    Args:
        frames: ``(t_ns, image or decode)`` in time order.
        detector: The marker detector.
        threads: Worker threads; :func:`detection_threads` when None, 1 for no threads.

    Raises:
        LabelError: No frames, or the marker id is never detected (the message lists the ids seen).
        RecordingError: Stamps not strictly increasing, or a frame that is not a uint8 image.
    """
    threads = detection_threads() if threads is None else int(threads)
    if threads < 1:
        raise ConfigError(f"Detection threads must be >= 1, got {threads!r}.")
    stamps: list[int] = []
    corners: list[np.ndarray] = []
    ids_seen: set[int] = set()
    nan_corners = np.full((4, 2), np.nan, np.float32)
    if threads == 1:
        frames = ((t, _decode_one(image)) for t, image in frames)
    detect = _detect_in_turn if detector.tracks else _detect_all
    for t_ns, (_, ids, hit) in detect(prefetch(frames), detector, threads):
        ids_seen.update(ids.tolist())
        stamps.append(int(t_ns))
        corners.append(nan_corners if hit is None else hit.corners)
    if not stamps:
        raise LabelError("The recording has no camera frames; record the camera topic or pass the image topic.")
    corner_arr = np.stack(corners)
    detected = np.isfinite(corner_arr[:, 0, 0])
    if not detected.any():
        raise _never_detected(detector, len(stamps), ids_seen)
    t = np.asarray(stamps, np.int64)
    _check_stamps(t)
    centres = corner_arr.astype(np.float64).mean(axis=1)
    return FrameDetections(t, centres, corner_arr, detected, tuple(sorted(ids_seen)))


#: What a frame's detection yields: every marker's corners (M, 4, 2), their ids (M,) and this marker's detection.
Found = tuple[np.ndarray, np.ndarray, Detection | None]


def _decode_one(image):
    return image() if callable(image) else image


def _detect_one(detector: MarkerDetector, image) -> Found:
    corners, ids = detector.detect_all(_decode_one(image))
    return corners, ids, detector.select(corners, ids)


def _in_order(frames: Iterator[tuple[int, Any]], fn: Callable, threads: int, *args) -> Iterator[tuple[int, Any]]:
    """``(t_ns, fn(*args, image))`` per frame, in order; over ``threads`` threads (at most ``2 * threads`` frames
    in flight), or in this thread when ``threads`` is 1."""
    if threads == 1:
        for t_ns, image in frames:
            yield t_ns, fn(*args, image)
        return
    with ThreadPoolExecutor(threads, thread_name_prefix="detect") as pool:
        pending: deque[tuple[int, Future]] = deque()
        try:
            for t_ns, image in frames:
                pending.append((t_ns, pool.submit(fn, *args, image)))
                if len(pending) >= 2 * threads:
                    t, fut = pending.popleft()
                    yield t, fut.result()
            while pending:
                t, fut = pending.popleft()
                yield t, fut.result()
        finally:
            for _, fut in pending:
                fut.cancel()


def _detect_all(
    frames: Iterator[tuple[int, Any]], detector: MarkerDetector, threads: int
) -> Iterator[tuple[int, Found]]:
    """Whole-frame detection of every frame, decoded and detected on ``threads`` threads (threads = 1: the
    prefetch thread decodes, this one detects)."""
    return _in_order(frames, _detect_one, threads, detector)


def _detect_in_turn(
    frames: Iterator[tuple[int, Any]], detector: MarkerDetector, threads: int
) -> Iterator[tuple[int, Found]]:
    """Tracking: frames decoded on ``threads`` threads, detected here one after the other, each first near the
    marker of the frame before."""
    previous = None
    for t_ns, image in _in_order(frames, _decode_one, threads):
        corners, ids, hit = detector.detect_tracked(image, previous)
        previous = None if hit is None else hit.corners
        yield t_ns, (corners, ids, hit)


@dataclass(frozen=True)
class DistanceInputs:
    """What the distance scaling may use; the first usable of positions, PnP, none is taken.

    Attributes:
        track: Robot positions in the marker's world frame.
        marker_position_m: (3,) marker centre in that frame (m).
        camera: Camera intrinsics for PnP.
        marker_size_m: Marker side (m) for PnP.
        tolerance_ns: See :func:`interpolate_positions`.
    """

    track: PositionTrack | None = None
    marker_position_m: np.ndarray | None = None
    camera: CameraInfo | None = None
    marker_size_m: float | None = None
    tolerance_ns: int = POSITION_TOLERANCE_NS

    def method(self) -> str:
        """``"positions"``, ``"pnp"`` or ``"none"``."""
        if self.track is not None and self.marker_position_m is not None:
            return "positions"
        if self.camera is not None and self.marker_size_m is not None:
            return "pnp"
        return "none"

    def source_name(self) -> str:
        """What :attr:`FrameLabels.distance_source` records: the track's source, ``"pnp"`` or ``"none"``."""
        method = self.method()
        return self.track.source if method == "positions" and self.track is not None else method


def _distance_positions(det: FrameDetections, inputs: DistanceInputs) -> np.ndarray:
    pos = interpolate_positions(inputs.track, det.t_ns, inputs.tolerance_ns)  # type: ignore[arg-type]
    return np.linalg.norm(pos - np.asarray(inputs.marker_position_m, np.float64).reshape(1, 3), axis=1)


def _distance_pnp(det: FrameDetections, inputs: DistanceInputs) -> np.ndarray:
    cam = inputs.camera
    d = np.full(len(det.t_ns), np.nan)
    for i in np.flatnonzero(det.detected):
        d[i] = marker_distance_pnp(det.corners[i], cam.K, cam.D, float(inputs.marker_size_m))  # type: ignore
    return d


def _distance_none(det: FrameDetections, inputs: DistanceInputs) -> np.ndarray:
    return np.ones(len(det.t_ns))


_DISTANCE_METHODS: dict[str, Callable[[FrameDetections, DistanceInputs], np.ndarray]] = {
    "positions": _distance_positions,
    "pnp": _distance_pnp,
    "none": _distance_none,
}


@dataclass(frozen=True)
class FrameLabels:
    """The per-frame C3 table of one recording, plus how it was made.

    Attributes:
        t_ns: (N,) int64 frame stamps (ns).
        u, v: (N,) float64 marker centre (px), NaN where not detected.
        detected: (N,) bool.
        cc: (N,) float64 raw circles-crossed count, NaN where frame or predecessor lacks the marker.
        scale: (N,) float64 ``d_marker / d_max`` (1 when unscaled), NaN where the distance is unknown.
        cc_scaled: (N,) float64 ``cc * scale``; NaN where either is NaN. These are what windows sum.
        d_marker_m: (N,) float64 robot-to-marker distance (m), NaN where unknown or unscaled.
        d_max_m: Largest distance of the trial (m); NaN when unscaled.
        distance_source: ``"odom"``, ``"gps"``, ``"pnp"`` or ``"none"`` (no scaling).
        dictionary, marker_id: The tracked marker.
        circles: The circles used.
        coverage_min: Default coverage threshold for :func:`window_c3`.
        ids_seen: Every marker id seen in the recording.
        c3_method: ``"paper"`` (Algorithm 1) or ``"compensated"`` (:mod:`.compensation`: ``cc`` counted from the
            previous centre moved by the low-frequency yaw).
    """

    t_ns: np.ndarray
    u: np.ndarray
    v: np.ndarray
    detected: np.ndarray
    cc: np.ndarray
    scale: np.ndarray
    cc_scaled: np.ndarray
    d_marker_m: np.ndarray
    d_max_m: float
    distance_source: str
    dictionary: str
    marker_id: int
    circles: CircleSpec = field(default_factory=CircleSpec)
    coverage_min: float = COVERAGE_MIN
    ids_seen: tuple[int, ...] = ()
    c3_method: str = "paper"

    @property
    def scaled(self) -> bool:
        """False when no distance was available and every scale is 1 (flagged, see module docstring)."""
        return self.distance_source != "none"

    @property
    def valid(self) -> np.ndarray:
        """(N,) bool frames with a usable scaled CC."""
        return np.isfinite(self.cc_scaled)

    def columns(self) -> dict[str, np.ndarray]:
        """The per-frame table: ``t_ns, u, v, detected, cc, scale, cc_scaled`` (each (N,))."""
        return {
            "t_ns": self.t_ns,
            "u": self.u,
            "v": self.v,
            "detected": self.detected,
            "cc": self.cc,
            "scale": self.scale,
            "cc_scaled": self.cc_scaled,
        }


def labels_from_detections(
    det: FrameDetections,
    detector: MarkerDetector,
    *,
    circles: CircleSpec | None = None,
    distance: DistanceInputs | None = None,
    coverage_min: float = COVERAGE_MIN,
    steering: np.ndarray | None = None,
) -> FrameLabels:
    """Turn detections into the per-frame C3 table (CC, distance scale, scaled CC).

    ``steering``: (N, 3, 3) homographies of frame ``i-1`` -> ``i`` for the steering-compensated count
    (:func:`~stability_nav.estimator.labels.compensation.steering_homographies`); None: the paper's count.
    """
    circles = circles if circles is not None else CircleSpec()
    distance = distance if distance is not None else DistanceInputs()
    _check_coverage_min(coverage_min)
    if steering is None:
        cc = frame_cc(det.centres, det.detected, circles)
    else:
        from stability_nav.estimator.labels.compensation import compensated_frame_cc

        cc, _ = compensated_frame_cc(det.centres, det.detected, steering, circles)
    method = distance.method()
    d = _DISTANCE_METHODS[method](det, distance)
    scale, d_max = distance_scale(d) if method != "none" else (d, float("nan"))
    return FrameLabels(
        t_ns=det.t_ns,
        u=det.centres[:, 0].copy(),
        v=det.centres[:, 1].copy(),
        detected=det.detected,
        cc=cc,
        scale=scale,
        cc_scaled=cc * scale,
        d_marker_m=d if method != "none" else np.full(len(d), np.nan),
        d_max_m=d_max,
        distance_source=distance.source_name(),
        dictionary=detector.dictionary,
        marker_id=detector.marker_id,
        circles=circles,
        coverage_min=coverage_min,
        ids_seen=det.ids_seen,
        c3_method="paper" if steering is None else "compensated",
    )


def label_frames(
    frames: Iterable[tuple[int, np.ndarray | Callable[[], np.ndarray]]],
    detector: MarkerDetector,
    *,
    circles: CircleSpec | None = None,
    distance: DistanceInputs | None = None,
    coverage_min: float = COVERAGE_MIN,
) -> FrameLabels:
    """Detect the marker in every ``(t_ns, image)`` frame and build the per-frame C3 table.

    Args:
        frames: Frames in time order, e.g. ``recording.images.frames()``; images (H, W) grey or
            (H, W, 3) BGR uint8, or zero-argument callables returning them (see :func:`detect_frames`).
        detector: The marker detector (built once, reused for every frame).
        circles: The circles; the paper's when None.
        distance: Inputs for the distance scaling; no scaling (flagged) when None.
        coverage_min: Stored as the default window coverage threshold.

    Raises:
        LabelError: No frames or the marker never detected (lists the ids seen and the fix).
    """
    det = detect_frames(frames, detector)
    return labels_from_detections(det, detector, circles=circles, distance=distance, coverage_min=coverage_min)


def _gps_track(recording: Recording) -> PositionTrack | None:
    origin = TrialMeta.of(recording.metadata).geodetic_origin
    gps = recording.gps
    if gps is None or origin is None or len(gps.t_ns) == 0:
        return None
    return PositionTrack(np.asarray(gps.t_ns, np.int64), gps_to_enu(gps, origin), "gps")


def _odom_track(recording: Recording) -> PositionTrack | None:
    odom = recording.odom
    if odom is None or len(odom.t_ns) == 0:
        return None
    return PositionTrack(np.asarray(odom.t_ns, np.int64), np.asarray(odom.position, np.float64), "odom")


def distance_inputs_from_recording(recording: Recording, marker_size_m: float | None = None) -> DistanceInputs:
    """Collect what a recording offers for the distance scaling.

    Positions: ``/odom`` if present, else GPS fixes in ENU around ``metadata["geodetic_origin"]``; both need
    ``metadata["marker"]["position_m"]``. PnP: ``recording.camera_info`` and a marker size (``marker_size_m``
    wins over ``metadata["marker"]["size_m"]``).
    """
    marker = TrialMeta.of(recording.metadata).marker
    position = None if marker is None else marker.position_m
    track = None
    if position is not None:
        track = _odom_track(recording) or _gps_track(recording)
    size = marker_size_m if marker_size_m is not None or marker is None else marker.size_m
    return DistanceInputs(
        track=track,
        marker_position_m=None if position is None else np.asarray(position, np.float64),
        camera=recording.camera_info,
        marker_size_m=None if size is None else float(size),
    )


def label_recording(
    recording: Recording,
    *,
    dictionary: str | None = None,
    marker_id: int | None = None,
    circles: CircleSpec | None = None,
    coverage_min: float = COVERAGE_MIN,
    marker_size_m: float | None = None,
    detector_config: DetectorConfig | None = None,
    detections: FrameDetections | None = None,
    c3: str = "paper",
    compensation: Compensation | None = None,
) -> FrameLabels:
    """Label every camera frame of a recording (detection, CC, distance scaling).

    Args:
        recording: Needs ``images``; ``odom``/``gps``/``camera_info``/``metadata`` are used when present.
        dictionary: Dictionary name; ``metadata["marker"]["dictionary"]`` or ``DICT_6X6_250`` when None.
        marker_id: Marker id; ``metadata["marker"]["id"]`` when None.
        circles: The circles; the paper's when None.
        coverage_min: Default window coverage threshold stored in the result.
        marker_size_m: Marker side (m) for PnP; overrides ``metadata["marker"]["size_m"]``.
        detector_config: ArUco detector parameters.
        detections: The recording's frames already run through :func:`detect_frames` with the detector
            :func:`recording_detector` gives (e.g. while its other streams were read); detected here when None.
        c3: ``"paper"`` (Algorithm 1) or ``"compensated"`` (steering-compensated, :mod:`.compensation`).
        compensation: Settings of the compensated count; the defaults when None.

    Raises:
        LabelError: No images, or the marker never detected; for ``"compensated"``, no IMU gyro, camera
            intrinsics or camera mounting.
        ConfigError: No marker id given or in the metadata; unknown dictionary or ``c3`` method.
    """
    from stability_nav.estimator.labels.compensation import Compensation, check_c3_method, steering_homographies

    check_c3_method(c3)
    if recording.images is None:
        raise LabelError(f"Recording {recording.source!r} has no camera images; pass the image topic (--image-topic).")
    detector = recording_detector(recording, dictionary, marker_id, detector_config)
    distance = distance_inputs_from_recording(recording, marker_size_m)
    if distance.method() == "none":
        warnings.warn(
            "No robot/marker positions and no camera intrinsics + marker size "
            f"for {recording.source!r}: C3 is "
            "not distance-scaled (scale 1); pass --marker-size or record camera_info / odometry.",
            stacklevel=2,
        )
    steering = None
    if c3 == "compensated":  # the streams are checked before the frames are detected
        steering = functools.partial(steering_homographies, recording, comp=compensation or Compensation())
        steering(np.asarray(recording.images.stamps(), np.int64)[:2])
    if detections is None:
        detections = detect_frames(image_frames(recording.images), detector)
    return labels_from_detections(
        detections,
        detector,
        circles=circles,
        distance=distance,
        coverage_min=coverage_min,
        steering=None if steering is None else steering(detections.t_ns),
    )


def recording_detector(
    recording: Recording,
    dictionary: str | None = None,
    marker_id: int | None = None,
    detector_config: DetectorConfig | None = None,
) -> MarkerDetector:
    """The marker detector :func:`label_recording` uses: ``dictionary`` / ``marker_id`` where given, else the
    trial metadata's marker (dictionary ``DICT_6X6_250`` when neither says).

    Raises:
        ConfigError: No marker id given or in the metadata; unknown dictionary or id outside it.
    """
    marker = TrialMeta.of(recording.metadata).marker
    dictionary = dictionary or (marker.dictionary if marker else None) or DEFAULT_DICTIONARY
    marker_id = marker_id if marker_id is not None or marker is None else marker.marker_id
    if marker_id is None:
        raise ConfigError(f"No marker id for {recording.source!r} (no trial metadata); pass --marker-id.")
    return MarkerDetector(dictionary, int(marker_id), detector_config)


def image_frames(images, grey: bool = True) -> Iterator[tuple[int, Any]]:
    """``images.lazy_frames(grey)`` where the source has it (decoding left to the detection threads; JPEG frames
    straight to grey, which is what the detector works on), else ``images.frames()``: what :func:`detect_frames`
    takes."""
    lazy = getattr(images, "lazy_frames", None)
    return lazy(grey=grey) if lazy is not None else images.frames()


@dataclass(frozen=True)
class SkippedWindow:
    """A window that got no label.

    Attributes:
        index: Position in the window arrays.
        t_start_ns, t_end_ns: The window (ns).
        coverage: Fraction of its frames with a CC.
        reason: Human-readable why.
    """

    index: int
    t_start_ns: int
    t_end_ns: int
    coverage: float
    reason: str


@dataclass(frozen=True)
class WindowC3:
    """C3 of many windows.

    Attributes:
        c3: (N,) float64 sum of scaled CC inside each window; NaN for skipped windows.
        coverage: (N,) float64 frames with a CC / frames stamped inside (0 for windows with no frames).
        n_frames: (N,) int64 frames stamped inside each window.
        skipped: The windows without a label and why, in index order.
    """

    c3: np.ndarray
    coverage: np.ndarray
    n_frames: np.ndarray
    skipped: list[SkippedWindow]


def _check_coverage_min(coverage_min: float) -> None:
    if not 0.0 <= coverage_min <= 1.0:
        raise ConfigError(f"Coverage threshold {coverage_min!r} must be in [0, 1] (default {COVERAGE_MIN}).")


def _skip_reasons(
    t_start: np.ndarray,
    t_end: np.ndarray,
    coverage: np.ndarray,
    n_frames: np.ndarray,
    n_valid: np.ndarray,
    keep: np.ndarray,
    coverage_min: float,
) -> list[SkippedWindow]:
    skipped = []
    for i in np.flatnonzero(~keep):
        reason = (
            "no camera frames in window"
            if n_frames[i] == 0
            else f"coverage {coverage[i]:.3f} < {coverage_min:.3f} ({n_valid[i]}/{n_frames[i]} frames with a CC)"
        )
        skipped.append(SkippedWindow(int(i), int(t_start[i]), int(t_end[i]), float(coverage[i]), reason))
    return skipped


def window_labels(
    frame_labels: FrameLabels, t_start_ns: np.ndarray, t_end_ns: np.ndarray, coverage_min: float | None = None
) -> WindowC3:
    """C3, coverage and skip reasons of windows ``[t_start_ns[j], t_end_ns[j]]`` (ns, both inclusive).

    Args:
        frame_labels: The per-frame table.
        t_start_ns: (N,) int64 window starts (ns).
        t_end_ns: (N,) int64 window ends (ns), each >= its start.
        coverage_min: Minimum coverage for a label; ``frame_labels.coverage_min`` when None.

    Raises:
        ValueError: Start/end shapes differ or an end precedes its start.
        ConfigError: ``coverage_min`` outside [0, 1].
    """
    coverage_min = frame_labels.coverage_min if coverage_min is None else float(coverage_min)
    _check_coverage_min(coverage_min)
    t_start, t_end = np.asarray(t_start_ns, np.int64), np.asarray(t_end_ns, np.int64)
    if t_start.shape != t_end.shape or t_start.ndim != 1:
        raise ValueError(
            f"Window starts and ends must be (N,) arrays of one shape, found {t_start.shape} and {t_end.shape}"
        )
    if np.any(t_end < t_start):
        j = int(np.flatnonzero(t_end < t_start)[0])
        raise ValueError(f"Window {j} ends at {int(t_end[j])!r} ns before it starts at {int(t_start[j])!r} ns.")
    valid = frame_labels.valid
    cum_valid = np.concatenate([[0], np.cumsum(valid)])
    cum_cc = np.concatenate([[0.0], np.cumsum(np.where(valid, frame_labels.cc_scaled, 0.0))])
    lo = np.searchsorted(frame_labels.t_ns, t_start, side="left")
    hi = np.searchsorted(frame_labels.t_ns, t_end, side="right")
    n_frames, n_valid = hi - lo, cum_valid[hi] - cum_valid[lo]
    coverage = np.where(n_frames > 0, n_valid / np.maximum(n_frames, 1), 0.0)
    keep = (n_frames > 0) & (coverage >= coverage_min)
    c3 = np.where(keep, cum_cc[hi] - cum_cc[lo], np.nan)
    skipped = _skip_reasons(t_start, t_end, coverage, n_frames, n_valid, keep, coverage_min)
    return WindowC3(c3=c3, coverage=coverage, n_frames=n_frames.astype(np.int64), skipped=skipped)


def window_c3(
    frame_labels: FrameLabels, t_start_ns: np.ndarray, t_end_ns: np.ndarray, coverage_min: float | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """``(c3 (N,), coverage (N,))`` of windows; see :func:`window_labels` (which also gives skip reasons)."""
    res = window_labels(frame_labels, t_start_ns, t_end_ns, coverage_min)
    return res.c3, res.coverage


def dataset_c3_max(c3_per_trial: Iterable[np.ndarray]) -> float:
    """``C3_max``: the largest finite window C3 over all windows of all trials/terrains.

    Raises:
        LabelError: No finite C3 anywhere, or the maximum is 0 (nothing to normalise by).
    """
    arrays = [np.asarray(a, np.float64).ravel() for a in c3_per_trial]
    values = np.concatenate(arrays) if arrays else np.empty(0)
    values = values[np.isfinite(values)]
    if values.size == 0 or values.max() <= 0.0:
        raise LabelError(
            f"Cannot compute C3_max from {values.size} labelled windows (all NaN or 0); label more trials or "
            "lower the coverage threshold."
        )
    return float(values.max())


@dataclass(frozen=True)
class C3Labeller:
    """A picklable ``label_fn(recording, t_start_ns (N,), t_end_ns (N,)) -> (c3 (N,), coverage (N,))``.

    Fits :data:`stability_nav.estimator.labels.dataset.LabelFn`: labels every frame with :func:`label_recording`,
    then sums windows with :func:`window_c3`. Keep ``coverage_min`` equal to (or below) the dataset's own
    threshold: windows under it come back NaN.

    Attributes:
        dictionary, marker_id, circles, marker_size_m, detector_config, c3, compensation: As in
            :func:`label_recording`.
        coverage_min: Window coverage threshold.
    """

    dictionary: str | None = None
    marker_id: int | None = None
    circles: CircleSpec | None = None
    coverage_min: float = COVERAGE_MIN
    marker_size_m: float | None = None
    detector_config: DetectorConfig | None = None
    c3: str = "paper"
    compensation: Compensation | None = None

    def c3_record(self) -> dict:
        """How the labels are counted, for dataset metadata: ``{"method": "paper"}`` or the compensation's
        settings (``method``, ``cutoff_hz``, ``order``)."""
        if self.c3 == "paper":
            return {"method": "paper"}
        from stability_nav.estimator.labels.compensation import Compensation

        return (self.compensation or Compensation()).record()

    def __call__(
        self, recording: Recording, t_start_ns: np.ndarray, t_end_ns: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        labels = label_recording(
            recording,
            dictionary=self.dictionary,
            marker_id=self.marker_id,
            circles=self.circles,
            coverage_min=self.coverage_min,
            marker_size_m=self.marker_size_m,
            detector_config=self.detector_config,
            c3=self.c3,
            compensation=self.compensation,
        )
        return window_c3(labels, t_start_ns, t_end_ns)
