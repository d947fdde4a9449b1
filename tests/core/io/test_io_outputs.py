"""Staged outputs (stability_nav/io/outputs.py): a killed run's stage folder does not outlive the next run."""

from __future__ import annotations

from stability_nav.io.outputs import staged_output


def test_a_stage_folder_left_by_a_killed_run_is_removed_by_the_next_run(tmp_path):
    out = tmp_path / "results"
    stale = tmp_path / ".results.ab12_xyz.stage"  # as tempfile names one
    (stale / "results").mkdir(parents=True)
    (stale / "results" / "half.md").write_text("half-written\n")
    other = tmp_path / ".results_other.ab12_xyz.stage"  # another output's: not this run's to remove
    other.mkdir()
    with staged_output(out, kind="dir") as staged:
        (staged / "page.md").write_text("done\n")
    assert not stale.exists() and other.is_dir()
    assert sorted(p.name for p in tmp_path.iterdir()) == [".results_other.ab12_xyz.stage", "results"]
    assert (out / "page.md").read_text() == "done\n" and not (out / "half.md").exists()
