"""The end-to-end demo: its output folder is refused or replaced whole, and ``--quick`` writes the full report."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from stability_nav.app import demo
from stability_nav.app.cli import main
from stability_nav.errors import ConfigError, OutputExistsError

#: Sections of report.md, in order.
REPORT_SECTIONS = (
    "# stability-nav demo",
    "## Ground truth: Table I",
    "## Estimator on unseen grass",
    "## Terrain map",
    "## Cost map and plan",
    "## Closed loop: planned path against the straight line",
    "## Labelled drive",
    "## RL policy on the same map",
)

#: Figures the report links (relative to report.md).
FIGURES = (
    "ground_truth.png",
    "evaluation/predictions.png",
    "map/terrain_map.png",
    "plan/plan.png",
    "drive/labels/path.png",
)


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _earlier_demo(tmp_path: Path) -> Path:
    out = tmp_path / "demo"
    (out / "plan").mkdir(parents=True)
    (out / "report.md").write_text("# an earlier demo\n")
    (out / "plan" / "plan.json").write_text("{}\n")
    return out


def test_cli_refuses_earlier_results_without_overwrite(tmp_path, capsys):
    out = _earlier_demo(tmp_path)
    before = _snapshot(out)
    assert main(["demo", "--quick", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("ERROR:")
    assert "already holds demo results" in err[0] and "--overwrite" in err[0]
    assert _snapshot(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["demo"]  # no staging folder beside it


def test_foreign_folder_is_refused_even_with_overwrite(tmp_path, capsys):
    (tmp_path / "notes.txt").write_text("mine\n")
    assert main(["demo", "--out", str(tmp_path), "--overwrite"]) == 2
    assert "did not write (notes.txt)" in capsys.readouterr().err
    assert (tmp_path / "notes.txt").read_text() == "mine\n"


def test_out_that_is_a_file_is_refused(tmp_path):
    (tmp_path / "f").write_text("x")
    with pytest.raises(ConfigError, match="is a file"):
        demo.check_demo_out(tmp_path / "f", overwrite=True)


def test_check_demo_out_accepts_new_empty_and_overwrite(tmp_path):
    assert demo.check_demo_out(tmp_path / "new", overwrite=False) == tmp_path / "new"
    (tmp_path / "empty").mkdir()
    demo.check_demo_out(tmp_path / "empty", overwrite=False)
    demo.check_demo_out(_earlier_demo(tmp_path), overwrite=True)
    with pytest.raises(OutputExistsError, match="--overwrite"):
        demo.check_demo_out(tmp_path / "demo", overwrite=False)


def test_failed_stage_leaves_nothing_and_keeps_earlier_results(tmp_path, monkeypatch):
    def fail(*args, **kwargs):
        raise ConfigError("simulated failure")

    monkeypatch.setattr(demo, "simulate_stage", fail)
    with pytest.raises(ConfigError, match="simulated failure"):
        demo.run_demo(tmp_path / "new", log=lambda s: None)
    assert list(tmp_path.iterdir()) == []  # neither the folder nor a staging folder remains

    out = _earlier_demo(tmp_path)
    before = _snapshot(out)
    with pytest.raises(ConfigError, match="simulated failure"):
        demo.run_demo(out, overwrite=True, log=lambda s: None)
    assert _snapshot(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["demo"]


def test_staged_demo_folder_replaces_contents_on_success(tmp_path):
    from stability_nav.io.outputs import staged_output

    out = _earlier_demo(tmp_path)
    with staged_output(out, kind="dir", overwrite=True, check=demo.check_demo_out, replace_all=True) as stage:
        assert stage.parent.parent == tmp_path and stage.parent.name.startswith(".demo.")
        (stage / "report.md").write_text("# new\n")
    assert _snapshot(out) == {"report.md": b"# new\n"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["demo"]


@pytest.mark.slow
def test_quick_demo_writes_the_report(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--quick", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert re.search(r"\[8/8\] report done in [\d.]+ s", printed)
    assert f"everything is in {str(out)!r}" in printed
    report = (out / "report.md").read_text()
    positions = [report.find(s) for s in REPORT_SECTIONS]
    assert -1 not in positions and positions == sorted(positions), positions
    assert "| pavement_1.0 |" in report and "| grass_1.0 |" in report  # Table I rows
    assert re.search(r"\| model \| \d+ \|", report)  # the metrics table
    assert "| solved | yes |" in report
    for fig in FIGURES:
        assert f"]({fig})" in report and (out / fig).stat().st_size > 0, fig
    if demo.shipped_policy() is not None:
        assert "](rl/rollout.png)" in report and (out / "rl" / "rollout.png").is_file()
    assert not [p for p in tmp_path.iterdir() if p.name != "demo"]  # staging folder renamed away
    assert main(["demo", "--quick", "--out", str(out)]) == 2  # a second run is refused without --overwrite
