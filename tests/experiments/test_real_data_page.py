"""The real-data page's generated reading: each sentence follows the numbers it is built from."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np

SCRIPT = Path(__file__).resolve().parents[2] / "experiments" / "path_labels" / "real_data.py"


def _module(monkeypatch):
    """The page's script as a module (registered while loading: its dataclasses look their module up)."""
    spec = importlib.util.spec_from_file_location("real_data", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, "real_data", mod)
    spec.loader.exec_module(mod)
    return mod


def _result(mod, name: str, score: float, vibration: float):
    ones = np.ones(4)
    return mod.TerrainResult(
        name=name,
        source="synthetic",
        windows=4,
        speed=0.4 * ones,
        instability=score * ones + np.array([0.0, 0.01, 0.02, 0.03]),
        vibration=vibration * ones + np.array([0.0, 0.1, 0.3, 0.2]),
        shake=0.1 * ones,
        turn=0.05 * ones,
        tilt_deg=2.0,
        no_velocity=score * ones,
    )


def _order_sentence(lines: list[str]) -> str:
    (line,) = [s for s in lines if s.startswith("- The order of the terrain means")]
    return line


def test_order_sentence_says_same_order_only_when_score_and_vibration_agree(monkeypatch):
    mod = _module(monkeypatch)
    same = [_result(mod, "A", 0.1, 1.0), _result(mod, "B", 0.2, 2.0), _result(mod, "C", 0.3, 3.0)]
    line = _order_sentence(mod.interpretation(same))
    assert "is the order of their vertical vibration" in line
    assert "Spearman" not in line


def test_order_sentence_gives_the_spearman_when_the_orders_differ(monkeypatch):
    mod = _module(monkeypatch)
    # score order A < B < C, vibration order C < A < B: ranks (1,2,3) vs (2,3,1), Spearman -0.5
    differ = [_result(mod, "A", 0.1, 2.0), _result(mod, "B", 0.2, 3.0), _result(mod, "C", 0.3, 1.0)]
    line = _order_sentence(mod.interpretation(differ))
    assert "is not the order of their vertical vibration" in line
    assert "Spearman over the terrain means -0.50" in line
    assert "most of" not in line
