"""The one numpy-aware JSON conversion (stability_nav.io.jsonio)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from stability_nav.io.jsonio import json_default, to_jsonable


def test_json_default_converts_numpy_values_and_paths() -> None:
    payload = {"f": np.float32(0.5), "i": np.int64(3), "b": np.bool_(True), "a": np.arange(4).reshape(2, 2)}
    text = json.dumps({**payload, "p": Path("a") / "b.pt"}, default=json_default)
    assert json.loads(text) == {"f": 0.5, "i": 3, "b": True, "a": [[0, 1], [2, 3]], "p": "a/b.pt"}


@pytest.mark.parametrize("value", [object(), {1, 2}, b"bytes", 1j])
def test_unknown_types_raise_type_error_naming_the_type(value) -> None:
    name = type(value).__name__
    with pytest.raises(TypeError, match=f"type {name} is not JSON serialisable"):
        json.dumps({"x": value}, default=json_default)
    with pytest.raises(TypeError, match=f"type {name} is not JSON serialisable"):
        to_jsonable({"x": [value]})


def test_to_jsonable_gives_plain_python_types() -> None:
    out = to_jsonable({1: (np.float64(2.5), np.array([1.0, 2.0], np.float32)), "p": Path("x"), "n": None})
    assert out == {"1": [2.5, [1.0, 2.0]], "p": "x", "n": None}
    assert type(out["1"][0]) is float and all(type(v) is float for v in out["1"][1])  # np.float64 is a float


def test_nan_policy_is_explicit() -> None:
    value = {"a": float("nan"), "b": np.array([np.inf, 1.0]), "c": np.float32("nan")}
    kept = to_jsonable(value)
    assert math.isnan(kept["a"]) and kept["b"][0] == math.inf and math.isnan(kept["c"])
    assert to_jsonable(value, nan="null") == {"a": None, "b": [None, 1.0], "c": None}
    with pytest.raises(ValueError, match="nan policy must be one of"):
        to_jsonable(value, nan="drop")
