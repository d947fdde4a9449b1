"""Camera C3 of a simulated episode: the labelling function the RL evaluation and the closed loop are given.

The environment and the planners never import the labeller; the application and experiments pass
:func:`episode_c3` (or their own function) to them.
"""

from __future__ import annotations


def episode_c3(rec, c3_max: float | None = None) -> float:
    """Mean real C3 of an evaluation episode's scored windows (camera frames, marker behind the goal).

    Each window ending at ``rec.window_end_ns`` gets the paper's C3 (sum of distance-scaled circle crossings of
    its frames, coverage >= 0.8), divided by ``c3_max`` (the estimator's, so it is on the predicted scale);
    NaN when the marker was never seen well enough.
    """
    import numpy as np

    from stability_nav.errors import LabelError
    from stability_nav.estimator.labels.aruco import MarkerDetector
    from stability_nav.estimator.labels.c3 import DistanceInputs, PositionTrack, label_frames, window_c3
    from stability_nav.spec import WINDOW_SPEC

    if rec is None or not rec.sink.images or len(rec.window_end_ns) == 0:
        return float("nan")
    sink = rec.sink
    recording = sink.recording(source="RoughTerrainNav evaluation episode")
    track = PositionTrack(np.asarray(sink.odom_t, np.int64), np.asarray(sink.odom_pos, np.float64), "odom")
    distance = DistanceInputs(track=track, marker_position_m=np.asarray(rec.marker_position_m, np.float64))
    try:
        labels = label_frames(
            recording.images.frames(), MarkerDetector(rec.marker.dictionary, rec.marker.marker_id), distance=distance
        )
    except LabelError:
        return float("nan")
    span_ns = int(round((WINDOW_SPEC.length - 1) / WINDOW_SPEC.rate_hz * 1e9))
    c3, _ = window_c3(labels, rec.window_end_ns - span_ns, rec.window_end_ns)
    if not np.isfinite(c3).any():
        return float("nan")
    return float(np.nanmean(c3) / (c3_max or 1.0))


__all__ = ["episode_c3"]
