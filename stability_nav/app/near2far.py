"""Near-to-far data from simulated drives: drive with the range sensor, label the path, pair, in one call.

:func:`collect_drive` composes the layers: :func:`stability_nav.envs.sensed_drive.sensed_drive` (MuJoCo, range
sensor, elevation map) with the path labeller as its ``label_fn``
(:class:`~stability_nav.estimator.path_labels.table.DriveLabeller`: the stability estimator slid along the drive,
odometry poses and velocity), then :func:`~stability_nav.estimator.near2far.samples.pair_drive` (the elevation
sensed ahead of each labelled cell). :func:`drive_path_labels` rasterises the same labels into a cost map of the
drive's speed levels on the elevation map's cells (what ``label-path --speed-levels`` would give), the observed
layer of a layered map. ``stability-nav near2far collect`` and the near-to-far experiment both use them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from stability_nav.maps import TerrainMap, generate_terrain_map


@dataclass(frozen=True)
class MapRecipe:
    """A generated terrain map (:func:`stability_nav.maps.generate_terrain_map`).

    Attributes:
        seed: Map seed (layout and surface).
        size_m: Side (m).
        resolution_m: Cell size (m), also the elevation map's.
        rough: (core, rim) classes: names or terrain files.
        smooth: (background, paving) classes.
    """

    seed: int
    size_m: float = 20.0
    resolution_m: float = 0.1
    rough: tuple[str, str] = ("dirt_rocks", "dirt")
    smooth: tuple[str, str] = ("grass", "pavement")

    def build(self) -> TerrainMap:
        return generate_terrain_map(
            self.seed, self.size_m, self.resolution_m, rough=self.rough, smooth=self.smooth, frame_id="odom"
        )


def collect_drive(tmap: TerrainMap, drive_cfg, labeller, pair_cfg=None, *, model: str = "default", world=None):
    """One drive on ``tmap`` and its training pairs: ``(samples, drive)``.

    Args:
        tmap: The map.
        drive_cfg: :class:`~stability_nav.envs.sensed_drive.SensedDriveConfig`.
        labeller: ``label_fn(recording) -> PathLabels`` (a ``DriveLabeller``, reused across drives).
        pair_cfg: :class:`~stability_nav.estimator.near2far.samples.PairConfig`.
        model: How the labeller's estimator is named (``"default"`` or its checkpoint), for the meta.
        world: A realised world of ``tmap`` to reuse.
    """
    from stability_nav.elevation import frame_of
    from stability_nav.envs.sensed_drive import sensed_drive
    from stability_nav.estimator.near2far.samples import pair_drive

    drive = sensed_drive(tmap, drive_cfg, world=world, label_fn=labeller)
    meta = {**drive.summary(), "map_size_m": tmap.size_m[0], "speeds_mps": list(drive_cfg.speeds_mps)}
    samples = pair_drive(drive.hits, drive.labels, frame_of(drive.elevation), pair_cfg, drive_meta=meta)
    samples.meta["speed_levels_mps"] = list(drive_cfg.speeds_mps)
    samples.meta["label_source"] = label_source(model, labeller)
    return samples, drive


def label_source(model: str, labeller) -> str:
    """How the labels were made (the estimator's name and its C3_max), for the samples' meta and the model card."""
    c3 = getattr(labeller, "c3_max", None)
    scale = f", C3_max {c3:.4g}" if c3 else ""
    return f"stability estimator {model!r}{scale}, slid along each drive on odometry poses and velocity"


def drive_path_labels(drive, speeds_mps: Sequence[float]):
    """The drive's path labels as a cost map of ``speeds_mps`` on its elevation map's cells (NaN undriven)."""
    from stability_nav.estimator.path_labels.rasterise import GridConfig, build_grid
    from stability_nav.planners.costmap import StabilityCostmap

    g = drive.elevation
    xmin, ymin = g.origin_m
    sx, sy = g.size_m
    cfg = GridConfig(
        resolution_m=g.resolution_m,
        speed_levels_mps=tuple(float(s) for s in speeds_mps),
        bounds_m=(xmin, ymin, xmin + sx, ymin + sy),
        frame_id=g.frame_id,
    )
    grid = build_grid([drive.labels], cfg)
    cm = StabilityCostmap.from_grid(grid, speeds_mps)
    cm.provenance.update({"source": "path_labels", "drive": drive.recording.source})
    return cm
