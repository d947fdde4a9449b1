"""Near-to-far data from simulated drives: drive with the range sensor, label the path, pair, in one call.

:func:`collect_drive` composes the layers: :func:`stability_nav.envs.sensed_drive.sensed_drive` (MuJoCo, range
sensor, elevation map) with the path labeller as its ``label_fn``
(:class:`~stability_nav.estimator.path_labels.table.DriveLabeller`: the stability estimator slid along the drive,
odometry poses and velocity), then :func:`~stability_nav.estimator.near2far.samples.pair_drive` (the elevation
sensed ahead of each labelled cell). :func:`drive_path_labels` rasterises the same labels into a cost map of the
drive's speed levels on the elevation map's cells (what ``label-path --speed-levels`` would give), the observed
layer of a layered map (:func:`path_labels_costmap` for several drives). ``stability-nav near2far collect`` and
the near-to-far experiments use them.

The closed loop on one map: :class:`MapKnowledge` gathers what the drives on a map gave (each drive's elevation
map, its training pairs and its path labels; e.g. closed-loop drives with the range sensor,
``stability_nav.planners.closed_loop.drive_plan(sensor=..., label_fn=DriveLabeller(...))``) and
:func:`learned_costmap` turns it into the cost map of the next traverse: the near-to-far model (fine-tuned on the
map's pairs, or as trained) over all the elevation sensed so far, with the path labels of the ground driven so far
layered on top.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from stability_nav.errors import CostmapError
from stability_nav.maps import TerrainMap, generate_terrain_map

if TYPE_CHECKING:
    from stability_nav.planners.costmap import StabilityCostmap

#: Class mixes of generated maps: ((rough core, rough rim), (smooth background, paving)), all four built-in classes
#: in each; the near-to-far experiments cycle through them by map.
CLASS_MIXES: tuple[tuple[tuple[str, str], tuple[str, str]], ...] = (
    (("dirt_rocks", "dirt"), ("grass", "pavement")),
    (("dirt_rocks", "grass"), ("pavement", "dirt")),
    (("dirt", "dirt_rocks"), ("grass", "pavement")),
    (("dirt_rocks", "pavement"), ("dirt", "grass")),
)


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
    cm = path_labels_costmap([drive.labels], drive.elevation, speeds_mps)
    cm.provenance["drive"] = drive.recording.source
    return cm


def path_labels_costmap(labels: Sequence, grid, speeds_mps: Sequence[float], pair_cfg=None):
    """The path labels of one or more drives in one frame as a cost map of ``speeds_mps`` on ``grid``'s cells.

    Args:
        labels: The drives' :class:`~stability_nav.estimator.path_labels.table.PathLabels`.
        grid: A grid of the frame (its cell size, origin and extent), e.g. the map's elevation map.
        speeds_mps: Ascending speed levels (m/s); each window joins the nearest.
        pair_cfg: A :class:`~stability_nav.estimator.near2far.samples.PairConfig`: only the windows its rules keep
            for their own sake (:func:`~stability_nav.estimator.near2far.samples.straight_windows`: no turns, no
            crawling), so the cells hold the instability of driving over them; None: every window.

    Returns:
        The cost map (NaN where no kept window's footprint passed).
    """
    import numpy as np

    from stability_nav.estimator.near2far.samples import straight_windows
    from stability_nav.estimator.path_labels.rasterise import GridConfig, build_grid
    from stability_nav.planners.costmap import StabilityCostmap

    xmin, ymin = grid.origin_m
    sx, sy = grid.size_m
    cfg = GridConfig(
        resolution_m=grid.resolution_m,
        speed_levels_mps=tuple(float(s) for s in speeds_mps),
        bounds_m=(xmin, ymin, xmin + sx, ymin + sy),
        frame_id=grid.frame_id,
    )
    kept = [lab if pair_cfg is None else straight_windows(lab, pair_cfg) for lab in labels]
    kept = [k for k in kept if len(k)]
    if kept:
        cm = StabilityCostmap.from_grid(build_grid(kept, cfg), speeds_mps)
    else:  # nothing driven (or nothing straight): every cell unknown
        nan = np.full((len(speeds_mps), *grid.shape), np.nan, np.float32)
        cm = StabilityCostmap.from_array(nan, speeds_mps, grid.resolution_m, grid.origin_m, grid.frame_id)
    cm.provenance.update({"source": "path_labels", "drives": len(labels), "windows": int(sum(len(k) for k in kept))})
    return cm


@dataclass(eq=False)
class MapKnowledge:
    """What the drives on one map have given, in the map's frame.

    Attributes:
        elevation: Each drive's elevation map (``elevation``, ``elevation_count``), all over the same extent.
        samples: Each drive's training pairs (:class:`~stability_nav.estimator.near2far.samples.Near2FarSamples`).
        labels: Each drive's path labels.
    """

    elevation: list = field(default_factory=list)
    samples: list = field(default_factory=list)
    labels: list = field(default_factory=list)

    def add(self, hits, elevation, labels, pair_cfg=None, drive_meta: dict | None = None):
        """Take in one drive: its range scans, elevation map and path labels (e.g. of a ``DriveResult``); returns
        its training pairs (:func:`~stability_nav.estimator.near2far.samples.pair_drive`)."""
        from stability_nav.elevation import frame_of
        from stability_nav.estimator.near2far.samples import pair_drive

        pairs = pair_drive(hits, labels, frame_of(elevation), pair_cfg, drive_meta=drive_meta)
        self.elevation.append(elevation)
        self.samples.append(pairs)
        self.labels.append(labels)
        return pairs

    def __len__(self) -> int:
        """Drives taken in."""
        return len(self.labels)

    def pairs(self):
        """Every drive's training pairs in one set."""
        from stability_nav.estimator.near2far.samples import concat_samples

        return concat_samples(self.samples)


def learned_costmap(
    model, known: MapKnowledge, *, fine_tune=None, replay=None, layer: bool = False, pair_cfg=None, prior=None
):
    """The cost map of the next traverse from what the drives on a map gave, and the model that made it.

    Args:
        model: The trained :class:`~stability_nav.estimator.near2far.model.Near2FarModel` (left as it is).
        known: The map's drives so far (at least one).
        fine_tune: A :class:`~stability_nav.estimator.near2far.train.Near2FarConfig`: fine-tune a copy of ``model``
            on every pair of ``known`` first (``fit_near2far(init=model)``; skipped with fewer than 2 pairs);
            None: the model as it is.
        replay: Pairs the fine-tuning sees beside the map's (e.g. a seeded subset of the model's own training
            pairs): the drives of one map, often at one speed, would otherwise pull the whole model toward them,
            its speed dependence included.
        layer: Layer the path labels of every drive so far (their straight windows,
            :func:`path_labels_costmap` with ``pair_cfg``) over the prediction
            (:func:`~stability_nav.planners.costmap.layered`: driven cells override it).
        pair_cfg: The pairing's rules for the layered path labels (default
            :class:`~stability_nav.estimator.near2far.samples.PairConfig`).
        prior: (K,) instability per speed level of the model (``model.spec.speed_levels_mps``) expected of ground
            nothing was sensed on, e.g. :func:`~stability_nav.estimator.near2far.evaluate.level_means` of the
            model's training pairs (:func:`under_prior`): a constant layer under
            the prediction (and the path labels), so no cell stays unknown; None: unsensed cells stay NaN and the
            planner's unknown-cell policy decides.

    Returns:
        ``(cost map at the model's speed levels over the merged elevation, NaN where unknown; the model used)``;
        the cost map's provenance counts the map's pairs the model was fine-tuned on (``fine_tuned_on``) and the
        replayed ones (``replayed``), and gives the share of cells with a prediction or a path label at
        the lowest level (``known_share``), whatever layers lie above or below.

    Raises:
        ConfigError: no drive in ``known``.
    """
    from stability_nav.elevation import merge_elevation
    from stability_nav.estimator.near2far.samples import PairConfig, concat_samples
    from stability_nav.estimator.near2far.train import fit_near2far
    from stability_nav.planners.costmap import layered
    from stability_nav.planners.run import predicted_costmap

    elevation = merge_elevation(known.elevation)
    pairs = known.pairs() if fine_tune is not None else None
    if pairs is None or len(pairs) < 2:
        used = model
    else:
        used = fit_near2far(pairs if replay is None else concat_samples([replay, pairs]), fine_tune, init=model)
    levels = model.spec.speed_levels_mps
    tuned = used is not model
    counts = {
        "drives": len(known),
        "fine_tuned_on": len(pairs) if tuned else 0,
        "replayed": len(replay) if tuned and replay is not None else 0,
    }
    cm = predicted_costmap(used, elevation, levels, counts)
    if layer:
        cm = layered(cm, path_labels_costmap(known.labels, elevation, levels, pair_cfg or PairConfig()))
    counts["known_share"] = float(np.isfinite(cm.instability[0]).mean())
    cm = replace(cm, provenance={**cm.provenance, **counts})
    return (cm if prior is None else under_prior(cm, prior)), used


#: The provenance entries of :func:`learned_costmap` that stay at the top of a map layered over a prior.
COUNT_KEYS: tuple[str, ...] = ("drives", "fine_tuned_on", "replayed", "known_share")


def under_prior(cm: StabilityCostmap, prior) -> StabilityCostmap:
    """``cm`` over a constant layer of ``prior`` (one instability per speed level of ``cm``): its unknown cells
    take the prior, the rest stay; the provenance is :func:`~stability_nav.planners.costmap.layered`'s, with
    ``cm``'s :data:`COUNT_KEYS` kept at the top.

    Raises:
        CostmapError: ``prior`` is not one value in [0, 1] per speed level.
    """
    from stability_nav.planners.costmap import layered

    out = layered(constant_costmap(cm, prior), cm)
    kept = {k: cm.provenance[k] for k in COUNT_KEYS if k in cm.provenance}
    return replace(out, provenance={**out.provenance, **kept})


def constant_costmap(like, values) -> StabilityCostmap:
    """A cost map on ``like``'s grid and speed levels holding ``values[k]`` in every cell of level ``k``.

    Raises:
        CostmapError: ``values`` is not one value in [0, 1] per speed level.
    """
    from stability_nav.planners.costmap import StabilityCostmap

    v = np.asarray(values, np.float64).reshape(-1)
    if v.shape != like.speeds_mps.shape or not np.all((v >= 0) & (v <= 1)):
        raise CostmapError(
            f"A constant layer needs one instability in [0, 1] per speed level {like.speeds_mps.tolist()} m/s, "
            f"got {np.asarray(values).tolist()}."
        )
    inst = np.broadcast_to(v[:, None, None], like.instability.shape).astype(np.float32)
    prov = {"source": "constant", "instability_per_level": v.tolist()}
    return StabilityCostmap(like.speeds_mps, inst, like.resolution_m, like.origin_m, like.frame_id, prov)


# --------------------------------------------------------------------------------------------------------
# What the commands write
# --------------------------------------------------------------------------------------------------------

#: ``near2far predict``'s output folder.
PREDICT_FILES: tuple[str, ...] = ("prediction.npz", "prediction.png", "meta.json")


def collect_to_folder(
    out, maps: Sequence[TerrainMap], drive_cfgs: Sequence, pair_cfg, *, model: str = "default", log=print
) -> dict:
    """Drive every ``(map, drive config)`` pair, label, pair and write the ``near2far collect`` folder.

    ``out`` (already staged by the caller's output policy) receives ``samples.npz`` (all drives' pairs,
    :class:`~stability_nav.estimator.near2far.samples.Near2FarSamples`), per drive ``elevation_<i>.npz`` (its
    sensed elevation map, a :class:`~stability_nav.grid.Grid`) and ``path_labels_<i>.npz`` (its path labels as a
    cost map of the drive's speed levels, :func:`drive_path_labels`), and ``meta.json``. Returns the meta.
    """
    import json

    from stability_nav.estimator.near2far.samples import concat_samples
    from stability_nav.estimator.path_labels.table import DriveLabeller
    from stability_nav.io.jsonio import json_default

    labeller = DriveLabeller(model)
    parts, drives = [], []
    for i, (tmap, cfg) in enumerate(zip(maps, drive_cfgs, strict=True)):
        samples, drive = collect_drive(tmap, cfg, labeller, pair_cfg, model=model)
        drive.elevation.save(out / f"elevation_{i}.npz")
        drive_path_labels(drive, cfg.speeds_mps).save(out / f"path_labels_{i}.npz")
        parts.append(samples)
        drives.append({**samples.meta["drives"][0], "index": i})
        log(
            f"drive {i}: map seed {tmap.seed}, {drive.drive_s:.0f} s ({drive.status}) in {drive.wall_s:.1f} s, "
            f"{len(samples)} pairs of {samples.meta['drives'][0]['windows']} windows"
        )
    samples = concat_samples(parts)
    samples.save(out / "samples.npz")
    meta = {"format": "stability_nav.near2far.collect/1", "samples": len(samples), "meta": samples.meta}
    (out / "meta.json").write_text(json.dumps(meta, indent=1, default=json_default) + "\n")
    return meta


def load_samples(paths: Sequence):
    """Samples from ``samples.npz`` files or ``near2far collect`` folders, joined."""
    from stability_nav.estimator.near2far.samples import Near2FarSamples, concat_samples

    files = [Path(p) / "samples.npz" if Path(p).is_dir() else Path(p) for p in paths]
    return concat_samples([Near2FarSamples.load(f) for f in files])


def card_path(model_path) -> Path:
    """``<stem>.md`` beside a checkpoint: its model card."""
    return Path(model_path).with_suffix(".md")


def train_to_file(data: Sequence, out, cfg, *, log=print):
    """Train on the samples of ``data`` and write the checkpoint ``out`` and its card (:func:`card_path`)."""
    from stability_nav.estimator.near2far.card import render_card
    from stability_nav.estimator.near2far.model import save_near2far
    from stability_nav.estimator.near2far.train import fit_near2far
    from stability_nav.io.outputs import final_path

    samples = load_samples(data)
    model = fit_near2far(samples, cfg, progress=lambda e, loss: log(f"epoch {e + 1}: training MSE {loss:.5f}"))
    model.training_data["inputs"] = [str(p) for p in data]
    save_near2far(out, model)
    card_path(out).write_text(render_card(model, final_path(out).name))
    return model


def predict_to_folder(model_path, elevation_path, out, speeds=None) -> dict:
    """Predict over an elevation map; write ``prediction.npz``, ``prediction.png`` and ``meta.json`` into ``out``."""
    import json
    import time

    import numpy as np

    from stability_nav.estimator.near2far.model import load_near2far
    from stability_nav.grid import Grid

    model = load_near2far(model_path)
    grid = Grid.load(elevation_path)
    t0 = time.perf_counter()
    pred = model.predict_grid(grid, speeds)
    wall = time.perf_counter() - t0
    levels = list(speeds if speeds is not None else model.spec.speed_levels_mps)
    pred.add_layer("elevation", grid.layers["elevation"])
    pred.save(out / "prediction.npz")
    _figure(pred, levels, out / "prediction.png")
    known = np.isfinite(pred.layers["instability_0"])
    meta = {
        "format": "stability_nav.near2far.prediction/1",
        "model": str(model_path),
        "elevation": str(elevation_path),
        "speed_levels_mps": levels,
        "layers": {f"instability_{k}": v for k, v in enumerate(levels)},
        "shape": list(pred.shape),
        "resolution_m": pred.resolution_m,
        "known_share": float(known.mean()),
        "predict_s": wall,
    }
    (out / "meta.json").write_text(json.dumps(meta, indent=1) + "\n")
    return meta


def _figure(pred, levels, path) -> None:
    """Elevation and one panel per speed level."""
    import numpy as np
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    x0, y0 = pred.origin_m
    w, h = pred.size_m
    extent = (x0, x0 + w, y0, y0 + h)
    n = 1 + len(levels)
    fig = Figure(figsize=(3.6 * n, 3.4), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, n, squeeze=False)[0]
    im = axes[0].imshow(np.ma.masked_invalid(pred.layers["elevation"]), origin="lower", extent=extent, cmap="terrain")
    fig.colorbar(im, ax=axes[0], label="sensed elevation (m)")
    for k, (ax, v) in enumerate(zip(axes[1:], levels, strict=True)):
        layer = np.ma.masked_invalid(pred.layers[f"instability_{k}"])
        im = ax.imshow(layer, origin="lower", extent=extent, cmap="magma", vmin=0.0, vmax=1.0)
        ax.set_title(f"{v:g} m/s")
    fig.colorbar(im, ax=axes[-1], label="predicted instability")
    for ax in axes:
        ax.set_xlabel("x (m)")
        ax.set_aspect("equal")
    axes[0].set_ylabel("y (m)")
    fig.savefig(path, format="png", dpi=110)
