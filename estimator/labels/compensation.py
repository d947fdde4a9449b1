"""Steering-compensated C3: the circles are counted after the marker motion that deliberate turning explains.

The paper's C3 (:mod:`.c3`, kept exactly as Algorithm 1) counts every pixel the marker centre moves between two
frames, so a robot turning on purpose at a steady yaw rate scores as unstable: at 0.5 rad/s the marker sweeps
``0.5 / 60 * f_x`` px per frame (1.8 px at 424x240, 3.2 px at 640x480), past the first circle (2 px) once shake
adds to it. The compensated variant removes only that part before counting:

1. the body yaw rate ``gyro_z`` (200 Hz IMU, body frame) is low-passed with a zero-phase Butterworth filter
   (``scipy.signal.butter`` + ``sosfiltfilt``, order :data:`FILTER_ORDER` run forward and back) at
   :data:`DEFAULT_CUTOFF_HZ`, and integrated (trapezoid) between the two frame stamps: ``dpsi_lf`` (rad);
2. that rotation about body z is mapped into the image by the pure-rotation homography
   ``H = K R_bo^T Rz(-dpsi_lf) R_bo K^-1`` with ``K`` the camera intrinsics and ``R_bo`` the camera's mounting
   (optical frame -> ``base_link``; optical x right, y down, z forward): a static point's bearing seen at frame
   ``i-1`` is where it would be at frame ``i`` if the robot had only turned;
3. the predicted previous centre ``p' = H c_{i-1}`` replaces ``c_{i-1}``: ``CC_comp = #{k : r_k < |c_i - p'|}``,
   then distance scaling and window sums as in the paper. Centres detected without corner refinement (the
   default) lie on a 1/4 px lattice, so jumps of exactly a circle's radius (2.0 px) are common and the strict
   comparison makes them knife edges: a predicted shift of a hundredth of a pixel would flip them. The shift
   ``p' - c_{i-1}`` is therefore rounded to the centres' lattice (:func:`centre_grid_px`; continuous centres
   are left as they are): a rotation below an eighth of a pixel per frame changes no count, one of several
   pixels is removed to within an eighth.

What stays in the count: roll and pitch (not compensated at all), bounce and translation (a pure rotation
model), and the part of yaw above the cut-off. Only the low-frequency yaw is taken out, never the whole
measured rotation.

The cut-off (:data:`DEFAULT_CUTOFF_HZ` = 0.3 Hz) comes from the gyro-z spectra of straight simulated trials,
where every yaw motion is unintended (``experiments/c3_compensation/results.md``: Welch PSD, 1.0 m/s, two
30 m runs per terrain, 0.049 Hz bins). Their shake sits from about 0.5 Hz up: PSD peak / median 20 / 48 Hz on
pavement, 1.7 / 1.6 Hz on grass, 0.54 / 1.6 Hz on dirt, 0.29 / 1.4 Hz on dirt_rocks. The share of the gyro-z
variance below 0.3 Hz is 0.3 % (pavement), 4.9 % (grass), 4.6 % (dirt) and 16 % (dirt_rocks, rocks deflecting
the heading; 9.5 % below 0.2 Hz, 21 % below 0.5 Hz): heading wander, which moves the marker by about 0.2 px per
frame on dirt_rocks and far less elsewhere. The deliberate manoeuvres of the curved trials
(``stability_nav.envs.paths``) lie below it: constant arcs (0 Hz), S-curves and speed steps (one change in
several seconds) and slaloms of 8 s period (0.125 Hz; 97 % of it compensated). The filter's -6 dB point is
the cut-off (``sosfiltfilt`` squares the order-2 magnitude response).

Streams it needs: the IMU gyro and the camera intrinsics (``camera_info``, else ``trial.json``'s camera ``K``),
and the camera mounting: the ``camera_mount`` text given by the caller (CLI ``--camera-mount``), else
``trial.json``'s ``camera_mount`` record, else, for simulated trials written before that record, the
simulator's front camera (looking along ``base_link`` x, tilted by the robot's ``camera_pitch_deg``). A
recording without one of them fails with one :class:`~stability_nav.errors.LabelError` that names it and the
fix (``--c3 paper``). Lens distortion is ignored (the simulator has none; a real lens moves the prediction by
its distortion over the few pixels of a frame-to-frame jump).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stability_nav.errors import ConfigError, LabelError
from stability_nav.estimator.labels.circles import CircleSpec, circles_crossed_many
from stability_nav.io.mounting import check_rotation, parse_mounting
from stability_nav.io.trial_meta import TrialMeta
from stability_nav.recording import Recording
from stability_nav.robot import camera_optical_to_body

#: The label variants: the paper's Algorithm 1 and the steering-compensated count.
C3_METHODS: tuple[str, ...] = ("paper", "compensated")

#: Low-pass cut-off of the yaw rate that counts as deliberate steering (Hz); see the module docstring.
DEFAULT_CUTOFF_HZ = 0.3

#: Butterworth order of the low-pass (applied forward and backward by ``sosfiltfilt``).
FILTER_ORDER = 2

#: Lattice of marker centres detected without corner refinement (px): corners at whole pixels, centre = their mean.
CENTRE_GRID_PX = 0.25

#: Key of the camera mounting record in ``trial.json`` (beside ``camera``): ``{"frame": "base_link",
#: "position_m": [x, y, z], "R_body_optical": 3x3 rows}``, written by ``stability_nav.envs.trial_bags``.
CAMERA_MOUNT_KEY = "camera_mount"

#: The camera mounting of a forward-looking camera as an axis mapping (body x = optical z, body y = -optical x,
#: body z = -optical y); ``"rpy:-90,0,-90"`` (the usual ROS optical-frame joint) is the same rotation.
FORWARD_CAMERA_MOUNT = "z,-x,-y"


def check_c3_method(method: str) -> str:
    """``method`` if it is one of :data:`C3_METHODS`.

    Raises:
        ConfigError: Another name.
    """
    if method not in C3_METHODS:
        raise ConfigError(f"--c3 {method!r} is not known; use one of {', '.join(C3_METHODS)}.")
    return method


@dataclass(frozen=True)
class Compensation:
    """Settings of the steering compensation.

    Attributes:
        cutoff_hz: Low-pass cut-off of the yaw rate (Hz).
        order: Butterworth order (run forward and backward).
        camera_mount: Camera mounting text (axis mapping ``"z,-x,-y"`` or ``"rpy:R,P,Y"`` in deg, optical frame
            -> ``base_link``); None: from the recording's metadata.
    """

    cutoff_hz: float = DEFAULT_CUTOFF_HZ
    order: int = FILTER_ORDER
    camera_mount: str | None = None

    def __post_init__(self) -> None:
        if not (np.isfinite(self.cutoff_hz) and self.cutoff_hz > 0):
            raise ConfigError(f"Compensation cut-off {self.cutoff_hz!r} Hz must be a positive number.")
        if int(self.order) != self.order or self.order < 1:
            raise ConfigError(f"Compensation filter order {self.order!r} must be a positive integer.")
        if self.camera_mount is not None:
            parse_mounting(self.camera_mount)

    def record(self) -> dict:
        """Plain-type description for dataset metadata."""
        return {"method": "compensated", "cutoff_hz": float(self.cutoff_hz), "order": int(self.order)}


def recording_camera_mount(recording: Recording, camera_mount: str | None = None) -> np.ndarray:
    """The camera's mounting ``R_bo`` (3, 3), optical frame -> ``base_link``, of a recording.

    Order: ``camera_mount`` text (an explicit setting wins); ``metadata["camera_mount"]["R_body_optical"]``;
    the simulator's camera for trials that record the robot's ``camera_pitch_deg`` but no mounting.

    Raises:
        LabelError: None of them.
    """
    if camera_mount is not None:
        return parse_mounting(camera_mount)
    meta = TrialMeta.of(recording.metadata)
    record = meta.extra.get(CAMERA_MOUNT_KEY)
    if isinstance(record, dict) and "R_body_optical" in record:
        return check_rotation(np.asarray(record["R_body_optical"], np.float64))
    if meta.robot is not None and "camera_pitch_deg" in meta.robot and meta.camera is not None:
        return np.asarray(camera_optical_to_body(float(meta.robot["camera_pitch_deg"])), np.float64)
    raise LabelError(
        f"Recording {recording.source!r} does not say how its camera is mounted, which the compensated C3 needs; "
        f"pass --camera-mount (e.g. {FORWARD_CAMERA_MOUNT} for a forward-looking camera) or use --c3 paper."
    )


def recording_intrinsics(recording: Recording) -> np.ndarray:
    """(3, 3) camera matrix ``K`` (px): ``camera_info``, else the trial metadata's camera.

    Raises:
        LabelError: Neither.
    """
    if recording.camera_info is not None:
        return np.asarray(recording.camera_info.K, np.float64).reshape(3, 3)
    cam = TrialMeta.of(recording.metadata).camera
    if cam is not None:
        return np.asarray(cam.K, np.float64).reshape(3, 3)
    raise LabelError(
        f"Recording {recording.source!r} has no camera intrinsics (camera_info), which the compensated C3 "
        "needs; record or pass the camera info topic (--camera-info-topic) or use --c3 paper."
    )


def lowpass_yaw_rate(t_ns: np.ndarray, yaw_rate_radps: np.ndarray, cutoff_hz: float, order: int) -> np.ndarray:
    """Zero-phase Butterworth low-pass of a yaw-rate stream (N,) sampled at ``t_ns`` (N,) ns; (N,) rad/s.

    The sample rate is the median of the stamps' spacing. A stream shorter than the filter's padding is padded
    as far as it allows.

    Raises:
        LabelError: Fewer than 2 samples, or a cut-off at or above the Nyquist frequency.
    """
    from scipy.signal import butter, sosfiltfilt

    w = np.asarray(yaw_rate_radps, np.float64)
    if len(w) < 2:
        raise LabelError(f"The IMU has {len(w)} sample(s); the compensated C3 needs a yaw-rate stream.")
    fs = 1e9 / float(np.median(np.diff(np.asarray(t_ns, np.int64))))
    if cutoff_hz >= fs / 2:
        raise LabelError(f"Compensation cut-off {cutoff_hz} Hz is not below the IMU's Nyquist frequency {fs / 2} Hz.")
    sos = butter(order, cutoff_hz, btype="low", fs=fs, output="sos")
    default_pad = 3 * (2 * len(sos) + 1 - min((sos[:, 2] == 0).sum(), (sos[:, 5] == 0).sum()))
    return sosfiltfilt(sos, w, padlen=min(default_pad, len(w) - 1))


def yaw_increments(t_ns: np.ndarray, yaw_rate_radps: np.ndarray, frame_t_ns: np.ndarray) -> np.ndarray:
    """Rotation (rad) of a yaw-rate stream integrated between consecutive frame stamps.

    Args:
        t_ns: (M,) int64 IMU stamps (ns), increasing.
        yaw_rate_radps: (M,) yaw rate (rad/s).
        frame_t_ns: (N,) int64 frame stamps (ns).

    Returns:
        (N,) float64: element ``i`` the rotation from frame ``i-1`` to frame ``i``; NaN for frame 0 and for
        pairs not inside the IMU's time span.
    """
    t = np.asarray(t_ns, np.int64)
    q = np.asarray(frame_t_ns, np.int64)
    rel = (t - t[0]).astype(np.float64) * 1e-9
    w = np.asarray(yaw_rate_radps, np.float64)
    psi = np.concatenate([[0.0], np.cumsum(0.5 * (w[1:] + w[:-1]) * np.diff(rel))])
    at = np.interp((q - t[0]).astype(np.float64) * 1e-9, rel, psi)
    inside = (q >= t[0]) & (q <= t[-1])
    out = np.full(len(q), np.nan)
    if len(q) > 1:
        out[1:] = np.where(inside[1:] & inside[:-1], np.diff(at), np.nan)
    return out


def rotation_homographies(K: np.ndarray, R_bo: np.ndarray, dpsi_rad: np.ndarray) -> np.ndarray:
    """(N, 3, 3) pure-rotation homographies ``K R_bo^T Rz(-dpsi) R_bo K^-1`` of body yaw increments (N,) rad.

    ``H[i]`` maps a static point's pixel at frame ``i-1`` to where it appears at frame ``i`` after the body has
    turned by ``dpsi[i]`` about its z axis (counter-clockwise seen from above, positive to the left). NaN in,
    NaN out.
    """
    K = np.asarray(K, np.float64)
    R = np.asarray(R_bo, np.float64)
    d = np.asarray(dpsi_rad, np.float64)
    c, s = np.cos(d), np.sin(d)
    rz_t = np.zeros((len(d), 3, 3))
    rz_t[:, 0, 0], rz_t[:, 0, 1], rz_t[:, 1, 0], rz_t[:, 1, 1], rz_t[:, 2, 2] = c, s, -s, c, 1.0
    return K @ R.T @ rz_t @ R @ np.linalg.inv(K)


def apply_homographies(H: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """(N, 2) pixels ``uv`` (N, 2) mapped by ``H`` (N, 3, 3) (projective division); NaN rows stay NaN."""
    p = np.concatenate([np.asarray(uv, np.float64), np.ones((len(uv), 1))], axis=1)
    q = np.einsum("nij,nj->ni", H, p)
    return q[:, :2] / q[:, 2:3]


def compensated_frame_cc(
    centres: np.ndarray, detected: np.ndarray, H: np.ndarray, spec: CircleSpec | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """CC of every frame against its predecessor's centre moved by the steering homography.

    Args:
        centres: (N, 2) marker centres (px), any value where not detected.
        detected: (N,) bool.
        H: (N, 3, 3) homography of frame ``i-1`` -> ``i`` (``H[0]`` unused); NaN where the rotation is unknown.
        spec: The circles.

    Returns:
        ``(cc (N,), predicted (N, 2))``: ``cc[i]`` NaN where either frame lacks the marker or ``H[i]`` is NaN
        (and for frame 0); ``predicted[i]`` the predicted previous centre ``H[i] c_{i-1}``.
    """
    c = np.where(np.asarray(detected, bool)[:, None], np.asarray(centres, np.float64), np.nan)
    predicted = np.full_like(c, np.nan)
    cc = np.full(len(c), np.nan)
    if len(c) > 1:
        shift = apply_homographies(np.asarray(H)[1:], c[:-1]) - c[:-1]
        q = centre_grid_px(c)
        predicted[1:] = c[:-1] + (np.round(shift / q) * q if q > 0 else shift)
        cc[1:] = circles_crossed_many(predicted[1:], c[1:], spec)
    return cc, predicted


def centre_grid_px(centres: np.ndarray) -> float:
    """The lattice the detected centres lie on (px): :data:`CENTRE_GRID_PX` when every finite centre is a multiple
    of it (corners at whole pixels, no corner refinement: the mean of 4 corners), else 0 (continuous centres)."""
    c = np.asarray(centres, np.float64)
    c = c[np.isfinite(c)]
    on_grid = c.size > 0 and np.allclose(c / CENTRE_GRID_PX, np.round(c / CENTRE_GRID_PX), rtol=0, atol=1e-6)
    return CENTRE_GRID_PX if on_grid else 0.0


def steering_homographies(recording: Recording, frame_t_ns: np.ndarray, comp: Compensation) -> np.ndarray:
    """(N, 3, 3) homographies of the low-passed yaw between consecutive frames of ``recording``.

    Raises:
        LabelError: No IMU gyro, no camera intrinsics or no camera mounting (one line naming it and the fix).
    """
    imu = recording.imu
    if imu is None or imu.gyro is None or len(imu.t_ns) < 2:
        raise LabelError(
            f"Recording {recording.source!r} has no IMU gyro, which the compensated C3 needs for the yaw rate; "
            "record or pass the IMU topic (--imu-topic) or use --c3 paper."
        )
    K = recording_intrinsics(recording)
    R_bo = recording_camera_mount(recording, comp.camera_mount)
    yaw_lf = lowpass_yaw_rate(imu.t_ns, np.asarray(imu.gyro, np.float64)[:, 2], comp.cutoff_hz, comp.order)
    return rotation_homographies(K, R_bo, yaw_increments(imu.t_ns, yaw_lf, frame_t_ns))


__all__ = [
    "C3_METHODS",
    "CAMERA_MOUNT_KEY",
    "CENTRE_GRID_PX",
    "DEFAULT_CUTOFF_HZ",
    "FILTER_ORDER",
    "FORWARD_CAMERA_MOUNT",
    "Compensation",
    "apply_homographies",
    "centre_grid_px",
    "check_c3_method",
    "compensated_frame_cc",
    "lowpass_yaw_rate",
    "recording_camera_mount",
    "recording_intrinsics",
    "rotation_homographies",
    "steering_homographies",
    "yaw_increments",
]
