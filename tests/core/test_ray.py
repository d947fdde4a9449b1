"""The Ray back end of the task runner against a local Ray instance started here (skipped without Ray).

Same ordered results, captured errors and notes as the local runs; errors outside ``catch`` re-raised as
themselves; simulated bags and label tables written on Ray are the same bytes as a local run's.
"""

from __future__ import annotations

import functools
import hashlib
import os
from pathlib import Path

import pytest
from test_parallel import _work

from stability_nav.errors import RecordingError
from stability_nav.parallel import run_tasks

ray = pytest.importorskip("ray")


@pytest.fixture(scope="module")
def local_ray():
    """One local Ray instance for the module (2 CPUs, no dashboard), shut down afterwards.

    Its workers find the test helpers (``test_parallel._work``) on PYTHONPATH, as pytest's own process does.
    """
    here = str(Path(__file__).parent)
    path = os.pathsep.join([here, *filter(None, [os.environ.get("PYTHONPATH")])])
    env = {"PYTHONPATH": path, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "OMP_NUM_THREADS": "1"}
    ray.init(
        num_cpus=2,
        include_dashboard=False,
        logging_level="ERROR",
        log_to_driver=False,
        runtime_env={"env_vars": env},
    )
    yield "auto"
    ray.shutdown()


def _digests(folder: Path) -> dict[str, str]:
    """``relative path -> sha256`` of every file under ``folder``."""
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def test_ray_keeps_task_order_and_captures_errors_and_warnings(local_ray):
    finished: list[int] = []
    results = run_tasks(
        functools.partial(_work, delay_s=0.1),
        [0, 1, 3, 4],
        desc=None,
        cluster=local_ray,
        on_result=lambda r: finished.append(r.task),
    )
    assert [r.task for r in results] == [0, 1, 3, 4] and [r.label for r in results] == ["0", "1", "3", "4"]
    assert [r.value for r in results] == [0, 1, None, 16]
    assert isinstance(results[2].error, RecordingError) and str(results[2].error) == "input 3 is unreadable"
    assert results[3].notes == ("dropped 2 samples of 10",)
    assert sorted(finished) == [0, 1, 3, 4]
    assert ray.is_initialized()  # a session started by the caller stays up


def test_ray_reraises_an_error_outside_catch_as_itself(local_ray):
    with pytest.raises(ZeroDivisionError, match="a bug"):
        run_tasks(_work, [1, 5, 2], desc=None, cluster=local_ray)
    with pytest.raises(RecordingError, match="input 3"):
        run_tasks(_work, [3], desc=None, cluster=local_ray, catch=())


@pytest.mark.slow  # two short physics-only grids of two trials each (about 20 s on 2 loaded cores)
def test_simulate_grid_on_ray_writes_the_same_bags(local_ray, tmp_path):
    from stability_nav.envs.trial import TrialConfig
    from stability_nav.envs.trial_bags import GridSpec, simulate_grid
    from stability_nav.marker import MarkerSpec
    from stability_nav.terrain import TERRAIN_CLASSES

    base = TrialConfig(terrain=TERRAIN_CLASSES["dirt"], marker=MarkerSpec(distance_m=4.0), render=False)
    grid = GridSpec(terrains=[TERRAIN_CLASSES["dirt"]], speeds_mps=[1.0, 1.5], base=base)
    local = simulate_grid(grid, tmp_path / "local")
    remote = simulate_grid(grid, tmp_path / "ray", cluster=local_ray)
    assert [p.name for p, _ in remote] == [p.name for p, _ in local] == ["dirt_1.0_r000", "dirt_1.5_r000"]
    assert [s for _, s in remote] == [s for _, s in local]
    assert _digests(tmp_path / "ray") == _digests(tmp_path / "local")


@pytest.mark.slow  # labels the session's simulated bag twice
def test_label_on_ray_writes_the_same_tables(local_ray, sim_bag, tmp_path):
    from stability_nav.app.cli import main

    assert main(["label", str(sim_bag), "--out", str(tmp_path / "local")]) == 0
    assert main(["label", str(sim_bag), "--out", str(tmp_path / "ray"), "--ray", local_ray]) == 0
    local, remote = _digests(tmp_path / "local"), _digests(tmp_path / "ray")
    assert len(local) == 2 and remote == local
