"""Shared test set-up: headless rendering, the path of the real test data and one simulated field trial."""

from __future__ import annotations

import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")  # must precede the first `import mujoco`

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"


@pytest.fixture(scope="session")
def testdata() -> Path:
    """``../shared/testdata`` (real recordings); tests using it skip when it is absent."""
    path = SHARED / "testdata"
    if not path.is_dir():
        pytest.skip(f"real test data not found at {path}")
    return path


@pytest.fixture(scope="session")
def sim_bag(tmp_path_factory) -> Path:
    """One small simulated field trial, recorded once per session: a ROS 2 bag folder with ``trial.json``.

    dirt_rocks at 1.5 m/s, marker 7 m ahead, 424x240 camera (a few seconds of simulation). Its parent folder
    holds only this bag. Tests read or copy it and never write into it. Skips when no offscreen OpenGL works.
    """
    from stability_nav.envs.trial import TrialConfig
    from stability_nav.envs.trial_bags import record_trial
    from stability_nav.envs.world import CameraSpec
    from stability_nav.errors import RenderError
    from stability_nav.marker import MarkerSpec
    from stability_nav.terrain import TERRAIN_CLASSES

    cfg = TrialConfig(
        terrain=TERRAIN_CLASSES["dirt_rocks"],
        speed_mps=1.5,
        marker=MarkerSpec(distance_m=7.0),
        camera=CameraSpec(width=424, height=240),
    )
    try:
        path, _ = record_trial(cfg, tmp_path_factory.mktemp("sim_bag"))
    except RenderError as err:
        pytest.skip(f"no offscreen OpenGL for the simulated camera: {err}")
    return path


@pytest.fixture(autouse=True, scope="session")
def _one_torch_thread():
    """One torch intra-op thread in tests: on a shared 2-core machine two spinning threads can be ~100x slower."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
