"""A :class:`~stability_nav.maps.TerrainMap` realised in MuJoCo: one blended surface, per-class contact.

The surface: every terrain class of the map synthesises its own heightfield over the whole arena with
:func:`~stability_nav.envs.heightfield.generate_heightfield` (ISO 8608 roughness and rocks of its
:class:`~stability_nav.terrain.TerrainSpec`), all from the *same* seed, so the classes share one random field
and differ only in amplitude and rocks. The heights are blended with the map's class indicators smoothed by
a Gaussian of ``blend_m`` (m): ``h = sum_k w_k h_k``, ``sum_k w_k = 1``. Borders thus carry no artificial step:
roughness fades from one class to the next over about ``2 * blend_m``. The start pad is level (mean height 0),
as in field trials.

Contact: the world holds one heightfield geom per class on that one surface, each with its class's friction
and solref (see :mod:`stability_nav.envs.world`). :class:`ContactSelector` lets each tyre collide only with
the geom of the class under its centre, updated between physics chunks (every ``1 / contact_hz`` s while
driving), so friction and contact softness follow the patch a wheel is on.

>>> tw = realise_map(generate_terrain_map(seed=3, size_m=20.0), seed=3)
>>> sim = RobotSim(tw.world, heightfield=tw.heightfield, start_xy_m=tw.start_xy_m, start_yaw_rad=tw.start_yaw_rad)
>>> contacts = ContactSelector(sim.model, tw.terrain_map); contacts.update(sim.data)
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import cv2
import mujoco
import numpy as np
from scipy import ndimage

from stability_nav.envs.heightfield import Heightfield, generate_heightfield
from stability_nav.envs.physics_metrics import TYRE_GEOM_PREFIX
from stability_nav.envs.world import TERRAIN_BASE_AFFINITY, CameraSpec, WorldSpec, terrain_geom_name, tyre_contype
from stability_nav.errors import ConfigError
from stability_nav.grid import world_to_cell
from stability_nav.maps import TerrainMap
from stability_nav.marker import MarkerSpec
from stability_nav.robot import RobotParams


@dataclass(frozen=True)
class GoalBoard:
    """The ArUco board behind the goal of a navigation map, facing the start (camera C3 labels of episodes and
    drives); the paper's dictionary and id (:class:`~stability_nav.marker.MarkerSpec`'s defaults).

    Attributes:
        size_m: Side of the black marker square (m).
        center_height_m: Height of the marker centre above the ground under the board (m); the whole board is
            above ground.
        behind_goal_m: Distance of the board beyond the goal along the start-goal heading (m).
    """

    size_m: float = 2.0
    center_height_m: float = 1.5
    behind_goal_m: float = 3.0

    @property
    def marker(self) -> MarkerSpec:
        """The marker on the board."""
        return MarkerSpec(size_m=self.size_m, center_height_m=self.center_height_m)


#: The board of ``RoughTerrainNav-v0`` camera episodes and of the planner's camera drives.
GOAL_BOARD = GoalBoard()


@dataclass(frozen=True, eq=False)
class TerrainWorld:
    """A terrain map made into a world.

    Attributes:
        world: The world spec (per-class contact, marker at the goal when asked for).
        heightfield: The blended surface, (nrow, ncol) samples at ``heightfield.cell_m``.
        terrain_map: The map it realises (class lookup, start, goal).
    """

    world: WorldSpec
    heightfield: Heightfield
    terrain_map: TerrainMap

    @property
    def start_xy_m(self) -> tuple[float, float]:
        return (self.terrain_map.start[0], self.terrain_map.start[1])

    @property
    def start_yaw_rad(self) -> float:
        return self.terrain_map.start[2]

    @property
    def marker_position_m(self) -> tuple[float, float, float] | None:
        """Centre of the goal board's marker in the world frame (m), or None for a world without a board."""
        if self.world.marker is None or self.world.marker_pose is None:
            return None
        x, y, z, _ = self.world.marker_pose
        return (x, y, z + self.world.marker.center_height_m)


def blended_surface(tmap: TerrainMap, seed: int | np.random.SeedSequence, cell_m: float, blend_m: float) -> Heightfield:
    """The map's surface: per-class heightfields from one seed, blended by smoothed class indicators.

    Args:
        tmap: The map (classes, extent, start).
        seed: Seed of the surface; the same seed gives the same heights.
        cell_m: Sample spacing (m), in [0.005, 0.05] (a terrain class's range).
        blend_m: Standard deviation (m) of the Gaussian that smooths the class borders (> 0).
    """
    if not blend_m > 0:
        raise ConfigError(f"blend_m must be > 0 m, got {blend_m!r}.")
    xmin, xmax, ymin, ymax = tmap.extent_m
    start = (tmap.start[0], tmap.start[1])
    ss = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
    heights, hf = None, None
    for k, spec in enumerate(tmap.terrains):
        spec_k = dataclasses.replace(spec, cell_size_m=cell_m)
        hf = generate_heightfield(
            spec_k, np.random.default_rng(ss), x_range_m=(xmin, xmax), y_range_m=(ymin, ymax), start_xy_m=start
        )
        if heights is None:
            nrow, ncol = hf.heights_m.shape
            xs, ys = xmin + np.arange(ncol) * cell_m, ymin + np.arange(nrow) * cell_m
            rows, cols, _ = world_to_cell(xs[None, :], ys[:, None], tmap.resolution_m, tmap.origin_m, tmap.shape)
            cls = tmap.classes[rows, cols]
            heights = np.zeros((nrow, ncol), np.float64)
            total = np.zeros((nrow, ncol), np.float64)
        w = ndimage.gaussian_filter((cls == k).astype(np.float64), blend_m / cell_m, mode="nearest")
        heights += w * hf.heights_m
        total += w
    h = (heights / np.maximum(total, 1e-12)).astype(np.float32)
    return Heightfield(heights_m=h, x0_m=hf.x0_m, y0_m=hf.y0_m, cell_m=hf.cell_m)


def class_texture_png(tmap: TerrainMap, px_per_cell: int = 1) -> bytes:
    """PNG of the class colours (row 0 = the map's top, largest y), stretched over the heightfield by MuJoCo."""
    rgb = (tmap.colours()[tmap.classes] * 255).astype(np.uint8)[::-1]
    if px_per_cell > 1:
        rgb = np.repeat(np.repeat(rgb, px_per_cell, 0), px_per_cell, 1)
    return cv2.imencode(".png", np.ascontiguousarray(rgb[:, :, ::-1]))[1].tobytes()


def realise_map(
    tmap: TerrainMap,
    *,
    seed: int | np.random.SeedSequence = 0,
    cell_m: float = 0.05,
    blend_m: float = 0.3,
    robot: RobotParams | None = None,
    camera: CameraSpec | None = None,
    board: GoalBoard | None = None,
    texture: bool = True,
) -> TerrainWorld:
    """Realise a terrain map as a world and its surface.

    Args:
        tmap: The map.
        seed: Seed of the surface (heights and rocks).
        cell_m: Heightfield sample spacing (m); 0.05 resolves the rocks of ``dirt_rocks``.
        blend_m: Border smoothing (m), see :func:`blended_surface`.
        robot, camera: Robot and label camera (defaults: Scout 2.0, the D455-like camera).
        board: An ArUco board behind the goal, facing the start (for camera C3 labels; e.g. :data:`GOAL_BOARD`);
            None = no board.
        texture: Paint the class colours on the heightfield for viewers.
    """
    hf = blended_surface(tmap, seed, cell_m, blend_m)
    pose = None if board is None else marker_pose(tmap, hf, board.behind_goal_m)
    xmin, xmax, ymin, ymax = tmap.extent_m
    world = WorldSpec(
        robot=robot or RobotParams(),
        terrain=tmap.terrains[0],
        marker=None if board is None else board.marker,
        camera=camera or CameraSpec(),
        field_x_m=(xmin, xmax),
        field_y_m=(ymin, ymax),
        contact_terrains=tuple(tmap.terrains),
        marker_pose=pose,
        terrain_texture_png=class_texture_png(tmap) if texture else None,
    )
    return TerrainWorld(world=world, heightfield=hf, terrain_map=tmap)


def marker_pose(tmap: TerrainMap, hf: Heightfield, behind_m: float) -> tuple[float, float, float, float]:
    """``(x, y, z_ground, yaw)`` of a board ``behind_m`` beyond the goal along the start-goal heading."""
    (sx, sy, _), (gx, gy, _) = tmap.start, tmap.goal
    yaw = float(np.arctan2(gy - sy, gx - sx))
    x, y = gx + behind_m * np.cos(yaw), gy + behind_m * np.sin(yaw)
    z = float(hf.height_at(np.array([x]), np.array([y]))[0])
    return (float(x), float(y), z, yaw)


class ContactSelector:
    """Lets each tyre collide only with the terrain geom of the class under its centre.

    Args:
        model: A model built from a :class:`TerrainWorld`'s world (per-class terrain geoms).
        tmap: The map whose classes decide; may be swapped with :meth:`set_map` (same class list).
    """

    def __init__(self, model: mujoco.MjModel, tmap: TerrainMap) -> None:
        self.model = model
        names = [n for n, *_ in RobotParams().wheel_positions_m()]
        self._tyres = np.array([model.geom(TYRE_GEOM_PREFIX + n).id for n in names])
        k = len(tmap.terrains)
        try:
            self._geoms = np.array([model.geom(terrain_geom_name(i)).id for i in range(k)])
        except KeyError as err:
            raise ConfigError(
                f"Model has no per-class terrain geoms for the map's {k} classes; build it from realise_map()."
            ) from err
        self._bits = np.array([tyre_contype(i) for i in range(len(names))])
        self.current = np.full(len(names), -1)
        self._use(tmap)

    def _use(self, tmap: TerrainMap) -> None:
        self.tmap = tmap
        h, w = tmap.shape
        self._last_cell = (float(w - 1), float(h - 1))  # (col, row) of the last cell
        self._current_key: tuple | None = None  # ``current`` as a tuple, None before the first update

    def set_map(self, tmap: TerrainMap) -> None:
        """Decide by another map with the same classes (e.g. after swapping the surface in place)."""
        if len(tmap.terrains) != len(self._geoms):
            raise ConfigError(f"Map has {len(tmap.terrains)} classes; this world has {len(self._geoms)}.")
        self._use(tmap)
        self.current[:] = -1

    def classes_under_tyres(self, data: mujoco.MjData) -> np.ndarray:
        """(4,) class index under each tyre centre (the nearest edge cell outside the map).

        The same cells as ``TerrainMap.class_at`` inside the map, without its general-purpose checks (this
        runs at ``contact_hz`` in the env's inner loop).
        """
        return np.array(self._classes(data), dtype=self.tmap.classes.dtype)

    def _classes(self, data: mujoco.MjData) -> tuple:
        """:meth:`classes_under_tyres` as a tuple, in plain float arithmetic on four points (numpy's per-call
        overhead would dominate): the same cells as flooring, then clipping into the map."""
        m = self.tmap
        (ox, oy), res, (col_max, row_max), classes = m.origin_m, m.resolution_m, self._last_cell, m.classes
        out = []
        for x, y, _ in data.geom_xpos[self._tyres].tolist():
            col = math.floor(min(max((x - ox) / res, 0.0), col_max))
            row = math.floor(min(max((y - oy) / res, 0.0), row_max))
            out.append(classes[row, col])
        return tuple(out)

    def update(self, data: mujoco.MjData) -> None:
        """Route each tyre's contact to its class's geom (writes ``model.geom_conaffinity`` when it changes)."""
        key = self._classes(data)
        if key == self._current_key:
            return
        self._current_key = key
        cls = np.array(key, dtype=self.tmap.classes.dtype)
        if (cls == self.current).all():
            return
        self.current = cls
        aff = np.full(len(self._geoms), TERRAIN_BASE_AFFINITY, dtype=np.int32)
        np.add.at(aff, cls, self._bits)
        self.model.geom_conaffinity[self._geoms] = aff


__all__ = [
    "GOAL_BOARD",
    "ContactSelector",
    "GoalBoard",
    "TerrainWorld",
    "blended_surface",
    "class_texture_png",
    "marker_pose",
    "realise_map",
]
