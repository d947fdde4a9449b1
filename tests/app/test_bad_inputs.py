"""The bad-input battery: hostile but realistic misuse of every command and of the Python API.

Every CLI case asserts exit status 2, exactly one ``ERROR:`` line naming the real problem, no traceback and
nothing written (the working folder is as before, no empty folder left). Every API case asserts the
documented exception type and message. Inputs are small synthetic files made once per module (no
simulation), so the whole module runs in well under a minute.
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import textwrap
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from stability_nav.app.cli import main
from stability_nav.errors import ConfigError, DatasetError, ModelError, RecordingError

HERE = Path(__file__).resolve().parent
TERRAINS = ("dirt", "pavement", "grass")

#: A refusal comes before any work: a case still running after this long fails (SIGALRM in the main thread).
CASE_LIMIT_S = int(os.environ.get("BATTERY_CASE_LIMIT_S", "60"))


@pytest.fixture(autouse=True)
def _case_time_limit():
    def expired(signum, frame):
        raise TimeoutError(f"case ran past {CASE_LIMIT_S} s: the refusal came late or not at all")

    old = signal.signal(signal.SIGALRM, expired)
    signal.alarm(CASE_LIMIT_S)
    yield
    signal.alarm(0)
    signal.signal(signal.SIGALRM, old)


def _dataset(terrains, per_cell: int = 8, c3_top: float = 40.0, seed: int = 0):
    """A small normalised dataset: ``per_cell`` windows per terrain x speed (0.5, 1.0), calm IMU-like X."""
    from stability_nav.estimator.labels.dataset import Dataset

    rng = np.random.default_rng(seed)
    cells = [(t, s) for t in terrains for s in (0.5, 1.0)]
    n = per_cell * len(cells)
    X = (0.05 * rng.standard_normal((n, 8, 200))).astype(np.float32)
    X[:, 5] += 9.81
    X[:, 6] += 1.0
    c3 = rng.uniform(1.0, c3_top, n)
    c3[0] = c3_top
    return Dataset(
        X=X,
        y=(c3 / c3_top).astype(np.float32),
        c3=c3,
        coverage=np.ones(n),
        terrain=np.repeat([t for t, _ in cells], per_cell),
        speed=np.repeat([s for _, s in cells], per_cell),
        run_id=np.repeat([f"{t}_{s}" for t, s in cells], per_cell),
        t_start_ns=np.arange(n, dtype=np.int64),
        t_end_ns=np.arange(n, dtype=np.int64) + 1,
        pose=np.zeros((n, 3)),
        c3_max=c3_top,
    )


def _csv_run(folder: Path, nan_at: int | None = None, n: int = 400) -> Path:
    folder.mkdir(parents=True)
    t = np.arange(n) / 200.0
    rows = [f"{ti:.6f},0.01,0.0,0.0,0.0,0.0,9.81" for ti in t]
    if nan_at is not None:
        rows[nan_at] = "nan," + rows[nan_at].split(",", 1)[1]
    (folder / "imu_01.csv").write_text("time,wx,wy,wz,ax,ay,az\n" + "\n".join(rows) + "\n")
    return folder


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> SimpleNamespace:
    """Every input file of the battery, made once, in a folder the cases never write into."""
    from stability_nav.app.cli.model import init_source
    from stability_nav.estimator.labels.dataset import save_dataset

    d = tmp_path_factory.mktemp("inputs")
    ds = save_dataset(_dataset(TERRAINS), d / "ds.npz")
    one = save_dataset(_dataset(("grass",)), d / "one.npz")
    raw = dict(np.load(ds, allow_pickle=False))
    raw["y"] = raw["y"] * 1.5  # labels above 1: C3 / C3_max cannot exceed 1
    np.savez(d / "ybad.npz", **raw)
    (d / "text.npz").write_text("terrain,speed,c3\ndirt,1.0,3.5\n")
    rng = np.random.default_rng(1)
    (d / "bad.mcap").write_bytes(b"\x89MCAP0\r\n" + rng.bytes(3000))
    (d / "bad2.mcap").write_bytes(b"\x89MCAP0\r\n" + rng.bytes(2000))
    from tests.support import cli_bags as bags
    video = bags.marker_video(d / "marker.avi")
    return SimpleNamespace(
        dir=d,
        ds=ds,
        one=one,
        ybad=d / "ybad.npz",
        text=d / "text.npz",
        mcap=d / "bad.mcap",
        mcap2=d / "bad2.mcap",
        video=video,
        nanrun=_csv_run(d / "nanrun", nan_at=57),
        csvrun=_csv_run(d / "csvrun"),
        ckpt=Path(init_source("default")),
    )


def _snapshot(folder: Path) -> dict[str, int]:
    return {str(p.relative_to(folder)): (p.stat().st_size if p.is_file() else -1) for p in folder.rglob("*")}


# (id, command line with {placeholders}, paths to create first (a trailing / makes a folder), pattern, forbidden)
CLI_CASES: list[tuple[str, str, tuple[str, ...], str, str | None]] = [
    # --- output locations: checked before any work, one line, nothing created
    ("simulate-out-is-file", "simulate --out {w}/f.txt", ("f.txt",), r"is a file", None),
    ("simulate-out-under-file", "simulate --out {w}/f.txt/sub", ("f.txt",), r"is a file", None),
    ("train-out-is-dir", "train {ds} --out {w}/d --init none", ("d/",), r"is a folder", None),
    ("train-out-under-file", "train {ds} --out {w}/f.txt/m.pt --init none", ("f.txt",), r"is a file", None),
    ("train-out-exists", "train {ds} --out {w}/m.pt --init none", ("m.pt",), r"--overwrite", None),
    ("evaluate-out-is-file", "evaluate {ckpt} {ds} --out {w}/f.txt", ("f.txt",), r"is a file", None),
    ("evaluate-out-has-results", "evaluate {ckpt} {ds} --out {w}/ev", ("ev/metrics.json",), r"--overwrite", None),
    ("stats-figure-is-dir", "dataset-stats {ds} --figure {w}/d", ("d/",), r"is a folder", None),
    ("stats-figure-under-file", "dataset-stats {ds} --figure {w}/f.txt/g.png", ("f.txt",), r"is a file", None),
    ("dataset-out-is-dir", "dataset {mcap} --out {w}/d.npz", ("d.npz/",), r"folder", None),
    ("dataset-out-under-file", "dataset {mcap} --out {w}/f.txt/d.npz", ("f.txt",), r"is a file", None),
    ("label-out-under-file", "label {video} --out {w}/f.txt/x", ("f.txt",), r"is a file", None),
    ("demo-out-is-file", "demo --out {w}/f.txt", ("f.txt",), r"is a file", None),
    # --- values with no upper bound (and NaN, negative)
    ("simulate-runs-huge", "simulate --out {w}/o --runs 100000", (), r"--runs", None),
    ("simulate-jobs-huge", "simulate --out {w}/o --jobs 100000", (), r"--jobs", None),
    ("simulate-marker-distance-huge", "simulate --out {w}/o --marker-distance 1e9", (), r"--marker-distance", None),
    ("simulate-marker-distance-nan", "simulate --out {w}/o --marker-distance nan", (), r"--marker-distance", None),
    ("simulate-marker-distance-neg", "simulate --out {w}/o --marker-distance -1", (), r"--marker-distance", None),
    ("simulate-exposure-long", "simulate --out {w}/o --exposure-ms 20", (), r"--exposure-ms", None),
    ("simulate-exposure-nan", "simulate --out {w}/o --exposure-ms nan", (), r"--exposure-ms", None),
    ("simulate-speed-nan", "simulate --out {w}/o --speed nan", (), r"[Ss]peed", None),
    ("simulate-seed-negative", "simulate --out {w}/o --seed -1", (), r"--seed", None),
    ("label-stride-huge", "label {video} --out {w}/o --stride " + "1" + "0" * 23, (), r"--stride", None),
    ("dataset-stride-huge", "dataset {mcap} --out {w}/d.npz --stride " + "1" + "0" * 23, (), r"--stride", None),
    ("label-coverage-nan", "label {video} --out {w}/o --coverage-min nan", (), r"--coverage-min", None),
    ("label-marker-size-huge", "label {video} --out {w}/o --marker-size 1e9", (), r"--marker-size", None),
    ("label-jobs-huge", "label {video} --out {w}/o --jobs 100000", (), r"--jobs", None),
    ("dataset-speed-nan", "dataset {mcap} --out {w}/d.npz --speed nan", (), r"--speed", None),
    ("dataset-speed-huge", "dataset {mcap} --out {w}/d.npz --speed 1e9", (), r"--speed", None),
    ("dataset-seed-negative", "dataset {mcap} --out {w}/d.npz --seed -1", (), r"--seed", None),
    ("train-epochs-huge", "train {ds} --out {w}/m.pt --epochs 1000000000", (), r"--epochs", None),
    ("train-batch-huge", "train {ds} --out {w}/m.pt --batch-size 1000000000", (), r"--batch-size", None),
    ("train-lr-nan", "train {ds} --out {w}/m.pt --lr nan", (), r"--lr", None),
    ("train-lr-negative", "train {ds} --out {w}/m.pt --lr -1", (), r"--lr", None),
    ("train-threads-huge", "train {ds} --out {w}/m.pt --threads 100000", (), r"--threads", None),
    ("demo-epochs-huge", "demo --out {w}/demo --epochs 1000000000", (), r"--epochs", None),
    ("evaluate-seed-negative", "evaluate {ckpt} {ds} --out {w}/ev --seed -1", (), r"--seed", None),
    # --- wrong diagnosis
    ("train-only-terrain", "train {one} --out {w}/new/m.pt --test-terrain grass", (), r"only", r"NaN"),
    ("evaluate-only-terrain", "evaluate {ckpt} {one} --out {w}/new/ev --terrain grass", (), r"only", r"NaN"),
    ("stats-text-file", "dataset-stats {text}", (), r"not an \.npz|corrupt", r"allow_pickle"),
    ("train-folder-as-dataset", "train {w}/folder --out {w}/m.pt", ("folder/",), r"folder", r"does not exist"),
    ("dataset-video", "dataset {video} --out {w}/d.npz", (), r"--pose-source", r"velocity_source"),
    ("label-nan-stamps", "label {nanrun} --out {w}/o", (), r"NaN", r"--sort|unsorted"),
    ("label-corrupt-mcap", "label {mcap} --out {w}/o", (), r"not a readable", None),
    ("label-corrupt-strict", "label {mcap} {video} --out {w}/o --strict", (), r"not a readable", None),
    # --- silent wrong results
    ("stats-labels-above-1", "dataset-stats {ybad} --figure {w}/g.png", (), r"above 1|\[0, 1\]", None),
]


@pytest.mark.parametrize(
    ("args", "make", "pattern", "forbidden"), [c[1:] for c in CLI_CASES], ids=[c[0] for c in CLI_CASES]
)
def test_cli_refuses_with_one_error_line(inputs, tmp_path, capsys, monkeypatch, args, make, pattern, forbidden):
    work = tmp_path / "work"
    work.mkdir()
    for rel in make:
        target = work / rel
        if rel.endswith("/"):
            target.mkdir(parents=True)
        else:
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_text("earlier result\n")
    before = _snapshot(work)
    monkeypatch.chdir(work)
    argv = args.format(w=work, **{k: v for k, v in vars(inputs).items() if k != "dir"}).split()
    rc = main(argv)
    out, err = capsys.readouterr()
    lines = [line for line in err.splitlines() if line.strip()]
    assert rc == 2, (rc, out, err)
    assert "Traceback" not in out + err
    assert len([line for line in lines if line.startswith("ERROR:")]) == 1 and lines[-1].startswith("ERROR:"), err
    assert re.search(pattern, lines[-1]), lines[-1]
    if forbidden:
        assert not re.search(forbidden, lines[-1]), lines[-1]
    assert _snapshot(work) == before, "a failed run changed its output location"
    assert sorted(p.name for p in inputs.dir.iterdir() if not p.name.startswith(".")) == sorted(
        ["ds.npz", "one.npz", "ybad.npz", "text.npz", "bad.mcap", "bad2.mcap", "marker.avi", "nanrun", "csvrun"]
    )


# ---------------------------------------------------------------------------------------------------------
# Python API
# ---------------------------------------------------------------------------------------------------------


def _window(scale: float = 1.0, dtype=np.float32) -> np.ndarray:
    w = np.zeros((1, 8, 200), dtype)
    w[:, 5] = 9.81
    return w * scale


def _predict(x):
    from stability_nav.estimator import load_default

    return load_default(backend="torch").predict(x)


def _split_only(inputs):
    from stability_nav.estimator import protocol
    from stability_nav.estimator.labels.dataset import load_dataset

    return protocol.split(load_dataset(inputs.one), protocol.ProtocolConfig(test_terrain="grass"))


def _train_cfg(**kw):
    from stability_nav.estimator.train import TrainConfig

    return TrainConfig(**kw).validate()


def _dataset_cfg(**kw):
    from stability_nav.estimator.labels.build import DatasetConfig
    from stability_nav.estimator.labels.windows import WindowConfig

    stride = kw.pop("stride", None)
    return DatasetConfig(**({"window": WindowConfig(stride=stride)} if stride is not None else {}), **kw)


def _read(path, **kw):
    from stability_nav.io.readers import read_recording

    return read_recording(path, **kw)


def _load(path):
    from stability_nav.estimator.labels.dataset import load_dataset

    return load_dataset(path)


def _table1(path):
    from stability_nav.estimator.labels.stats import table1

    raw = dict(np.load(path, allow_pickle=False))
    from stability_nav.estimator.labels.dataset import _from_arrays

    return table1(_from_arrays(raw, Path(path), None))


def _check_range(value):
    from stability_nav.limits import check_range

    return check_range("--x", value, 0, 10)


API_CASES = [
    ("predict-1e30", lambda i: _predict(_window(1e30)), ModelError, r"physically|limit"),
    ("predict-50g", lambda i: _predict(_window(60.0)), ModelError, r"physically|limit"),
    ("predict-complex", lambda i: _predict(_window().astype(np.complex64) + 1j), ModelError, r"complex"),
    ("predict-nan", lambda i: _predict(_window() * np.nan), ModelError, r"NaN"),
    ("train-epochs-huge", lambda i: _train_cfg(epochs=10**9), ConfigError, r"epochs"),
    ("train-batch-huge", lambda i: _train_cfg(batch_size=10**9), ConfigError, r"batch_size"),
    ("train-lr-nan", lambda i: _train_cfg(lr=math.nan), ConfigError, r"lr"),
    ("train-lr-complex", lambda i: _train_cfg(lr=1e-4 + 1j), ConfigError, r"lr"),
    ("dataset-stride-huge", lambda i: _dataset_cfg(stride=10**23), ConfigError, r"stride"),
    ("dataset-coverage-nan", lambda i: _dataset_cfg(coverage_min=math.nan), ConfigError, r"coverage_min"),
    ("dataset-coverage-complex", lambda i: _dataset_cfg(coverage_min=0.5j), ConfigError, r"coverage_min"),
    ("resample-absurd-rate", lambda i: _read(i.csvrun, resample=True, rate_hz=1e12), ConfigError, r"GB|memory"),
    ("read-corrupt-mcap", lambda i: _read(i.mcap), RecordingError, r"not a readable"),
    ("load-text-dataset", lambda i: _load(i.text), DatasetError, r"^(?!.*allow_pickle).*not an \.npz"),
    ("split-only-terrain", _split_only, DatasetError, r"only"),
    ("table1-labels-above-1", lambda i: _table1(i.ybad), DatasetError, r"above 1|\[0, 1\]"),
    ("check-range-inf", lambda i: _check_range(math.inf), ConfigError, r"--x"),
    ("check-range-complex", lambda i: _check_range(3 + 0j), ConfigError, r"--x"),
    ("check-range-above", lambda i: _check_range(11), ConfigError, r"\[0, 10\]"),
]


@pytest.mark.parametrize(("call", "error", "pattern"), [c[1:] for c in API_CASES], ids=[c[0] for c in API_CASES])
def test_api_refuses_with_the_documented_error(inputs, call, error, pattern):
    with pytest.raises(error, match=pattern):
        call(inputs)


# ---------------------------------------------------------------------------------------------------------
# Behaviour beyond refusing: batches skip a bad recording, leakage is reported, two runs cannot share --out
# ---------------------------------------------------------------------------------------------------------


def test_label_batch_skips_a_corrupt_recording_and_labels_the_rest(inputs, tmp_path, capsys):
    out = tmp_path / "labels"
    assert main(["label", str(inputs.mcap), str(inputs.video), "--out", str(out), "--marker-id", "23"]) == 0
    printed = capsys.readouterr().out
    assert f"skipped {inputs.mcap}" in printed and "not a readable" in printed
    assert sorted(p.name for p in out.iterdir()) == ["marker.csv", "marker.windows.csv"]


def test_dataset_batch_skips_a_corrupt_recording(inputs):
    from stability_nav.estimator.labels.build import DatasetConfig, build_dataset
    from tests.support import window_synth as synth

    rec = synth.straight_line(np.random.default_rng(0), duration_s=6.0, metadata={"terrain": {"name": "dirt"}})
    rec.metadata["geodetic_origin"] = synth.ORIGIN

    def label_fn(recording, t0, t1):
        return np.full(len(t0), 2.0), np.ones(len(t0))

    lines: list[str] = []
    data, report = build_dataset(
        [inputs.mcap, rec], label_fn, DatasetConfig(skip_empty=True), speeds=[None, 1.0], log=lines.append
    )
    assert len(report.skipped) == 1 and "not a readable" in report.skipped[0].error
    assert len(data) > 0 and any(line.startswith(f"skipped {inputs.mcap}") for line in lines)


def test_evaluate_on_a_training_terrain_warns_of_leakage(inputs, tmp_path, capsys):
    out = tmp_path / "ev"
    assert (
        main(["evaluate", str(inputs.ckpt), str(inputs.ds), "--out", str(out), "--terrain", "dirt", "--no-baselines"])
        == 0
    )
    printed = capsys.readouterr()
    assert re.search(r"trained on .*dirt", printed.out + printed.err)
    assert (out / "metrics.json").is_file()


def test_evaluate_overwrite_replaces_earlier_results(inputs, tmp_path, capsys):
    out = tmp_path / "ev"
    out.mkdir()
    (out / "metrics.json").write_text("{}")
    args = ["evaluate", str(inputs.ckpt), str(inputs.ds), "--out", str(out), "--no-baselines", "--overwrite"]
    assert main(args) == 0
    assert json.loads((out / "metrics.json").read_text())["terrain"] == "grass"


_HOLDER = textwrap.dedent(
    """
    import sys, time
    from stability_nav.io.outputs import prepare_output
    with prepare_output(sys.argv[1], kind="dir", overwrite=True):
        print("locked", flush=True)
        time.sleep(60)
    """
)


def test_a_second_run_into_a_locked_output_is_refused_at_once(inputs, tmp_path):
    out = tmp_path / "ev"
    holder = subprocess.Popen([sys.executable, "-c", _HOLDER, str(out)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        code = "import sys; from stability_nav.app.cli import main; sys.exit(main(sys.argv[1:]))"
        args = ["evaluate", str(inputs.ckpt), str(inputs.ds), "--out", str(out), "--no-baselines", "--overwrite"]
        second = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=60)
        assert second.returncode == 2, second.stderr
        assert second.stderr.count("ERROR:") == 1 and "another" in second.stderr and "Traceback" not in second.stderr
        assert not (out / "metrics.json").exists()
    finally:
        os.kill(holder.pid, signal.SIGKILL)  # the kernel releases the lock of a killed run
        holder.wait()
    from stability_nav.io.outputs import prepare_output

    with prepare_output(out, kind="dir", overwrite=True):
        pass
