"""Pinned versions: the constraints file the committed results were made with, and the mismatch warning."""

from pathlib import Path

import mujoco
import numpy as np
import pytest

from stability_nav.errors import ConfigError
from stability_nav.provenance import pin_mismatches, pin_warning, read_pins, software_versions

REPO = Path(__file__).resolve().parents[2]


def test_repository_constraints_pin_every_result_package():
    pins = read_pins(REPO / "constraints.txt")
    for name in ("mujoco", "opencv-python-headless", "torch", "numpy", "scikit-learn", "stable-baselines3", "ompl"):
        assert name in pins, name


def test_mismatch_names_installed_and_pinned_version(tmp_path):
    f = tmp_path / "constraints.txt"
    f.write_text(f"# a comment\nMuJoCo==0.0.1\nnumpy=={software_versions()['numpy']}\nnot-installed-xyz==1.0\n")
    lines = pin_mismatches(f)
    assert lines == [f"mujoco {mujoco.__version__} is installed, constraints.txt pins 0.0.1"]
    warning = pin_warning(f)
    assert warning.startswith("warning: mujoco") and "\n" not in warning and "pip install -c constraints.txt" in warning
    f.write_text(f"mujoco=={mujoco.__version__}\n")
    assert pin_mismatches(f) == [] and pin_warning(f) is None


def test_missing_constraints_file_is_a_config_error_and_no_warning(tmp_path):
    with pytest.raises(ConfigError, match="Cannot read constraints file"):
        read_pins(tmp_path / "nope.txt")
    assert pin_warning(tmp_path / "nope.txt") is None


def test_recorded_trial_names_its_mujoco_version(tmp_path):
    from stability_nav.envs.trial import TrialConfig, TrialSummary
    from stability_nav.envs.trial_bags import trial_metadata
    from stability_nav.io.trial_meta import TrialMeta, read_trial_meta, write_trial_meta
    from stability_nav.terrain import TERRAIN_CLASSES

    cfg = TrialConfig(terrain=TERRAIN_CLASSES["dirt"], speed_mps=1.0)
    summary = TrialSummary(cfg.trial_id, 12.0, 2.0, 10.0, 8.0, 1.0, 0.0, 0.0, True, 2400, 120, 600, 720)
    write_trial_meta(tmp_path, trial_metadata(cfg, summary))
    meta = read_trial_meta(tmp_path)
    assert meta.mujoco_version == mujoco.__version__ and meta["mujoco_version"] == mujoco.__version__
    assert TrialMeta.from_dict({"trial_id": "old"}).mujoco_version is None  # recorded before it was kept


def test_a_record_is_reused_only_for_the_same_key_while_the_result_exists(tmp_path) -> None:
    from stability_nav.provenance import read_record, record_path, write_record

    result = tmp_path / "model.pt"
    result.write_bytes(b"weights")
    key = {"train": {"lr": 1e-4, "seed": 0}, "data_sha256": "ab12", "software": {"torch": "2.13.0"}}
    record = record_path(result)
    assert record.name == "model.pt.key.json" and read_record(record, key, [result]) is None
    write_record(record, key, timing={"seconds": np.float32(2.5)})
    assert read_record(record, key, [result]) == {"key": key, "timing": {"seconds": 2.5}}
    assert read_record(record, {**key, "data_sha256": "cd34"}, [result]) is None  # other inputs: run again
    assert read_record(record, {**key, "train": {"lr": 3e-4, "seed": 0}}, [result]) is None  # other settings
    result.unlink()
    assert read_record(record, key, [result]) is None  # the result is gone
    record.write_text("{not json")
    assert read_record(record, key) is None


def test_the_default_world_says_its_exposure_and_pavement(monkeypatch):
    import stability_nav.robot
    from stability_nav.provenance import default_world_text
    from stability_nav.terrain import TERRAIN_CLASSES

    pits = TERRAIN_CLASSES["pavement"].potholes.density_per_m2 > 0
    assert default_world_text() == f"default (16.7 ms exposure, {'potholed' if pits else 'plain'} pavement)"
    monkeypatch.setattr(stability_nav.robot, "LABEL_CAMERA_EXPOSURE_S", 0.0)
    assert default_world_text().startswith("default (sharp frames, ")
