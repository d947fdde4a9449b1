"""The near-to-far model on real drives (MuJoCo, the shipped estimator's path labels): pairing with the elevation
sensed ahead, training, prediction per patch and over a map, checkpoint and card, baselines and metrics."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from stability_nav.elevation import frame_of
from stability_nav.envs.range_sensor import ElevationMapper
from stability_nav.envs.sensed_drive import SensedDriveConfig, sensed_drive
from stability_nav.errors import CheckpointNotFoundError, DatasetError, ModelError
from stability_nav.estimator.near2far.card import render_card
from stability_nav.estimator.near2far.evaluate import (
    ConstantPrior,
    RoughnessPrior,
    cell_metrics,
    level_means,
    roughness,
)
from stability_nav.estimator.near2far.model import load_near2far, save_near2far
from stability_nav.estimator.near2far.samples import (
    SAMPLES_SCHEMA,
    Near2FarSamples,
    PairConfig,
    concat_samples,
    pair_drive,
)
from stability_nav.estimator.near2far.train import Near2FarConfig, fit_near2far
from stability_nav.estimator.path_labels.table import DriveLabeller
from stability_nav.grid import Grid, cut_patches
from stability_nav.maps import generate_terrain_map

PAIR = PairConfig()
THRESHOLD = 0.3  # the planner's default; the estimator layer takes it as an argument


@pytest.fixture(scope="module")
def drives():
    labeller = DriveLabeller("default")
    out = []
    for seed in (1, 2):
        tmap = generate_terrain_map(seed, size_m=12.0, resolution_m=0.1)
        d = sensed_drive(tmap, SensedDriveConfig(duration_s=20.0, seed=seed), label_fn=labeller)
        s = pair_drive(d.hits, d.labels, frame_of(d.elevation), PAIR, drive_meta=d.summary())
        s.meta["speed_levels_mps"] = [0.5, 1.0, 1.5]
        out.append((d, s))
    return out


@pytest.fixture(scope="module")
def samples(drives) -> Near2FarSamples:
    return concat_samples([s for _, s in drives])


@pytest.fixture(scope="module")
def model(samples):
    return fit_near2far(samples, Near2FarConfig(epochs=25, seed=0))


# ----------------------------------------------------------------------------- pairing


def test_pairs_have_patches_speeds_and_labels(drives, samples):
    d, s = drives[0]
    p = PAIR.patch_cells
    assert len(s) >= 8 and s.elevation.shape == (len(s), p, p)
    assert np.all(np.isfinite(s.elevation).mean(axis=(1, 2)) >= PAIR.min_known_fraction)
    assert np.all(s.speed >= PAIR.min_speed_mps) and np.all(s.columns["yaw_rate"] <= PAIR.max_yaw_rate_radps)
    assert np.all((s.label >= 0) & (s.label <= 1))
    meta = s.meta["drives"][0]
    assert meta["kept"] == len(s) and meta["windows"] == len(d.labels) == len(s) + sum(s.meta["dropped"].values())
    assert len(samples) == sum(len(x) for _, x in drives) and set(samples.columns["drive"]) == {0, 1}


def test_each_patch_is_what_was_sensed_before_the_robot_got_there(drives):
    d, s = drives[0]
    track = d.labels.track
    for i in range(0, len(s), max(1, len(s) // 6)):
        cut, t = int(s.columns["cut_t_ns"][i]), int(s.columns["t_ns"][i])
        assert cut < t
        k = int(np.searchsorted(track.t_ns, cut))
        where = track.xy[k]
        assert np.hypot(where[0] - s.columns["x"][i], where[1] - s.columns["y"][i]) >= PAIR.lookahead_m - 1e-9
        # the same patch from an elevation map of the scans up to the cut, accumulated by the sensor's own mapper
        t_scan, scan, pts = d.hits.arrays()
        g = d.elevation
        mapper = ElevationMapper(g.origin_m, g.size_m, g.resolution_m)
        mapper.integrate(pts[scan < np.searchsorted(t_scan, cut, side="right")])
        then = cut_patches(mapper.grid(), ["elevation"], s.columns["x"][i : i + 1], s.columns["y"][i : i + 1], 17)
        np.testing.assert_allclose(s.elevation[i], then[0, 0], atol=1e-5, equal_nan=True)
    # the final map knows more than the look-ahead patches: the cut is not the end of the drive
    final = cut_patches(d.elevation, ["elevation"], s.columns["x"], s.columns["y"], 17)[:, 0]
    assert np.isfinite(final).sum() > np.isfinite(s.elevation).sum()


def test_straight_windows_are_the_windows_the_pairing_keeps_for_their_own_sake(drives):
    from stability_nav.estimator.near2far.samples import straight_windows, window_yaw_rate

    d, s = drives[0]
    kept = straight_windows(d.labels, PAIR)
    dropped = s.meta["dropped"]
    assert len(kept) == len(d.labels) - dropped["no_pose"] - dropped["slow"] - dropped["turning"] < len(d.labels)
    c = kept.columns
    assert np.all(c["speed"] >= PAIR.min_speed_mps)
    assert np.all(window_yaw_rate(kept.track, c["t_start_ns"], c["t_end_ns"]) <= PAIR.max_yaw_rate_radps)
    assert set(c) == set(d.labels.columns) and kept.track is d.labels.track
    assert set(s.columns["t_ns"]) <= set(c["t_ns"])  # every training pair is among them


def test_no_input_holds_a_terrain_class(samples, tmp_path):
    path = samples.save(tmp_path / "s.npz")
    with np.load(path) as z:
        assert set(z.files) == set(SAMPLES_SCHEMA)
    back = Near2FarSamples.load(path)
    np.testing.assert_array_equal(back.elevation, samples.elevation)
    assert back.meta["drives"][1]["map_seed"] == 2 and back.meta["speed_levels_mps"] == [0.5, 1.0, 1.5]


def test_a_wrong_samples_file_is_one_clear_error(tmp_path):
    Grid(0.1, (0.0, 0.0), {"elevation": np.zeros((4, 4))}).save(tmp_path / "g.npz")
    with pytest.raises(DatasetError, match=r"not a near-to-far samples file.*near2far collect"):
        Near2FarSamples.load(tmp_path / "g.npz")
    with pytest.raises(DatasetError, match="does not exist"):
        Near2FarSamples.load(tmp_path / "none.npz")


def test_samples_of_other_patch_sizes_do_not_join(drives):
    _, s = drives[0]
    other = Near2FarSamples(s.elevation[:, :9, :9], s.columns, s.resolution_m, s.meta)
    with pytest.raises(DatasetError, match="cannot join"):
        concat_samples([s, other])


# ----------------------------------------------------------------------------- training


def test_training_reduces_the_loss_and_beats_the_constant(samples, model):
    hist = model.training["loss_history"]
    assert hist[-1] < hist[0]
    pred = model.predict(samples.elevation, samples.speed)
    const = ConstantPrior().fit(samples).predict(samples)
    assert cell_metrics(samples.label, pred, THRESHOLD)["mse"] < cell_metrics(samples.label, const, THRESHOLD)["mse"]


def test_training_is_seeded(samples, model):
    again = fit_near2far(samples, Near2FarConfig(epochs=2, seed=0))
    twice = fit_near2far(samples, Near2FarConfig(epochs=2, seed=0))
    other = fit_near2far(samples, Near2FarConfig(epochs=2, seed=1))
    assert again.training["loss_history"] == twice.training["loss_history"]
    assert other.training["loss_history"] != again.training["loss_history"]
    before = torch.random.get_rng_state()
    fit_near2far(samples, Near2FarConfig(epochs=1, seed=5))
    assert torch.equal(before, torch.random.get_rng_state())  # the caller's generator is left alone


def test_fine_tuning_starts_from_the_model_keeps_its_contract_and_leaves_it_alone(drives, model):
    _, s = drives[1]
    before = {k: v.clone() for k, v in model.net.state_dict().items()}
    err0 = float(np.mean((model.predict(s.elevation, s.speed) - s.label) ** 2))
    tuned = fit_near2far(s, Near2FarConfig(epochs=15, lr=1e-3, seed=0, channels=4), init=model)
    assert tuned.spec == model.spec and tuned.net.config() == model.net.config()  # width and scaling from init
    assert tuned.training["fine_tuned_from"] == model.training_data and tuned.training["channels"] == 16
    assert float(np.mean((tuned.predict(s.elevation, s.speed) - s.label) ** 2)) < err0
    for k, v in model.net.state_dict().items():
        assert torch.equal(v, before[k]), k
    # the first step starts where the model is, not from the mean label: its first loss is the model's error
    one = fit_near2far(s, Near2FarConfig(epochs=1, lr=1e-12, augment=False, batch_size=len(s)), init=model)
    assert one.training["loss_history"][0] == pytest.approx(err0, rel=1e-4)
    small = Near2FarSamples(s.elevation[:, :9, :9], s.columns, s.resolution_m, s.meta)
    with pytest.raises(DatasetError, match="cannot fine-tune"):
        fit_near2far(small, init=model)


def test_training_needs_samples(samples):
    with pytest.raises(DatasetError, match="at least 2 samples"):
        fit_near2far(samples.subset(np.arange(1)))


# ----------------------------------------------------------------------------- prediction


def test_predict_grid_matches_the_patches_and_leaves_unsensed_cells_unknown(drives, model):
    d, _ = drives[0]
    pred = model.predict_grid(d.elevation, [0.5, 1.5])
    assert set(pred.layers) == {"instability_0", "instability_1", "known_fraction"}
    assert pred.shape == d.elevation.shape and pred.origin_m == d.elevation.origin_m
    xs, ys = d.elevation.cell_centres()
    rng = np.random.default_rng(0)
    rows, cols = rng.integers(0, len(ys), 400), rng.integers(0, len(xs), 400)
    patches = cut_patches(d.elevation, ["elevation"], xs[cols], ys[rows], model.patch_cells)[:, 0]
    for k, v in enumerate((0.5, 1.5)):
        one = model.predict(patches, np.full(400, v))
        grid = pred.layers[f"instability_{k}"][rows, cols]
        assert np.array_equal(np.isnan(one), np.isnan(grid)) and np.isfinite(one).sum() > 50
        np.testing.assert_allclose(grid, one, atol=1e-5, equal_nan=True)
    frac = pred.layers["known_fraction"]
    layer = pred.layers["instability_0"]
    assert np.all(np.isnan(layer[frac < model.spec.min_known_fraction]))
    assert np.all(np.isfinite(layer[frac >= model.spec.min_known_fraction]))
    assert np.nanmin(layer) >= 0 and np.nanmax(layer) <= 1


def test_an_unsensed_map_is_unknown_and_height_offsets_change_nothing(drives, model):
    d, _ = drives[0]
    blank = Grid(0.1, (0.0, 0.0), {"elevation": np.full((30, 40), np.nan)})
    assert np.isnan(model.predict_grid(blank).layers["instability_0"]).all()
    lifted = Grid(d.elevation.resolution_m, d.elevation.origin_m, {"elevation": d.elevation.layers["elevation"] + 2.0})
    a = model.predict_grid(d.elevation, [1.0]).layers["instability_0"]
    b = model.predict_grid(lifted, [1.0]).layers["instability_0"]
    np.testing.assert_allclose(a, b, atol=1e-4, equal_nan=True)  # slopes only (float32 rounding of the heights)


def test_predict_refuses_what_does_not_fit(model):
    with pytest.raises(ModelError, match=r"\(N, 17, 17\)"):
        model.predict(np.zeros((3, 9, 9)), np.ones(3))
    coarse = Grid(0.25, (0.0, 0.0), {"elevation": np.zeros((10, 10))})
    with pytest.raises(ModelError, match="0.25 m cells"):
        model.predict_grid(coarse)
    with pytest.raises(ModelError, match="no 'elevation' layer"):
        model.predict_grid(Grid(0.1, (0.0, 0.0), {"height": np.zeros((10, 10))}))
    with pytest.raises(ModelError, match="Speed levels"):
        model.predict_grid(Grid(0.1, (0.0, 0.0), {"elevation": np.zeros((10, 10))}), [-1.0])


# ----------------------------------------------------------------------------- checkpoint and card


def test_checkpoint_round_trip_and_card(samples, model, tmp_path):
    path = save_near2far(tmp_path / "n2f.pt", model)
    back = load_near2far(path)
    np.testing.assert_array_equal(
        back.predict(samples.elevation, samples.speed), model.predict(samples.elevation, samples.speed)
    )
    assert back.spec == model.spec and back.training_data["samples"] == len(samples)
    card = render_card(back, "n2f.pt")
    assert card.startswith("# Model card: near-to-far stability model (`n2f.pt`)")
    assert f"{len(samples)} labelled cells from 2 simulated drives on maps [1, 2]" in " ".join(card.split())


def test_a_stability_checkpoint_is_not_a_near_to_far_model(tmp_path):
    from stability_nav.estimator.runtime import default_weights_path

    with pytest.raises(ModelError, match="stability_nav.near2far.checkpoint"):
        load_near2far(default_weights_path())
    with pytest.raises(CheckpointNotFoundError):
        load_near2far(tmp_path / "none.pt")


# ----------------------------------------------------------------------------- baselines and metrics


def test_roughness_is_the_spread_about_the_plane():
    g = (np.arange(9) - 4) * 0.1
    plane = 0.3 * g[None, :] - 0.2 * g[:, None] + 1.0
    bumpy = plane + np.where((np.arange(81) % 2).reshape(9, 9) == 0, 0.02, -0.02)
    holes = bumpy.copy()
    holes[::2] = np.nan
    r = roughness(np.stack([plane, bumpy, holes, np.full((9, 9), np.nan)]), 0.1)
    assert r[0] == pytest.approx(0.0, abs=1e-9) and r[1] == pytest.approx(0.02, rel=0.05)
    assert r[2] == pytest.approx(0.02, rel=0.1) and np.isnan(r[3])


def test_roughness_prior_is_monotone_per_speed_level(samples):
    prior = RoughnessPrior((0.5, 1.0, 1.5)).fit(samples)
    r = roughness(samples.elevation, samples.resolution_m)
    pred = prior.predict(samples)
    assert np.all((pred >= 0) & (pred <= 1))
    lvl = np.argmin(np.abs(samples.speed[:, None] - np.array([0.5, 1.0, 1.5])), axis=1)
    for k in range(3):
        sel = (lvl == k) & np.isfinite(r)
        order = np.argsort(r[sel])
        assert np.all(np.diff(pred[sel][order]) >= -1e-12)


def test_cell_metrics():
    y = np.array([0.0, 0.1, 0.2, 0.5, 0.6])
    m = cell_metrics(y, y + 0.01, THRESHOLD)
    assert m["n"] == 5 and m["positives"] == 2 and m["auroc"] == 1.0 and m["spearman"] == pytest.approx(1.0)
    assert m["mse"] == pytest.approx(1e-4) and m["r2"] > 0.99
    assert np.isnan(cell_metrics(y, np.full(5, 0.2), THRESHOLD)["spearman"])
    assert np.isnan(cell_metrics(y * 0.1, y, THRESHOLD)["auroc"])  # no cell above the threshold
    part = cell_metrics(y, np.array([0.0, np.nan, 0.2, 0.5, np.nan]), THRESHOLD)
    assert part["n"] == 3
    assert cell_metrics(y, np.full(5, np.nan), THRESHOLD)["n"] == 0


def test_pair_config_is_checked():
    from stability_nav.errors import ConfigError

    for bad in ({"patch_cells": 1}, {"lookahead_m": -1.0}, {"min_known_fraction": 2.0}):
        with pytest.raises(ConfigError):
            dataclasses.replace(PAIR, **bad)


def test_level_means_is_the_constant_baseline_per_speed_level():
    from stability_nav.estimator.near2far.samples import COLUMNS

    cols = {k: np.zeros(5) for k in COLUMNS}
    cols["speed"], cols["label"] = np.array([0.45, 0.55, 1.1, 1.4, 1.6]), np.array([0.0, 0.02, 0.1, 0.2, 0.4])
    pairs = Near2FarSamples(np.zeros((5, 5, 5), np.float32), cols, 0.1)
    np.testing.assert_allclose(level_means(pairs, [0.5, 1.0, 1.5]), [0.01, 0.1, 0.3])
    with pytest.raises(DatasetError, match="speed level"):
        level_means(pairs, [0.5, 1.0, 1.5, 3.0])
    np.testing.assert_allclose(level_means(pairs, [0.5, 1.0, 1.5, 3.0], strict=False), [0.01, 0.1, 0.3, np.nan])


def test_the_checkpoint_records_the_mean_label_per_speed_level(samples, model, tmp_path):
    levels = model.spec.speed_levels_mps
    expected = level_means(samples, levels)
    back = load_near2far(save_near2far(tmp_path / "n2f.pt", model))
    np.testing.assert_allclose(back.training_data["label_level_means"], expected)
    np.testing.assert_allclose(back.unknown_prior(), expected)
    partial = dataclasses.replace(back, training_data={**back.training_data, "label_level_means": [0.1, None, 0.2]})
    assert partial.unknown_prior() is None
    card = " ".join(render_card(back, "n2f.pt").split())
    assert "mean label per level " + " / ".join(f"{v:.3f}" for v in expected) in card
