"""Atomic writers: all or nothing, mode 0644, no temporary files left."""

from __future__ import annotations

import stat

import pytest

from stability_nav.io.atomic import atomic_open, atomic_write_texts


def test_texts_appear_together_with_mode_0644(tmp_path):
    a, b = tmp_path / "out" / "a.csv", tmp_path / "out" / "b.windows.csv"
    assert atomic_write_texts([(a, "x\n1\n"), (b, "y\n")]) == [a, b]
    assert a.read_text() == "x\n1\n" and b.read_text() == "y\n"
    assert stat.S_IMODE(a.stat().st_mode) == 0o644
    assert sorted(p.name for p in a.parent.iterdir()) == ["a.csv", "b.windows.csv"]


def test_a_failed_write_changes_no_target(tmp_path):
    a = tmp_path / "a.csv"
    a.write_text("old")
    (tmp_path / "file").write_text("")  # a file where a folder is expected: the second write fails
    with pytest.raises(OSError):
        atomic_write_texts([(a, "new"), (tmp_path / "file" / "b.csv", "text")])
    assert a.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.csv", "file"]


def test_atomic_open_leaves_nothing_on_error(tmp_path):
    target = tmp_path / "model.pt"
    with pytest.raises(RuntimeError), atomic_open(target) as fh:
        fh.write(b"partial")
        raise RuntimeError("interrupted")
    assert list(tmp_path.iterdir()) == []
