"""Robot parameters: one dataclass, the single source for the MuJoCo model and for velocity limits.

Defaults are an AgileX Scout 2.0 (../shared/reference/scout2.md: AgileX's scout_v2.xacro and SDK limits).
The frame convention is ROS REP-103: ``base_link`` x forward, y left, z up.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields

#: Exposure of the label camera (s): one frame period at 60 Hz, rounded to 0.1 ms. The D455's colour sensor
#: (OV9782, global shutter) exposes for up to 1 / fps in auto-exposure (Luxonis' OV9782 page); the paper does
#: not give its exposure. The longest one is the default because it is the one whose Table I lies closest to
#: the paper's (experiments/paper_reproduction/results.md, "The world").
LABEL_CAMERA_EXPOSURE_S: float = 0.0167


@dataclass(frozen=True)
class RobotParams:
    """Geometry, mass, suspension, drive and sensor mounting of a four-wheel skid-steer robot.

    Attributes:
        name: Model name.
        wheelbase_m: Front-to-rear axle distance (m). Scout 2.0: 0.498.
        track_m: Left-to-right wheel centre distance (m). Scout 2.0: 0.583.
        wheel_radius_m: Wheel radius (m). Scout 2.0: 0.165.
        wheel_width_m: Wheel width (m). Scout 2.0: 0.117.
        axle_below_base_m: Axle height below ``base_link`` (m). Scout 2.0: 0.070.
        body_size_m: Main chassis box (length, width, height) in m. Scout 2.0: 0.925 x 0.38 x 0.21.
        body_mass_kg: Chassis mass (kg); the vendor sheet says 45-50 kg with wheels.
        wheel_mass_kg: Mass of one wheel with its hub (kg); URDFs give 3-8 kg.
        carrier_mass_kg: Unsprung mass of one suspension carrier (kg).
        suspension_stiffness_n_per_m: Per-wheel spring rate (N/m). 3000 N/m with a quarter load of
            about 12 kg gives a ~2.5 Hz wheel-hop / body mode and ~4 cm static sag.
        suspension_damping_ns_per_m: Per-wheel damper (N s/m), damping ratio ~0.4.
        suspension_travel_m: Suspension travel each way from the loaded rest position (m).
        wheel_kv_nms_per_rad: Velocity-servo gain of each wheel (N m per rad/s).
        wheel_torque_limit_nm: Torque limit at each wheel (N m); 200 W motor with a 1:32 gearbox.
        wheel_friction: Friction of the tyre geom (the terrain's friction overrides it by priority).
        max_linear_speed_mps: Command clamp on forward speed (m/s). Scout 2.0 SDK: 1.5.
        max_angular_speed_radps: Command clamp on yaw rate (rad/s). Scout 2.0 SDK: 0.5235.
        max_linear_accel_mps2: Slew limit of the forward-speed command (m/s^2), as a motor driver's ramp; a
            step command would jolt the body at the ~8 m/s^2 traction limit.
        track_multiplier: Effective-track factor for skid-steer yaw commands (AgileX Gazebo: 1.875).
        imu_pos_m: IMU site position in ``base_link`` (m).
        camera_pos_m: Colour camera position in ``base_link`` (m), front-mounted.
        camera_pitch_deg: Camera pitch, positive up (deg).
    """

    name: str = "scout2"
    wheelbase_m: float = 0.498
    track_m: float = 0.583
    wheel_radius_m: float = 0.165
    wheel_width_m: float = 0.117
    axle_below_base_m: float = 0.070
    body_size_m: tuple[float, float, float] = (0.925, 0.38, 0.21)
    body_mass_kg: float = 45.0
    wheel_mass_kg: float = 3.0
    carrier_mass_kg: float = 1.0
    suspension_stiffness_n_per_m: float = 3000.0
    suspension_damping_ns_per_m: float = 150.0
    suspension_travel_m: float = 0.05
    wheel_kv_nms_per_rad: float = 80.0
    wheel_torque_limit_nm: float = 40.0
    wheel_friction: float = 0.8
    max_linear_speed_mps: float = 1.5
    max_angular_speed_radps: float = 0.5235
    max_linear_accel_mps2: float = 1.0
    track_multiplier: float = 1.875
    imu_pos_m: tuple[float, float, float] = (0.0, 0.0, 0.06)
    camera_pos_m: tuple[float, float, float] = (0.42, 0.0, 0.20)
    camera_pitch_deg: float = 0.0
    extra: dict = field(default_factory=dict)

    @property
    def total_mass_kg(self) -> float:
        """Chassis + four carriers + four wheels (kg)."""
        return self.body_mass_kg + 4 * (self.wheel_mass_kg + self.carrier_mass_kg)

    def wheel_positions_m(self) -> list[tuple[str, float, float, float]]:
        """``(name, x, y, z)`` of the four wheel centres in ``base_link`` at rest (m): fl, fr, rl, rr."""
        x, y, z = self.wheelbase_m / 2, self.track_m / 2, -self.axle_below_base_m
        return [("fl", x, y, z), ("fr", x, -y, z), ("rl", -x, y, z), ("rr", -x, -y, z)]

    def camera_optical_to_body(self) -> list[list[float]]:
        """Rotation optical frame -> ``base_link`` of the front camera (rows of a 3x3 matrix).

        The optical frame is the pinhole's (x image right, y image down, z viewing direction); the camera looks
        along ``base_link`` x pitched up by :attr:`camera_pitch_deg`: columns ``x = -y_body``,
        ``y = (sin p, 0, -cos p)``, ``z = (cos p, 0, sin p)``, as the MuJoCo camera of
        ``stability_nav.envs.world`` is built.
        """
        return camera_optical_to_body(self.camera_pitch_deg)

    def camera_mount_record(self) -> dict:
        """The front camera's mounting as recordings keep it (``trial.json``'s ``camera_mount``): parent frame,
        position (m) and ``R_body_optical`` (rows of :meth:`camera_optical_to_body`)."""
        return {
            "frame": "base_link",
            "position_m": [float(x) for x in self.camera_pos_m],
            "R_body_optical": self.camera_optical_to_body(),
        }

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> RobotParams:
        names = {f.name for f in fields(cls)}
        kw = {k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items() if k in names}
        return cls(**kw)


def camera_optical_to_body(pitch_deg: float) -> list[list[float]]:
    """Rows of the rotation optical frame -> ``base_link`` of a front camera pitched up by ``pitch_deg``
    (see :meth:`RobotParams.camera_optical_to_body`)."""
    p = math.radians(float(pitch_deg))
    s, c = math.sin(p), math.cos(p)
    return [[0.0, s, c], [-1.0, 0.0, 0.0], [0.0, -c, s]]


SCOUT2 = RobotParams()
