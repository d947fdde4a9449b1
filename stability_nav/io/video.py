"""Videos (``.mp4``, ``.avi``, ``.mkv``, ``.mov``) as a lazy :class:`~stability_nav.recording.ImageSource`.

Frame times come from the container (``cv2.CAP_PROP_POS_MSEC`` after each grab), so variable-frame-rate
videos keep their real timing. They count from the video's start: ``start_ns`` (the absolute time of the
first frame, default 0) is added to put them on the clock of another source (a bag or CSV log).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import cv2
import numpy as np

from stability_nav.errors import RecordingError
from stability_nav.io.validate import check_stamps
from stability_nav.recording import Recording

#: File suffixes read as video.
VIDEO_SUFFIXES: tuple[str, ...] = (".mp4", ".avi", ".mkv", ".mov")


@contextmanager
def _capture(path: Path) -> Iterator[cv2.VideoCapture]:
    cap = cv2.VideoCapture(str(path))
    try:
        if not cap.isOpened():
            raise RecordingError(
                f"{str(path)!r} cannot be opened as a video (corrupt, or a codec OpenCV's FFmpeg lacks); "
                "re-encode it, e.g. ffmpeg -i in.mov -c:v libx264 out.mp4"
            )
        yield cap
    finally:
        cap.release()


class VideoImageSource:
    """Lazily decoded frames of a video file.

    Args:
        path: Video file.
        start_ns: Absolute time (ns) of the first frame; added to every container time.
    """

    def __init__(self, path: str | Path, start_ns: int = 0) -> None:
        self._path = Path(path)
        self._start_ns = int(start_ns)
        self._stamps: np.ndarray | None = None

    def __repr__(self) -> str:
        return f"VideoImageSource({str(self._path)!r}, start_ns={self._start_ns})"

    def __len__(self) -> int:
        return len(self.stamps())

    def _t_ns(self, cap: cv2.VideoCapture) -> int:
        return self._start_ns + int(round(cap.get(cv2.CAP_PROP_POS_MSEC) * 1e6))

    def stamps(self) -> np.ndarray:
        """(N,) int64 frame times (ns), from one pass of ``grab()`` (cached).

        ``grab()`` skips the colour conversion and copy of ``read()``, but FFmpeg still decodes each frame
        internally: the container gives no cheaper per-frame time. :func:`read_video` does not call this.

        Raises:
            RecordingError: The video cannot be opened, has no frames, or its times do not increase.
        """
        if self._stamps is None:
            with _capture(self._path) as cap:
                t = []
                while cap.grab():
                    t.append(self._t_ns(cap))
            t_ns = np.array(t, dtype=np.int64)
            check_stamps("video", t_ns, source=str(self._path), hint="re-encode the video with ffmpeg")
            self._stamps = t_ns
        return self._stamps

    def frames(self) -> Iterator[tuple[int, np.ndarray]]:
        """Yield ``(t_ns, image)`` with image (H, W, 3) uint8 BGR, one decoded frame at a time."""
        with _capture(self._path) as cap:
            while True:
                ok, frame = cap.read()
                if not ok:
                    return
                yield self._t_ns(cap), frame


def read_video(path: str | Path, *, start_ns: int = 0) -> Recording:
    """A :class:`Recording` holding only the video's frames, checked to open and to decode a first frame.

    Frame times are read (and checked to increase) lazily, on the first ``stamps()`` or ``len()``.

    Raises:
        RecordingError: The video cannot be opened or has no decodable frame.
    """
    path = Path(path)
    with _capture(path) as cap:
        if not cap.grab():
            raise RecordingError(f"{str(path)!r} has no decodable video frame; re-encode it with ffmpeg")
    return Recording(source=str(path), images=VideoImageSource(path, start_ns=start_ns))
