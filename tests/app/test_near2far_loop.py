"""The closed near-to-far loop on one map: what its drives give (MapKnowledge) and the cost map of the next
traverse (learned_costmap): prediction over the merged elevation, fine-tuning, path labels layered on top, the
prior of unsensed ground underneath."""

from __future__ import annotations

import numpy as np
import pytest

from stability_nav.app.near2far import (
    MapKnowledge,
    MapRecipe,
    constant_costmap,
    learned_costmap,
    path_labels_costmap,
    under_prior,
)
from stability_nav.elevation import merge_elevation
from stability_nav.envs.sensed_drive import SensedDriveConfig, sensed_drive
from stability_nav.errors import ConfigError, CostmapError
from stability_nav.estimator.near2far.samples import PairConfig
from stability_nav.estimator.near2far.train import Near2FarConfig, fit_near2far
from stability_nav.estimator.path_labels.table import DriveLabeller
from stability_nav.planners.run import predicted_costmap

PAIR = PairConfig()


@pytest.fixture(scope="module")
def setting():
    """Two 15 s drives with the range sensor on one 12 m map, and a model trained briefly on the first."""
    tmap = MapRecipe(4, size_m=12.0).build()
    labeller = DriveLabeller("default")
    known = MapKnowledge()
    for seed in (0, 1):
        d = sensed_drive(tmap, SensedDriveConfig(duration_s=15.0, seed=seed), label_fn=labeller)
        pairs = known.add(d.hits, d.elevation, d.labels, PAIR, drive_meta={"map_seed": 4})
        pairs.meta["speed_levels_mps"] = [0.5, 1.0, 1.5]
    model = fit_near2far(known.samples[0], Near2FarConfig(epochs=3, seed=0))
    return tmap, known, model


def test_the_knowledge_of_a_map_keeps_every_drive(setting):
    _, known, _ = setting
    assert len(known) == 2 and len(known.pairs()) == sum(len(s) for s in known.samples) > 0
    merged = merge_elevation(known.elevation)
    assert np.isfinite(merged.layers["elevation"]).sum() >= max(
        np.isfinite(g.layers["elevation"]).sum() for g in known.elevation
    )


def test_the_plain_cost_map_is_the_prediction_over_all_sensed_ground(setting):
    _, known, model = setting
    cm, used = learned_costmap(model, known)
    assert used is model
    expected = predicted_costmap(model, merge_elevation(known.elevation))
    np.testing.assert_array_equal(cm.instability, expected.instability)
    assert cm.speeds_mps.tolist() == [0.5, 1.0, 1.5] and cm.provenance["fine_tuned_on"] == 0


def test_driven_cells_take_the_straight_path_labels_and_the_prediction_stays_elsewhere(setting):
    _, known, model = setting
    plain, _ = learned_costmap(model, known)
    cm, _ = learned_costmap(model, known, layer=True, pair_cfg=PAIR)
    observed = path_labels_costmap(known.labels, known.elevation[0], plain.speeds_mps, PAIR)
    seen = np.isfinite(observed.instability)
    assert seen.any() and (~seen).any()
    np.testing.assert_array_equal(cm.instability[seen], observed.instability[seen])
    np.testing.assert_array_equal(cm.instability[~seen], plain.instability[~seen])
    every = path_labels_costmap(known.labels, known.elevation[0], plain.speeds_mps)
    assert seen.sum() < np.isfinite(every.instability).sum()  # turns and crawling left out
    assert observed.provenance["windows"] < sum(len(lab) for lab in known.labels)


def test_fine_tuning_adapts_a_copy_to_the_map(setting):
    _, known, model = setting
    before = {k: v.clone() for k, v in model.net.state_dict().items()}
    cfg = Near2FarConfig(epochs=5, lr=1e-3, seed=0)
    cm, tuned = learned_costmap(model, known, fine_tune=cfg)
    pairs = known.pairs()
    assert tuned is not model and cm.provenance["fine_tuned_on"] == len(pairs)
    err = {m: float(np.mean((m.predict(pairs.elevation, pairs.speed) - pairs.label) ** 2)) for m in (model, tuned)}
    assert err[tuned] < err[model]
    assert all(np.array_equal(v.numpy(), before[k].numpy()) for k, v in model.net.state_dict().items())
    again, _ = learned_costmap(model, known, fine_tune=cfg)
    np.testing.assert_array_equal(again.instability, cm.instability)  # seeded
    replay = known.samples[0]
    with_replay, _ = learned_costmap(model, known, fine_tune=cfg, replay=replay)
    assert with_replay.provenance["replayed"] == len(replay) and cm.provenance["replayed"] == 0
    assert not np.array_equal(with_replay.instability, cm.instability, equal_nan=True)


def test_no_drive_no_cost_map(setting):
    _, _, model = setting
    with pytest.raises(ConfigError, match="no elevation map"):
        learned_costmap(model, MapKnowledge())


def test_the_prior_fills_only_what_nothing_else_knows_and_the_counts_survive_the_layers(setting):
    _, known, model = setting
    cfg = Near2FarConfig(epochs=2, lr=1e-3, seed=0)
    bare, _ = learned_costmap(model, known, fine_tune=cfg, layer=True, pair_cfg=PAIR)
    prior = [0.01, 0.06, 0.11]
    cm, _ = learned_costmap(model, known, fine_tune=cfg, layer=True, pair_cfg=PAIR, prior=prior)
    unknown = np.isnan(bare.instability)
    assert unknown.any() and (~unknown).any() and np.isfinite(cm.instability).all()
    np.testing.assert_array_equal(cm.instability[~unknown], bare.instability[~unknown])
    levels = np.broadcast_to(np.asarray(prior, np.float32)[:, None, None], cm.instability.shape)
    np.testing.assert_array_equal(cm.instability[unknown], levels[unknown])
    for c in (bare, cm):  # layering keeps the counts where the loop reads them
        assert c.provenance["fine_tuned_on"] == len(known.pairs()) and c.provenance["drives"] == 2
        assert c.provenance["known_share"] == pytest.approx(1.0 - unknown[0].mean())


def test_a_prior_laid_under_the_plain_map_is_the_learned_cost_map_with_that_prior(setting):
    _, known, model = setting
    plain, _ = learned_costmap(model, known)
    direct, _ = learned_costmap(model, known, prior=[0.01, 0.06, 0.11])
    later = under_prior(plain, [0.01, 0.06, 0.11])
    np.testing.assert_array_equal(later.instability, direct.instability)
    assert later.provenance == direct.provenance and later.provenance["known_share"] == plain.provenance["known_share"]
    with pytest.raises(CostmapError, match="one instability in \\[0, 1\\] per speed level"):
        constant_costmap(plain, [0.1, 0.2])
