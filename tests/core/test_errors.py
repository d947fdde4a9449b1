"""The project's errors are also the matching built-in exceptions, as numpy's and torch's are."""

from __future__ import annotations

import ast
import pickle
from pathlib import Path

import numpy as np
import pytest

from stability_nav import errors
from stability_nav.io.mounting import parse_mounting
from stability_nav.io.readers import read_recording

BUILTIN = {
    errors.ConfigError: ValueError,
    errors.RecordingError: ValueError,
    errors.LabelError: ValueError,
    errors.DatasetError: ValueError,
    errors.ModelError: ValueError,
    errors.MissingFileError: FileNotFoundError,
    errors.OutputExistsError: FileExistsError,
    errors.RenderError: RuntimeError,
    errors.CostmapError: ValueError,
    errors.PlanningError: ValueError,
}

#: Missing-file errors: each is its domain's error and a FileNotFoundError.
NOT_FOUND = {
    errors.RecordingNotFoundError: errors.RecordingError,
    errors.DatasetNotFoundError: errors.DatasetError,
    errors.CheckpointNotFoundError: errors.ModelError,
    errors.ConfigFileNotFoundError: errors.ConfigError,
}


@pytest.mark.parametrize("cls", [*BUILTIN, *NOT_FOUND], ids=lambda c: c.__name__)
def test_every_error_is_a_project_error_with_its_message_and_pickles(cls):
    err = cls("one line naming the problem and the fix")
    assert isinstance(err, errors.StabilityNavError)
    assert str(err) == "one line naming the problem and the fix"
    back = pickle.loads(pickle.dumps(err))  # errors travel back from worker processes
    assert type(back) is cls and str(back) == str(err)


@pytest.mark.parametrize(("cls", "builtin"), BUILTIN.items(), ids=lambda c: c.__name__)
def test_each_error_is_caught_as_its_builtin(cls, builtin):
    with pytest.raises(builtin):
        raise cls("x")


@pytest.mark.parametrize(("cls", "domain"), NOT_FOUND.items(), ids=lambda c: c.__name__)
def test_missing_file_errors_are_their_domain_error_and_file_not_found(cls, domain):
    err = cls("x")
    assert isinstance(err, domain) and isinstance(err, FileNotFoundError) and isinstance(err, errors.MissingFileError)


def test_a_missing_recording_is_a_file_not_found_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        read_recording(tmp_path / "nope.bag")
    with pytest.raises(errors.RecordingError, match="does not exist"):  # and still the domain error
        read_recording(tmp_path / "nope.bag", pose_source=tmp_path / "gone")


def test_an_invalid_value_is_a_value_error():
    with pytest.raises(ValueError, match="IMU mounting 'rpy:1,2' is malformed"):
        parse_mounting("rpy:1,2")


def test_a_wrong_window_shape_is_a_value_error():
    from stability_nav.estimator.models import validate_windows

    with pytest.raises(ValueError, match=r"must have shape \(N, 8, 200\).*found \(3, 200, 8\)"):
        validate_windows(np.zeros((3, 200, 8)), (8, 200))


def test_missing_dataset_checkpoint_and_terrain_file_are_file_not_found(tmp_path):
    from stability_nav.estimator.checkpoint import load_checkpoint
    from stability_nav.estimator.labels.dataset import load_dataset
    from stability_nav.terrain import load_terrain

    for load, domain in (
        (lambda: load_dataset(tmp_path / "gone.npz"), errors.DatasetError),
        (lambda: load_checkpoint(tmp_path / "gone.pt"), errors.ModelError),
        (lambda: load_terrain(str(tmp_path / "gone.yaml")), errors.ConfigError),
    ):
        with pytest.raises(FileNotFoundError, match="does not exist") as info:
            load()
        assert isinstance(info.value, domain)


def test_a_folder_where_a_file_is_expected_is_not_reported_missing(tmp_path):
    from stability_nav.estimator.checkpoint import load_checkpoint
    from stability_nav.estimator.labels.dataset import load_dataset

    with pytest.raises(errors.DatasetError, match="is a folder, not a dataset file") as info:
        load_dataset(tmp_path)
    assert not isinstance(info.value, FileNotFoundError)
    with pytest.raises(errors.ModelError, match="is a folder") as info:
        load_checkpoint(tmp_path)
    assert not isinstance(info.value, FileNotFoundError)


def _exception_classes(path: Path) -> list[str]:
    """Names of the classes in ``path`` whose bases name an error or exception."""
    tree = ast.parse(path.read_text())
    return [
        node.name
        for node in ast.walk(tree)
        if isinstance(node, ast.ClassDef) and any(ast.unparse(b).endswith(("Error", "Exception")) for b in node.bases)
    ]


def test_every_project_error_is_defined_in_the_core_errors_module() -> None:
    root = Path(__file__).parents[2]
    sources = [p for d in ("stability_nav", "estimator", "envs", "planners", "rl") for p in (root / d).rglob("*.py")]
    core = root / "stability_nav" / "errors.py"
    elsewhere = {str(p.relative_to(root)): _exception_classes(p) for p in sources if p != core}
    assert {k: v for k, v in elsewhere.items() if v} == {}
    for name in _exception_classes(core):
        assert issubclass(getattr(errors, name), errors.StabilityNavError), name
