"""Camera C3 of a simulated episode: the labelling function the RL evaluation and the closed loop are given.

The environment and the planners never import the labeller; the application and experiments pass
:func:`episode_c3` (or their own function) to them.
"""

from __future__ import annotations

from collections.abc import Sequence

#: The variant the shipped estimator is trained on, and so what its predictions are compared with.
DEFAULT_EPISODE_C3 = "compensated"


def episode_c3_by_method(
    rec, c3_max: float | None = None, methods: Sequence[str] = ("paper", "compensated")
) -> dict[str, float]:
    """Mean real C3 of an evaluation episode's scored windows, once per label variant, from one detection pass.

    Each window ending at ``rec.window_end_ns`` gets its C3 (sum of distance-scaled circle crossings of its
    frames, coverage >= 0.8): the paper's count (``"paper"``) and the steering-compensated one
    (``"compensated"``, :mod:`~stability_nav.estimator.labels.compensation`, which needs the episode's IMU, the
    camera intrinsics and ``rec.camera_mount``). The mean over the windows is divided by ``c3_max`` (the
    estimator's, so it is on the predicted scale); NaN when the marker was never seen well enough.

    Raises:
        ConfigError: An unknown method.
        LabelError: ``"compensated"`` for an episode without the camera mounting.
    """
    import numpy as np

    from stability_nav.errors import LabelError
    from stability_nav.estimator.labels.aruco import MarkerDetector
    from stability_nav.estimator.labels.c3 import (
        DistanceInputs,
        PositionTrack,
        detect_frames,
        labels_from_detections,
        window_c3,
    )
    from stability_nav.estimator.labels.compensation import (
        CAMERA_MOUNT_KEY,
        Compensation,
        check_c3_method,
        steering_homographies,
    )
    from stability_nav.io.trial_meta import TrialMeta
    from stability_nav.spec import WINDOW_SPEC

    for m in methods:
        check_c3_method(m)
    nan = {m: float("nan") for m in methods}
    if rec is None or not rec.sink.images or len(rec.window_end_ns) == 0:
        return nan
    sink = rec.sink
    extra = {CAMERA_MOUNT_KEY: rec.camera_mount} if getattr(rec, "camera_mount", None) is not None else {}
    recording = sink.recording(source="RoughTerrainNav evaluation episode", metadata=TrialMeta(extra=extra))
    steering = None
    if "compensated" in methods:  # the streams are checked before the frames are detected
        stamps = np.asarray(recording.images.stamps(), np.int64)
        steering_homographies(recording, stamps[:2], Compensation())
    track = PositionTrack(np.asarray(sink.odom_t, np.int64), np.asarray(sink.odom_pos, np.float64), "odom")
    distance = DistanceInputs(track=track, marker_position_m=np.asarray(rec.marker_position_m, np.float64))
    detector = MarkerDetector(rec.marker.dictionary, rec.marker.marker_id)
    try:
        det = detect_frames(recording.images.frames(), detector)
    except LabelError:  # the board never seen
        return nan
    if "compensated" in methods:
        steering = steering_homographies(recording, np.asarray(det.t_ns, np.int64), Compensation())
    span_ns = int(round((WINDOW_SPEC.length - 1) / WINDOW_SPEC.rate_hz * 1e9))
    out = {}
    for m in methods:
        try:
            labels = labels_from_detections(
                det, detector, distance=distance, steering=steering if m == "compensated" else None
            )
        except LabelError:
            return nan
        c3, _ = window_c3(labels, rec.window_end_ns - span_ns, rec.window_end_ns)
        out[m] = float(np.nanmean(c3) / (c3_max or 1.0)) if np.isfinite(c3).any() else float("nan")
    return out


def episode_c3(rec, c3_max: float | None = None, c3: str = DEFAULT_EPISODE_C3) -> float:
    """Mean real C3 of an evaluation episode's scored windows (camera frames, marker behind the goal), counted
    as ``c3`` says (``"compensated"``, the shipped estimator's label, or ``"paper"``), divided by ``c3_max``;
    NaN when the marker was never seen well enough. See :func:`episode_c3_by_method`."""
    return episode_c3_by_method(rec, c3_max, (c3,))[c3]


__all__ = ["DEFAULT_EPISODE_C3", "episode_c3", "episode_c3_by_method"]
