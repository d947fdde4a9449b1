"""ArUco marker detection for the C3 label: one detector built once, marker centres, PnP distance.

The C3 label (paper Sec. III-B, :mod:`stability_nav.estimator.labels.c3`) tracks the centre of one static ArUco
marker across camera frames. This module holds the OpenCV side of that:

* dictionary names and lookup (:func:`~stability_nav.marker.get_dictionary`) live in :mod:`stability_nav.marker`;
* :class:`DetectorConfig` - the few ``cv2.aruco.DetectorParameters`` that matter, plus a passthrough;
* :class:`MarkerDetector` - a ``cv2.aruco.ArucoDetector`` built once, ``detect(image) -> Detection | None``;
* :func:`marker_distance_pnp` - camera-to-marker distance (m) from the four corners by ``cv2.solvePnP``;
* :func:`render_marker_view` - a synthetic camera view of a marker at a known pose (tests, benchmarks).

Pixel coordinates are OpenCV's: ``u`` right, ``v`` down, origin at the centre of the top-left pixel.
Corners come in OpenCV's order: top-left, top-right, bottom-right, bottom-left (clockwise in the image).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field

import cv2
import numpy as np

from stability_nav.errors import ConfigError, RecordingError
from stability_nav.marker import DEFAULT_DICTIONARY, DEFAULT_MARKER_ID, dictionary_size, get_dictionary

#: Corner refinement methods by name (``DetectorParameters.cornerRefinementMethod``).
CORNER_REFINEMENT: dict[str, int] = {
    "none": cv2.aruco.CORNER_REFINE_NONE,
    "subpix": cv2.aruco.CORNER_REFINE_SUBPIX,
    "contour": cv2.aruco.CORNER_REFINE_CONTOUR,
    "apriltag": cv2.aruco.CORNER_REFINE_APRILTAG,
}


@dataclass(frozen=True)
class DetectorConfig:
    """The ``cv2.aruco.DetectorParameters`` that matter for one large marker, with OpenCV's defaults.

    Attributes:
        adaptive_thresh_win_size_min: Smallest adaptive-threshold window (px, odd, >= 3).
        adaptive_thresh_win_size_max: Largest adaptive-threshold window (px).
        adaptive_thresh_win_size_step: Window size step (px); fewer steps = faster, less robust.
        adaptive_thresh_constant: Constant subtracted from the local mean (grey levels).
        min_marker_perimeter_rate: Smallest marker perimeter as a fraction of the image's larger side.
        max_marker_perimeter_rate: Largest marker perimeter as a fraction of the image's larger side.
        corner_refinement: One of :data:`CORNER_REFINEMENT` (``"none"``, ``"subpix"``, ...).
        use_aruco3_detection: Use the faster ArUco3 detection (downscaled candidate search).
        search_margin_px: Tracking over a frame sequence (:func:`~stability_nav.estimator.labels.c3.detect_frames`):
            each frame is first searched only within this margin (px) around the marker's corners in the previous
            frame, and searched whole when the marker is not found there (or was not found in the previous frame).
            The perimeter limits are rescaled to the searched region, so a marker found there has the corners that
            a whole-frame search gives (tested on every frame of simulated trials). None: every frame whole.
            Not used with ``use_aruco3_detection`` (whose limits are relative to the whole frame).
        extra: Any other ``DetectorParameters`` attribute by its OpenCV name, e.g.
            ``{"errorCorrectionRate": 0.4}`` (passthrough, validated against OpenCV's attribute list).
    """

    adaptive_thresh_win_size_min: int = 3
    adaptive_thresh_win_size_max: int = 23
    adaptive_thresh_win_size_step: int = 10
    adaptive_thresh_constant: float = 7.0
    min_marker_perimeter_rate: float = 0.03
    max_marker_perimeter_rate: float = 4.0
    corner_refinement: str = "none"
    use_aruco3_detection: bool = False
    search_margin_px: int | None = 64
    extra: dict[str, float | int | bool] = field(default_factory=dict)

    def to_cv(self) -> cv2.aruco.DetectorParameters:
        """Build the OpenCV parameter object.

        Raises:
            ConfigError: Unknown ``corner_refinement``, an ``extra`` key OpenCV does not have, or a negative
                ``search_margin_px``.
        """
        if self.search_margin_px is not None and int(self.search_margin_px) < 0:
            raise ConfigError(
                f"DetectorConfig.search_margin_px = {self.search_margin_px!r} is negative; use a margin >= 0 px "
                "or None to search every frame whole."
            )
        if self.corner_refinement not in CORNER_REFINEMENT:
            raise ConfigError(
                f"Unknown corner refinement {self.corner_refinement!r}; use one of {', '.join(CORNER_REFINEMENT)}."
            )
        params = cv2.aruco.DetectorParameters()
        params.adaptiveThreshWinSizeMin = int(self.adaptive_thresh_win_size_min)
        params.adaptiveThreshWinSizeMax = int(self.adaptive_thresh_win_size_max)
        params.adaptiveThreshWinSizeStep = int(self.adaptive_thresh_win_size_step)
        params.adaptiveThreshConstant = float(self.adaptive_thresh_constant)
        params.minMarkerPerimeterRate = float(self.min_marker_perimeter_rate)
        params.maxMarkerPerimeterRate = float(self.max_marker_perimeter_rate)
        params.cornerRefinementMethod = CORNER_REFINEMENT[self.corner_refinement]
        params.useAruco3Detection = bool(self.use_aruco3_detection)
        for key, value in self.extra.items():
            if key.startswith("_") or not hasattr(params, key) or callable(getattr(params, key)):
                raise ConfigError(
                    f"Unknown cv2.aruco.DetectorParameters attribute {key!r}; use an OpenCV attribute name "
                    "such as 'errorCorrectionRate' or 'minDistanceToBorder'."
                )
            setattr(params, key, value)
        return params


@dataclass(frozen=True)
class Detection:
    """One detected marker in one image.

    Attributes:
        centre: (2,) float64 marker centre ``(u, v)`` in px, the mean of the four corners.
        corners: (4, 2) float32 corners in px (top-left, top-right, bottom-right, bottom-left).
        marker_id: The marker's id in its dictionary.
    """

    centre: np.ndarray
    corners: np.ndarray
    marker_id: int


def _check_image(image: np.ndarray) -> np.ndarray:
    """Return ``image`` if it is a uint8 grey (H, W) or BGR (H, W, 3) array; convert BGRA; else raise."""
    if image.dtype != np.uint8 or image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[2] not in (1, 3, 4)):
        raise RecordingError(
            f"Camera frame has dtype {str(image.dtype)!r} and shape {image.shape!r}; "
            "expected uint8 (H, W) grey "
            "or (H, W, 3) BGR (decode the frame with cv2.imdecode first)."
        )
    if image.ndim == 3 and image.shape[2] == 4:
        return cv2.cvtColor(image, cv2.COLOR_BGRA2GRAY)
    return image


class MarkerDetector:
    """Detects one marker id of one dictionary; the ``cv2.aruco.ArucoDetector`` is built once.

    Args:
        dictionary: Dictionary name, one of :data:`stability_nav.marker.ARUCO_DICTIONARIES`.
        marker_id: The id of the static reference marker.
        config: Detector parameters; OpenCV's defaults when None.

    Raises:
        ConfigError: Unknown dictionary, id outside the dictionary, or bad detector parameters.
    """

    def __init__(
        self,
        dictionary: str = DEFAULT_DICTIONARY,
        marker_id: int = DEFAULT_MARKER_ID,
        config: DetectorConfig | None = None,
    ):
        n_ids = dictionary_size(dictionary)
        if not 0 <= int(marker_id) < n_ids:
            raise ConfigError(
                f"Marker id {marker_id!r} is not in {dictionary!r} (ids 0..{n_ids - 1}); pass a valid --marker-id."
            )
        self.dictionary = dictionary
        self.marker_id = int(marker_id)
        self.config = config if config is not None else DetectorConfig()
        self._detector = self._new_cv_detector()
        self._per_thread = threading.local()  # one cv2 detector per thread: detect_all may run on several

    def _new_cv_detector(self) -> cv2.aruco.ArucoDetector:
        return cv2.aruco.ArucoDetector(get_dictionary(self.dictionary), self.config.to_cv())

    def _cv_detector(self) -> cv2.aruco.ArucoDetector:
        if threading.current_thread() is threading.main_thread():
            return self._detector
        det = getattr(self._per_thread, "detector", None)
        if det is None:
            det = self._per_thread.detector = self._new_cv_detector()
        return det

    def _region_detector(self, perimeter_scale: float) -> cv2.aruco.ArucoDetector:
        """This thread's detector for searching a region (its own, so the whole-frame one keeps its limits), its
        perimeter rates scaled by ``perimeter_scale``; the parameters are built once per thread."""
        local = self._per_thread
        if getattr(local, "region", None) is None:
            local.region = cv2.aruco.ArucoDetector(get_dictionary(self.dictionary))
            local.region_params = params = self.config.to_cv()
            local.region_rates = (params.minMarkerPerimeterRate, params.maxMarkerPerimeterRate)  # extra included
        params, (lo, hi) = local.region_params, local.region_rates
        params.minMarkerPerimeterRate, params.maxMarkerPerimeterRate = lo * perimeter_scale, hi * perimeter_scale
        local.region.setDetectorParameters(params)
        return local.region

    def detect_all(
        self, image: np.ndarray, region: tuple[int, int, int, int] | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Detect every marker of the dictionary (safe to call from several threads at once).

        Args:
            image: (H, W) grey or (H, W, 3) BGR uint8 frame.
            region: ``(u0, v0, u1, v1)`` px, search only ``image[v0:v1, u0:u1]`` (e.g. :meth:`search_region`);
                corners are still in whole-image pixels. None: the whole image.

        Returns:
            ``(corners, ids)``: (M, 4, 2) float32 corners (px) and (M,) int32 ids; M may be 0.
        """
        img = _check_image(image)
        offset = None
        if region is None:
            corners, ids, _ = self._cv_detector().detectMarkers(img)
        else:
            u0, v0, u1, v1 = (int(x) for x in region)
            crop = img[v0:v1, u0:u1]
            scale = max(img.shape[:2]) / max(1, *crop.shape[:2])
            corners, ids, _ = self._region_detector(scale).detectMarkers(crop)
            offset = np.array([u0, v0], np.float32)
        if ids is None or len(corners) == 0:
            return np.empty((0, 4, 2), np.float32), np.empty(0, np.int32)
        out = np.asarray(corners, np.float32).reshape(-1, 4, 2)
        return (out if offset is None else out + offset), np.asarray(ids, np.int32).reshape(-1)

    @property
    def tracks(self) -> bool:
        """Whether a frame sequence is searched near the previous frame's marker first (see :class:`DetectorConfig`)."""
        return self.config.search_margin_px is not None and not self.config.use_aruco3_detection

    def search_region(self, corners: np.ndarray, shape: tuple[int, ...]) -> tuple[int, int, int, int] | None:
        """The region ``(u0, v0, u1, v1)`` (px) to search first in the frame after one with these corners.

        The corners' bounding box grown by ``config.search_margin_px`` and clipped to the image ``shape``;
        None when tracking is off (``search_margin_px`` None, or ArUco3 detection).
        """
        if not self.tracks:
            return None
        margin = int(self.config.search_margin_px)
        lo = np.floor(corners.min(axis=0) - margin).astype(int)
        hi = np.ceil(corners.max(axis=0) + margin).astype(int) + 1
        h, w = shape[:2]
        u0, v0 = max(int(lo[0]), 0), max(int(lo[1]), 0)
        u1, v1 = min(int(hi[0]), w), min(int(hi[1]), h)
        return None if u1 <= u0 or v1 <= v0 else (u0, v0, u1, v1)

    def detect_tracked(
        self, image: np.ndarray, previous: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray, Detection | None]:
        """Detect this marker in the frame after one where it had the corners ``previous`` ((4, 2) px, or None).

        Searches :meth:`search_region` first and the whole frame when the marker is not found there.

        Returns:
            ``(corners, ids, detection)``: every marker found in the area searched last (as :meth:`detect_all`)
            and this detector's marker among them (None if absent).
        """
        img = _check_image(image)
        region = None if previous is None else self.search_region(previous, img.shape)
        if region is not None:
            corners, ids = self.detect_all(img, region)
            hit = self.select(corners, ids)
            if hit is not None:
                return corners, ids, hit
        corners, ids = self.detect_all(img)
        return corners, ids, self.select(corners, ids)

    def select(self, corners: np.ndarray, ids: np.ndarray) -> Detection | None:
        """Pick this detector's marker out of :meth:`detect_all`'s output.

        If the id appears more than once (a reflection, a second print), the largest one (in image area)
        is taken. Returns None when the id is absent.
        """
        hits = np.flatnonzero(ids == self.marker_id)
        if hits.size == 0:
            return None
        if hits.size > 1:
            hits = hits[[int(np.argmax([cv2.contourArea(corners[i]) for i in hits]))]]
        c = corners[hits[0]]
        return Detection(centre=c.astype(np.float64).mean(axis=0), corners=c, marker_id=self.marker_id)

    def detect(self, image: np.ndarray) -> Detection | None:
        """Detect this detector's marker in ``image`` ((H, W) grey or (H, W, 3) BGR uint8); None if absent."""
        return self.select(*self.detect_all(image))


def marker_object_points(size_m: float) -> np.ndarray:
    """(4, 3) float32 marker corners in the marker frame (m), in OpenCV's corner order, for IPPE_SQUARE.

    The marker frame has its origin at the centre, x right, y up, z out of the printed face.
    """
    h = 0.5 * float(size_m)
    return np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]], np.float32)


def marker_distance_pnp(corners: np.ndarray, K: np.ndarray, D: np.ndarray | None, size_m: float) -> float:
    """Camera-to-marker-centre distance from the four image corners (``cv2.solvePnP``, IPPE_SQUARE).

    Args:
        corners: (4, 2) corners in px, OpenCV order (top-left, top-right, bottom-right, bottom-left).
        K: (3, 3) camera matrix (px).
        D: (k,) distortion coefficients (plumb_bob order) or None for none.
        size_m: Side length of the marker's black square (m).

    Returns:
        Euclidean distance from the camera centre to the marker centre (m); NaN if solvePnP fails.

    Raises:
        ConfigError: ``size_m`` is not a positive finite number.
    """
    if not (np.isfinite(size_m) and size_m > 0):
        raise ConfigError(f"Marker size {size_m!r} m must be positive; pass the printed side length (--marker-size).")
    img = np.ascontiguousarray(np.asarray(corners, np.float64).reshape(4, 1, 2))
    dist = np.zeros(5) if D is None else np.asarray(D, np.float64).reshape(-1)
    ok, _, tvec = cv2.solvePnP(
        marker_object_points(size_m).astype(np.float64),
        img,
        np.asarray(K, np.float64),
        dist,
        flags=cv2.SOLVEPNP_IPPE_SQUARE,
    )
    return float(np.linalg.norm(tvec)) if ok else float("nan")


def pose_homography(K: np.ndarray, rvec: np.ndarray, tvec: np.ndarray) -> np.ndarray:
    """(3, 3) homography taking marker-plane points ``(x, y, 1)`` (m, z = 0) to image pixels.

    ``H = K [r1 r2 t]`` with ``r1, r2`` the first two columns of ``Rodrigues(rvec)``.
    """
    R, _ = cv2.Rodrigues(np.asarray(rvec, np.float64).reshape(3))
    return np.asarray(K, np.float64) @ np.column_stack([R[:, 0], R[:, 1], np.asarray(tvec, np.float64).reshape(3)])


def render_marker_view(
    dictionary: str,
    marker_id: int,
    K: np.ndarray,
    rvec: np.ndarray,
    tvec: np.ndarray,
    size_m: float,
    image_size: tuple[int, int] = (640, 480),
    background: int = 96,
    side_px: int = 240,
) -> np.ndarray:
    """A synthetic grey camera view (no distortion) of a marker with a white quiet zone at a known pose.

    Args:
        dictionary: Dictionary name.
        marker_id: Marker id.
        K: (3, 3) camera matrix (px).
        rvec: (3,) Rodrigues rotation marker -> camera.
        tvec: (3,) marker centre in the camera frame (m). ``rvec=(pi, 0, 0)``, ``tvec=(0, 0, d)`` puts the
            marker upright, facing the camera, ``d`` m ahead.
        size_m: Side of the black square (m).
        image_size: ``(width, height)`` of the frame (px).
        background: Grey level outside the marker's white margin.
        side_px: Resolution of the marker texture before warping (px).

    Returns:
        (height, width) uint8 image.
    """
    margin = side_px // 6
    tex = cv2.copyMakeBorder(
        cv2.aruco.generateImageMarker(get_dictionary(dictionary), int(marker_id), side_px),
        margin,
        margin,
        margin,
        margin,
        cv2.BORDER_CONSTANT,
        value=255,
    )
    s = float(size_m) / side_px  # m per texture pixel; texture pixel centres at (q + 0.5) * s from the edge
    tex_to_plane = np.array(
        [
            [s, 0.0, s * (0.5 - margin) - size_m / 2],
            [0.0, -s, size_m / 2 - s * (0.5 - margin)],
            [0.0, 0.0, 1.0],
        ]
    )
    H = pose_homography(K, rvec, tvec) @ tex_to_plane
    frame = np.full((image_size[1], image_size[0]), background, np.uint8)
    mask = cv2.warpPerspective(np.full(tex.shape, 255, np.uint8), H, image_size, flags=cv2.INTER_LINEAR)
    warped = cv2.warpPerspective(tex, H, image_size, flags=cv2.INTER_LINEAR)
    alpha = mask.astype(np.float32) / 255.0
    return np.clip(alpha * warped + (1.0 - alpha) * frame, 0, 255).astype(np.uint8)
