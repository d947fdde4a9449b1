"""The MuJoCo world (MJCF) of the simulated robot, generated from the robot, terrain, marker and camera specs.

A world is a rectangular terrain field (:attr:`WorldSpec.field_x_m` x :attr:`WorldSpec.field_y_m`), the robot
at the origin facing +x, and optionally an ArUco board (:attr:`WorldSpec.marker`; field trials have one,
free drives and navigation maps have none).

Geom groups (so the camera renders only what it must see):

=====  ======================================================  ===========
group  contents                                                rendered by
=====  ======================================================  ===========
1      robot chassis and wheels                                viewers
2      ArUco board, its post and a visual-only ground plane     label camera
3      terrain heightfield (collision)                          viewers
4      the contact copies of the heightfield, one per extra     nobody
       terrain class (:attr:`WorldSpec.contact_terrains`)
=====  ======================================================  ===========

Per-class contact (navigation maps): with :attr:`WorldSpec.contact_terrains` set, the world holds one heightfield
geom per class, all on the same heightfield asset (same surface), each with its class's friction and solref
(priority 1 over the tyres). Tyre ``i`` has contype bit ``1 << (i + 1)``; a terrain geom collides with the tyres
whose bits are in its ``conaffinity`` (plus :data:`TERRAIN_BASE_AFFINITY`, which no tyre has), which
:class:`stability_nav.envs.terrain_world.ContactSelector` sets to the tyres standing on that class while the
robot drives. Without it (field trials) there is one terrain geom and the
MJCF is unchanged.

Each wheel hangs from the chassis on its own vertical slide joint (spring-damper, preloaded so the loaded
rest position is the joint's zero) and spins on a hinge driven by a velocity servo. Wheels are ellipsoids
(rounder contact on heightfield cells than cylinders). The terrain geom has the higher contact priority,
so its friction and solref define the tyre-ground contact.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import mujoco
import numpy as np

from stability_nav.envs.heightfield import Heightfield
from stability_nav.errors import ConfigError
from stability_nav.marker import MarkerSpec
from stability_nav.robot import LABEL_CAMERA_EXPOSURE_S, RobotParams
from stability_nav.terrain import TerrainSpec

GRAVITY_MPS2 = 9.81


@dataclass(frozen=True)
class CameraSpec:
    """Front colour camera (RealSense D455-like colour stream).

    Attributes:
        width, height: Image size (px). 640x480 default; 424x240 supported.
        fx_px, fy_px: Focal lengths (px); None -> the D455 colour preset for the size.
        rate_hz: Frame rate (Hz).
        jpeg_quality: JPEG quality of the recorded frames.
        exposure_s: Exposure time (s), 0 .. 1 / ``rate_hz``; default
            :data:`~stability_nav.robot.LABEL_CAMERA_EXPOSURE_S` (16.7 ms). 0 renders each frame at one instant
            (sharp); above 0 each frame is blurred by the camera's rotation while its global shutter is open, the
            exposure ending at the frame's stamp (:func:`~stability_nav.envs.sensors.rotation_blur_px`). The
            D455's colour sensor (OV9782, global shutter) exposes for at most one frame period, 16.7 ms at 60 Hz;
            in auto-exposure the time follows the light. Rounded to whole physics steps (1/600 s by default).
    """

    width: int = 640
    height: int = 480
    fx_px: float | None = None
    fy_px: float | None = None
    rate_hz: float = 60.0
    jpeg_quality: int = 90
    exposure_s: float = LABEL_CAMERA_EXPOSURE_S

    def __post_init__(self) -> None:
        limit = 1.0 / self.rate_hz if self.rate_hz > 0 else 0.0
        if not (np.isfinite(self.exposure_s) and 0.0 <= self.exposure_s <= limit + 1e-4):
            raise ConfigError(
                f"CameraSpec.exposure_s {self.exposure_s!r} s must lie in [0, 1 / rate_hz] = [0, {limit:.4g}] s "
                "(0 = sharp frames)."
            )

    def focal_px(self) -> tuple[float, float]:
        """(fx, fy) in px; the D455 colour presets: ~382 px at 640x480, ~212 px at 424x240 (90 deg HFOV)."""
        presets = {(640, 480): 382.6, (424, 240): 212.0, (1280, 720): 640.0}
        f = presets.get((self.width, self.height), self.width / 2 / np.tan(np.radians(45)))
        return (self.fx_px or f, self.fy_px or self.fx_px or f)

    def K(self) -> np.ndarray:
        """(3, 3) intrinsic matrix, principal point at the image centre (px)."""
        fx, fy = self.focal_px()
        return np.array([[fx, 0, (self.width - 1) / 2], [0, fy, (self.height - 1) / 2], [0, 0, 1]])

    @property
    def fovy_deg(self) -> float:
        return float(np.degrees(2 * np.arctan(self.height / 2 / self.focal_px()[1])))


@dataclass(frozen=True)
class WorldSpec:
    """Everything the world is made of (the robot starts at the origin facing +x, ENU).

    Attributes:
        robot, terrain, camera: Component specs.
        marker: The ArUco board, or None for a world without one (free drives, navigation maps).
        timestep_s: Physics step (s). 1/600 s divides the 200 Hz IMU, 60 Hz camera and 10 Hz GPS periods.
        field_x_m: Terrain extent along x, (min, max) in m.
        field_y_m: Terrain extent along y, (min, max) in m.
        contact_terrains: Terrain classes of per-class contact (index k -> geom :func:`terrain_geom_name`
            ``(k)``); empty (default) = one terrain geom with ``terrain``'s contact.
        marker_pose: ``(x, y, z_ground, yaw)`` of the marker board (m, m, m, rad; the board faces ``yaw + pi``,
            toward a robot looking along ``yaw``); None = ``(marker.distance_m, 0, 0, 0)`` as in field trials.
        terrain_texture_png: PNG bytes stretched over the heightfield for viewers (e.g. the class colours of a
            map); None = plain colour.
    """

    robot: RobotParams = field(default_factory=RobotParams)
    terrain: TerrainSpec | None = None
    marker: MarkerSpec | None = None
    camera: CameraSpec = field(default_factory=CameraSpec)
    timestep_s: float = 1.0 / 600.0
    field_x_m: tuple[float, float] = (-2.0, 13.0)
    field_y_m: tuple[float, float] = (-3.0, 3.0)
    contact_terrains: tuple[TerrainSpec, ...] = ()
    marker_pose: tuple[float, float, float, float] | None = None
    terrain_texture_png: bytes | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        for name in ("field_x_m", "field_y_m"):
            lo, hi = getattr(self, name)
            if not hi > lo:
                raise ConfigError(f"WorldSpec.{name} {(lo, hi)!r} must be (min, max) with max > min, in m.")

    def field_ranges(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """Terrain (x_range, y_range) in m."""
        return self.field_x_m, self.field_y_m


def _v(a) -> str:
    return " ".join(f"{float(x):.6g}" for x in np.atleast_1d(a))


def _wheel_xml(robot: RobotParams, name: str, x: float, y: float, z: float, contype: int = 1) -> str:
    k = robot.suspension_stiffness_n_per_m
    sprung = robot.body_mass_kg / 4
    preload = -sprung * GRAVITY_MPS2 / k
    r, hw = robot.wheel_radius_m, robot.wheel_width_m / 2
    i_spin = 0.5 * robot.wheel_mass_kg * r**2
    i_other = robot.wheel_mass_kg * (3 * r**2 + (2 * hw) ** 2) / 12
    travel = robot.suspension_travel_m
    return f"""
      <body name="carrier_{name}" pos="{_v((x, y, z))}">
        <joint name="susp_{name}" type="slide" axis="0 0 1" stiffness="{k:.6g}" springref="{preload:.6g}"
               damping="{robot.suspension_damping_ns_per_m:.6g}" range="{_v((-travel, travel))}" limited="true"/>
        <inertial pos="0 0 0" mass="{robot.carrier_mass_kg:.6g}" diaginertia="0.002 0.002 0.002"/>
        <body name="wheel_{name}">
          <joint name="spin_{name}" type="hinge" axis="0 1 0" damping="0.05"/>
          <inertial pos="0 0 0" mass="{robot.wheel_mass_kg:.6g}" diaginertia="{_v((i_other, i_spin, i_other))}"/>
          <geom name="tyre_{name}" type="ellipsoid" size="{_v((r, hw, r))}" group="1" rgba=".1 .1 .1 1"
                friction="{robot.wheel_friction:.6g} 0.01 0.001" condim="3" contype="{contype}" conaffinity="0"/>
        </body>
      </body>"""


def _robot_xml(robot: RobotParams, camera: CameraSpec, z0: float, per_class: bool = False) -> str:
    bx, by, bz = robot.body_size_m
    p = np.radians(robot.camera_pitch_deg)
    cam_axes = (0, -1, 0, -np.sin(p), 0, np.cos(p))
    wheels = "".join(
        _wheel_xml(robot, *w, contype=tyre_contype(i) if per_class else 1)
        for i, w in enumerate(robot.wheel_positions_m())
    )
    return f"""
    <body name="base_link" pos="0 0 {z0:.6g}">
      <freejoint name="root"/>
      <geom name="chassis" type="box" size="{_v((bx / 2, by / 2, bz / 2))}" mass="{robot.body_mass_kg:.6g}"
            group="1" rgba=".85 .55 .1 1" contype="0" conaffinity="0"/>
      <site name="imu" pos="{_v(robot.imu_pos_m)}" size="0.01"/>
      <camera name="front_color" pos="{_v(robot.camera_pos_m)}" xyaxes="{_v(cam_axes)}" fovy="{camera.fovy_deg:.6g}"/>
      {wheels}
    </body>"""


def _marker_assets_xml(marker: MarkerSpec | None) -> str:
    if marker is None:
        return ""
    return """<texture name="aruco" type="2d" file="aruco.png"/>
    <material name="aruco" texture="aruco" specular="0" shininess="0"/>"""


def terrain_geom_name(k: int) -> str:
    """Name of the heightfield geom of contact class ``k`` (``"terrain"`` for class 0 and single-class worlds)."""
    return "terrain" if k == 0 else f"terrain_{k}"


#: Conaffinity bit every per-class terrain geom keeps and no tyre has: MuJoCo leaves geoms with contype and
#: conaffinity both 0 out of the static collision tree at compile time, so a geom that started with no tyres
#: would never collide even after its conaffinity was set at run time.
TERRAIN_BASE_AFFINITY = 1 << 5


def tyre_contype(i: int) -> int:
    """Contact-type bit of tyre ``i`` (order of :meth:`RobotParams.wheel_positions_m`) in per-class worlds."""
    return 1 << (i + 1)


def _marker_xml(marker: MarkerSpec | None, pose: tuple[float, float, float, float] | None) -> str:
    if marker is None:
        return ""
    b = marker.board_m / 2
    x, y, z0, yaw = (marker.distance_m, 0.0, 0.0, 0.0) if pose is None else pose
    zc = z0 + marker.center_height_m
    quat = "" if yaw == 0.0 else f' quat="{_v((np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)))}"'
    pos = f"{x:.6g} 0 {zc:.6g}" if pose is None else _v((x, y, zc))
    return f"""
    <body name="marker_board" pos="{pos}"{quat}>
      <geom name="marker" type="box" size="0.01 {b:.6g} {b:.6g}" material="aruco" group="2"
            contype="0" conaffinity="0"/>
      <geom name="post" type="box" size="0.03 0.03 {zc / 2:.6g}" pos="0.05 0 {-zc / 2:.6g}" rgba=".4 .4 .4 1"
            group="2" contype="0" conaffinity="0"/>
    </body>"""


def _actuators_xml(robot: RobotParams) -> str:
    tau = robot.wheel_torque_limit_nm
    return "".join(
        f'<velocity name="drive_{n}" joint="spin_{n}" kv="{robot.wheel_kv_nms_per_rad:.6g}" '
        f'forcerange="{_v((-tau, tau))}"/>'
        for n, *_ in robot.wheel_positions_m()
    )


def _terrain_texture_xml(world: WorldSpec) -> str:
    if world.terrain_texture_png is None:
        return ""
    return """<texture name="terrain_classes" type="2d" file="terrain_classes.png"/>
    <material name="terrain_classes" texture="terrain_classes" specular="0" shininess="0"/>"""


def _terrain_geoms_xml(world: WorldSpec, pos: tuple[float, float, float]) -> str:
    """The terrain heightfield geom(s): one for a single-class world, one per class of ``contact_terrains``."""
    if not world.contact_terrains:
        t = world.terrain
        return f"""<geom name="terrain" type="hfield" hfield="terrain" pos="{_v(pos)}" group="3" priority="1"
          friction="{t.friction:.6g} 0.01 0.001" solref="{t.solref_timeconst_s:.6g} {t.solref_dampratio:.6g}"
          condim="3" contype="0" conaffinity="1" rgba=".5 .45 .35 1"/>"""
    look = 'material="terrain_classes"' if world.terrain_texture_png is not None else 'rgba=".5 .45 .35 1"'
    all_tyres = sum(tyre_contype(i) for i in range(len(world.robot.wheel_positions_m())))
    base = TERRAIN_BASE_AFFINITY
    geoms = []
    for k, t in enumerate(world.contact_terrains):
        shown = f'group="3" {look}' if k == 0 else 'group="4" rgba="0 0 0 0"'
        geoms.append(
            f"""<geom name="{terrain_geom_name(k)}" type="hfield" hfield="terrain" pos="{_v(pos)}" priority="1"
          friction="{t.friction:.6g} 0.01 0.001" solref="{t.solref_timeconst_s:.6g} {t.solref_dampratio:.6g}"
          condim="3" contype="0" conaffinity="{base | (all_tyres if k == 0 else 0)}" {shown}/>"""
        )
    return "\n    ".join(geoms)


def build_world_xml(world: WorldSpec, hf: Heightfield) -> str:
    """MJCF text of the world; the heightfield samples are set after compilation (see :func:`build_model`)."""
    if world.terrain is None:
        raise ConfigError("WorldSpec.terrain is not set; pass a TerrainSpec (see stability_nav.terrain).")
    robot, cam = world.robot, world.camera
    nrow, ncol = hf.heights_m.shape
    lx, ly = hf.size_m
    cx, cy = hf.center_m
    hmin, hmax = float(hf.heights_m.min()), float(hf.heights_m.max())
    elev = max(hmax - hmin, 1e-4)
    z0 = robot.wheel_radius_m + robot.axle_below_base_m + 0.01
    return f"""
<mujoco model="stability_nav_trial">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{world.timestep_s!r}" integrator="implicitfast"/>
  <visual>
    <global offwidth="{max(cam.width, 640)}" offheight="{max(cam.height, 480)}"/>
    <quality shadowsize="0" offsamples="0"/>
    <headlight ambient=".6 .6 .6" diffuse=".4 .4 .4" specular="0 0 0"/>
    <rgba haze=".7 .8 .9 1"/>
  </visual>
  <asset>
    <hfield name="terrain" nrow="{nrow}" ncol="{ncol}" size="{_v((lx / 2, ly / 2, elev, 0.5))}"/>
    {_marker_assets_xml(world.marker)}{_terrain_texture_xml(world)}
    <texture name="sky" type="skybox" builtin="gradient" rgb1=".75 .85 .95" rgb2=".35 .5 .7" width="64" height="64"/>
    <texture name="ground" type="2d" builtin="checker" rgb1=".45 .4 .3" rgb2=".4 .36 .28" width="64" height="64"/>
    <material name="ground" texture="ground" texrepeat="40 40"/>
  </asset>
  <worldbody>
    {_terrain_geoms_xml(world, (cx, cy, hmin))}
    <geom name="ground_visual" type="plane" size="60 60 0.1" pos="0 0 -0.02" material="ground" group="2"
          contype="0" conaffinity="0"/>
    {_marker_xml(world.marker, world.marker_pose)}
    {_robot_xml(robot, cam, z0, per_class=bool(world.contact_terrains))}
  </worldbody>
  <actuator>
    {_actuators_xml(robot)}
  </actuator>
  <sensor>
    <gyro name="imu_gyro" site="imu"/>
    <accelerometer name="imu_accel" site="imu"/>
    <framequat name="imu_quat" objtype="site" objname="imu"/>
  </sensor>
</mujoco>
"""


def build_model(world: WorldSpec, hf: Heightfield) -> mujoco.MjModel:
    """Compile the world and upload the heightfield samples (normalised to [0, 1])."""
    assets = {}
    if world.marker is not None:
        # MuJoCo maps a 2-D texture onto the box's -x face mirrored left-right: pre-flip so cv2.aruco reads it.
        assets["aruco.png"] = cv2.imencode(".png", world.marker.board_image()[:, ::-1])[1].tobytes()
    if world.terrain_texture_png is not None:
        assets["terrain_classes.png"] = world.terrain_texture_png
    model = mujoco.MjModel.from_xml_string(build_world_xml(world, hf), assets=assets)
    _upload_samples(model, hf)
    return model


def _upload_samples(model: mujoco.MjModel, hf: Heightfield) -> None:
    h = hf.heights_m.astype(np.float64)
    span = max(float(h.max() - h.min()), 1e-4)
    model.hfield_data[:] = ((h - h.min()) / span).ravel().astype(np.float32)


def replace_heightfield(model: mujoco.MjModel, old: Heightfield, new: Heightfield) -> None:
    """Swap the terrain of a compiled model in place for ``new`` on the same grid as ``old``.

    The result equals :func:`build_model` on ``new`` (elevation and base height rounded as the MJCF text
    rounds them). A renderer needs ``mujoco.mjr_uploadHField`` afterwards.

    Raises:
        ConfigError: ``new`` has another shape, origin or cell size than ``old``.
    """
    grid = (new.x0_m, new.y0_m, new.cell_m)
    if new.heights_m.shape != old.heights_m.shape or not np.allclose(grid, (old.x0_m, old.y0_m, old.cell_m)):
        raise ConfigError(
            f"Heightfield of shape {new.heights_m.shape} at ({new.x0_m}, {new.y0_m}) m does not match the "
            f"model's {old.heights_m.shape} at ({old.x0_m}, {old.y0_m}) m; build a new model for it."
        )
    hmin, hmax = float(new.heights_m.min()), float(new.heights_m.max())
    model.hfield_size[0, 2] = float(_v(max(hmax - hmin, 1e-4)))
    for k in range(max(1, _n_terrain_geoms(model))):
        model.geom_pos[model.geom(terrain_geom_name(k)).id, 2] = float(_v(hmin))
    _upload_samples(model, new)


def _n_terrain_geoms(model: mujoco.MjModel) -> int:
    """Number of per-class terrain geoms (``terrain``, ``terrain_1``, ...) in a compiled model."""
    k = 1
    while mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, terrain_geom_name(k)) >= 0:
        k += 1
    return k
