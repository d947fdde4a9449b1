"""Camera frame encoding shared by every simulated camera sink (memory, bag)."""

from __future__ import annotations

import cv2
import numpy as np

from stability_nav.errors import RenderError


def encode_jpeg(rgb: np.ndarray, quality: int) -> bytes:
    """JPEG bytes of an (H, W, 3) uint8 RGB frame at ``quality`` (0-100).

    ``rgb`` may be a channel-reversed view of a BGR image (what the label renderer returns): the encoder reads
    the BGR memory directly, without a copy.
    """
    ok, buf = cv2.imencode(".jpg", rgb[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise RenderError(f"JPEG encoding of a {np.shape(rgb)} frame failed.")
    return buf.tobytes()


__all__ = ["encode_jpeg"]
