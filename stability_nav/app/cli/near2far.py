"""``stability-nav near2far collect | train | predict``: thin commands over :mod:`stability_nav.app.near2far`.

``collect`` drives in MuJoCo with the range sensor on generated terrain maps (``--map-seeds``) or terrain map files
(``--terrain-map``), labels each drive's path with the stability estimator (``--model``) and writes the training
pairs (``samples.npz``), each drive's sensed elevation map (``elevation_<i>.npz``) and its path labels as a cost map
(``path_labels_<i>.npz``) into ``--out``. ``train`` fits the near-to-far model on one or more ``--data`` (sample
files or collect folders) and writes the checkpoint and its model card (``<stem>.md``). ``predict`` runs a model over
an elevation map (``prediction.npz``: ``instability_<k>`` per speed level and ``known_fraction``; a figure; the
speeds in ``meta.json``). The cost map for the planner: ``stability-nav costmap build --near2far MODEL --elevation
MAP [--path-labels LABELS]``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from stability_nav.app.cli.options import ranged
from stability_nav.errors import ConfigError
from stability_nav.io.outputs import final_path, writes_output


def _ints(text: str, option: str) -> list[int]:
    from stability_nav.limits import check_seed

    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError as err:
        raise ConfigError(f"{option} {text!r} must be comma-separated whole numbers, e.g. 0,1,2.") from err
    if not values:
        raise ConfigError(f"{option} {text!r} names no seed; give e.g. 0,1,2.")
    return [check_seed(option, v) for v in values]


def _pair(text: str, option: str) -> tuple[str, str]:
    parts = [p.strip() for p in text.split(",")]
    if len(parts) != 2 or not all(parts):
        raise ConfigError(f"{option} {text!r} must name two classes (names or terrain files), e.g. dirt_rocks,dirt.")
    return parts[0], parts[1]


def _speeds(text: str | None) -> tuple[float, ...] | None:
    if text is None:
        return None
    from stability_nav.app.cli.path_labels import parse_floats

    values = parse_floats(text, "--speeds")
    if any(not (v > 0) for v in values) or any(b <= a for a, b in zip(values, values[1:], strict=False)):
        raise ConfigError(f"--speeds {text!r} must be ascending speeds > 0 m/s, e.g. 0.5,1.0,1.5.")
    return values


def _maps(map_seeds: str | None, terrain_maps: list[Path] | None, size: float, resolution: float, rough, smooth):
    from stability_nav.app.near2far import MapRecipe
    from stability_nav.maps import TerrainMap

    maps = [TerrainMap.load(p) for p in terrain_maps or []]
    if map_seeds is not None or not maps:
        recipes = [
            MapRecipe(s, size, resolution, _pair(rough, "--rough"), _pair(smooth, "--smooth"))
            for s in _ints(map_seeds or "0", "--map-seeds")
        ]
        maps += [r.build() for r in recipes]
    return maps


@writes_output("dir", replace_all=True)
def collect(
    out: Annotated[Path, typer.Option(help="Output folder (samples.npz, elevation_<i>.npz, path_labels_<i>.npz).")],
    map_seeds: Annotated[
        Optional[str], typer.Option(help="Seeds of generated maps, e.g. 0,1,2 (default 0 without --terrain-map).")
    ] = None,
    terrain_map: Annotated[
        Optional[list[Path]], typer.Option(help="Terrain map npz to drive on (repeat for several).")
    ] = None,
    size: Annotated[float, typer.Option(help="Side of a generated map (m).")] = 20.0,
    resolution: Annotated[float, typer.Option(help="Cell size of a generated map and of its elevation map (m).")] = 0.1,
    rough: Annotated[str, typer.Option(help="Rough core,rim classes of a generated map (names or files).")] = (
        "dirt_rocks,dirt"
    ),
    smooth: Annotated[str, typer.Option(help="Background,paving classes of a generated map.")] = "grass,pavement",
    duration: Annotated[float, ranged("drive_s", "Recorded time of each drive (s).")] = 60.0,
    drives: Annotated[int, ranged("runs", "Drives per map, each with its own seed.")] = 1,
    seed: Annotated[int, ranged("seed", "Seed of the first drive (waypoints, speeds, sensor noise).")] = 0,
    speeds: Annotated[Optional[str], typer.Option(help="Speed levels the drives hold (m/s).")] = "0.5,1.0,1.5",
    lookahead: Annotated[float, ranged("lookahead_m", "Patches from scans until the robot was this far away.")] = 2.0,
    patch_cells: Annotated[int, ranged("patch_cells", "Patch side in cells.")] = 17,
    model: Annotated[str, typer.Option(help="'default' (shipped weights) or a stability checkpoint (.pt).")] = (
        "default"
    ),
    overwrite: Annotated[bool, typer.Option(help="Replace an earlier collect output in --out.")] = False,
) -> None:
    """Drive with the range sensor, label the paths and pair them with the elevation sensed ahead."""
    import dataclasses

    from stability_nav.app.near2far import collect_to_folder
    from stability_nav.envs.sensed_drive import SensedDriveConfig
    from stability_nav.estimator.near2far.samples import PairConfig

    maps = _maps(map_seeds, terrain_map, size, resolution, rough, smooth)
    base = SensedDriveConfig(duration_s=duration, speeds_mps=_speeds(speeds) or (0.5, 1.0, 1.5))
    cfgs = [dataclasses.replace(base, seed=seed + i * drives + j) for i in range(len(maps)) for j in range(drives)]
    pair = PairConfig(patch_cells=patch_cells, lookahead_m=lookahead)
    meta = collect_to_folder(out, [m for m in maps for _ in range(drives)], cfgs, pair, model=model)
    typer.echo(f"{meta['samples']} pairs from {len(cfgs)} drives -> {final_path(out)}")


def _card_file(out: Path, params: dict) -> list[Path]:
    from stability_nav.app.near2far import card_path

    return [card_path(out)]


@writes_output("file", side_files=_card_file)
def train(
    data: Annotated[list[Path], typer.Option(help="samples.npz or a collect folder (repeat for several).")],
    out: Annotated[Path, typer.Option(help="Checkpoint to write (.pt); its model card goes beside it (.md).")],
    epochs: Annotated[int, ranged("epochs", "Passes over the samples.")] = 60,
    batch_size: Annotated[int, ranged("batch_size", "Samples per mini-batch.")] = 64,
    lr: Annotated[float, ranged("lr", "Adam learning rate.")] = 3e-3,
    seed: Annotated[int, ranged("seed", "Seeds the initial weights, the order and the augmentation.")] = 0,
    threads: Annotated[Optional[int], ranged("threads", "torch CPU threads.")] = None,
    no_augment: Annotated[
        bool, typer.Option("--no-augment", help="No rotations and reflections of the patches.")
    ] = False,
    overwrite: Annotated[bool, typer.Option(help="Replace an existing --out.")] = False,
) -> None:
    """Train the near-to-far model (elevation patch, speed -> instability) on collected pairs."""
    from stability_nav.app.near2far import train_to_file
    from stability_nav.estimator.near2far.train import Near2FarConfig

    cfg = Near2FarConfig(
        epochs=epochs, batch_size=batch_size, lr=lr, seed=seed, num_threads=threads, augment=not no_augment
    )
    m = train_to_file(data, out, cfg, log=lambda _: None)
    td = m.training_data
    typer.echo(
        f"{td['samples']} pairs, {cfg.epochs} epochs: training MSE {m.training['final_loss']:.5f} "
        f"(label variance {td['label_variance']:.5f}) -> {final_path(out)}"
    )


@writes_output("dir", results=("prediction.npz", "prediction.png", "meta.json"))
def predict(
    model: Annotated[Path, typer.Option(help="Near-to-far checkpoint (.pt) from `near2far train`.")],
    elevation: Annotated[Path, typer.Option(help="Elevation grid npz with an 'elevation' layer (NaN = unknown).")],
    out: Annotated[Path, typer.Option(help="Output folder (prediction.npz, prediction.png, meta.json).")],
    speeds: Annotated[Optional[str], typer.Option(help="Speed levels (m/s); default the model's.")] = None,
    overwrite: Annotated[bool, typer.Option(help="Replace earlier results in --out.")] = False,
) -> None:
    """Predict instability over an elevation map, one layer per speed level (NaN where unknown)."""
    from stability_nav.app.near2far import predict_to_folder

    meta = predict_to_folder(model, elevation, out, _speeds(speeds))
    h, w = meta["shape"]
    typer.echo(
        f"{w} x {h} cells at {meta['resolution_m']:g} m, speeds {meta['speed_levels_mps']} m/s, "
        f"{meta['known_share']:.0%} known, in {meta['predict_s']:.2f} s -> {final_path(out)}"
    )


def register(app: typer.Typer) -> None:
    """Add the ``near2far`` group to the application."""
    from stability_nav.app.cli.registry import add_command, new_group

    group = new_group("Near-to-far: a stability model from sensed elevation, and its cost maps.")
    add_command(group, "collect", collect)
    add_command(group, "train", train)
    add_command(group, "predict", predict)
    app.add_typer(group, name="near2far")
