"""Path labels: per-window columns and the centre-time pose convention, grid layers, Nav2 export, the
PyTorch hand-off dataset, a simulated drive in memory, the real Husky bag end to end, and bad input."""

from __future__ import annotations

import dataclasses
import os

import numpy as np
import pymap3d
import pytest

from stability_nav.app.cli import main
from stability_nav.errors import ConfigError, LabelError, ModelError, OutputExistsError, RecordingError
from stability_nav.estimator.path_dataset import PathLabelDataset
from stability_nav.estimator.path_labels.label_files import check_out_dir, read_labels, write_outputs
from stability_nav.estimator.path_labels.rasterise import GridConfig, build_grid
from stability_nav.estimator.path_labels.table import (
    COLUMNS,
    PathLabelConfig,
    PathLabels,
    PoseTrack,
    concat_columns,
    label_drive,
)
from stability_nav.grid import NAV2_NO_INFORMATION, Grid, nav2_cost_values, read_map_server
from stability_nav.recording import GpsStream, ImuStream, OdomStream, Recording, VelocityStream
from stability_nav.spec import WINDOW_SPEC, WindowSpec

T0 = 1_700_000_000_000_000_000
ORIGIN = {"lat_deg": 42.3765, "lon_deg": -71.1474, "alt_m": 10.0}


class FakeEstimator:
    """``predict`` = the window's mean gyro_x: with gyro_x = 0.01 t the score encodes the window's time."""

    spec = WINDOW_SPEC
    c3_max = 4.0

    def predict(self, windows: np.ndarray) -> np.ndarray:
        return windows[:, 0, :].mean(axis=1).astype(np.float32)


def _yaw_quat(yaw):
    z = np.zeros_like(yaw)
    return np.column_stack([z, z, np.sin(yaw / 2), np.cos(yaw / 2)])


def drive(duration_s=12.0, speed=1.0, heading=0.5, *, gps=False, odom=True, wheel=False, images=None) -> Recording:
    """A straight drive at ``speed`` along ``heading`` (ENU) from (2, -1); gyro_x = 0.01 t (see FakeEstimator)."""
    t = np.arange(int(duration_s * 200)) / 200.0
    n = len(t)
    gyro = np.column_stack([0.01 * t, np.zeros(n), np.zeros(n)])
    accel = np.tile([0.0, 0.0, 9.81], (n, 1))
    imu = ImuStream(T0 + np.round(t * 1e9).astype(np.int64), gyro, accel, _yaw_quat(np.full(n, heading)))
    t_o = np.arange(0.0, duration_s + 0.02, 0.02)
    pos = np.column_stack([2 + speed * t_o * np.cos(heading), -1 + speed * t_o * np.sin(heading), np.zeros(len(t_o))])
    stamps = T0 + np.round(t_o * 1e9).astype(np.int64)
    lin = np.column_stack([np.full(len(t_o), speed), np.zeros((len(t_o), 2))])
    rec = Recording(source="synthetic", imu=imu, metadata={"geodetic_origin": ORIGIN})
    if odom:
        rec.odom = OdomStream(stamps, pos, _yaw_quat(np.full(len(t_o), heading)), lin, np.zeros((len(t_o), 3)))
    if wheel:
        rec.velocity = VelocityStream(stamps, lin[:, :2])
    if gps:
        t_g = t_o[::5]
        lat, lon, alt = pymap3d.enu2geodetic(pos[::5, 0], pos[::5, 1], 0 * t_g, *ORIGIN.values())
        rec.gps = GpsStream(stamps[::5], lat, lon, alt)
    rec.images = images
    return rec


# ---------------------------------------------------------------------------------------------- columns


def test_columns_and_centre_time_pose_convention():
    rec = drive()
    lab = label_drive(rec, FakeEstimator(), PathLabelConfig(velocity_source="odom", stride=50))
    c = lab.columns
    assert list(c) == list(COLUMNS) and lab.pose_source == "odom"
    assert len(lab) == (len(rec.imu.t_ns) - 200) // 50 + 1
    np.testing.assert_array_equal(c["t_start_ns"], rec.imu.t_ns[np.arange(len(lab)) * 50])
    np.testing.assert_array_equal(c["t_end_ns"] - c["t_start_ns"], 199 * 5_000_000)
    np.testing.assert_array_equal(c["t_ns"], c["t_start_ns"] + 995 * 500_000)  # centre = first + 0.4975 s
    np.testing.assert_allclose(c["t"], c["t_ns"] * 1e-9)
    tc = (c["t_ns"] - T0) * 1e-9
    np.testing.assert_allclose(c["x"], 2 + tc * np.cos(0.5), atol=1e-9)  # pose at the centre time
    np.testing.assert_allclose(c["y"], -1 + tc * np.sin(0.5), atol=1e-9)
    np.testing.assert_allclose(c["heading"], 0.5, atol=1e-9)
    np.testing.assert_allclose(c["speed"], 1.0, atol=1e-9)
    np.testing.assert_allclose(c["instability"], 0.01 * tc, atol=1e-6)  # the score of the window at that pose
    # The simulated world frame has a geodetic origin: lat/lon are x, y around it.
    e, n, _ = pymap3d.geodetic2enu(c["lat"], c["lon"], 0 * tc, *ORIGIN.values())
    np.testing.assert_allclose(np.column_stack([e, n]), np.column_stack([c["x"], c["y"]]), atol=1e-3)
    assert np.isnan(c["c3"]).all() and lab.c3_note == "C3 not requested"


def test_gps_pose_in_enu_around_the_origin():
    rec = drive(gps=True, odom=False)
    lab = label_drive(rec, FakeEstimator(), PathLabelConfig())
    c = lab.columns
    assert lab.pose_source == "gps" and lab.origin == tuple(ORIGIN.values())
    ok = np.isfinite(c["x"])
    assert ok.sum() >= len(lab) - 2  # the GPS track covers (nearly) every window centre
    tc = (c["t_ns"][ok] - T0) * 1e-9
    np.testing.assert_allclose(c["x"][ok], 2 + tc * np.cos(0.5), atol=0.02)
    np.testing.assert_allclose(c["heading"][ok], 0.5, atol=1e-6)
    np.testing.assert_allclose(c["speed"][ok], 1.0, atol=0.02)


def test_c3_column_where_the_camera_saw_the_marker():
    class Images:
        def __len__(self):
            return 1

    seen = []

    def c3_fn(rec, t_start, t_end):
        seen.append(len(t_start))
        c3 = np.arange(len(t_start), dtype=float)
        c3[::3] = np.nan  # marker not seen there
        return c3, np.ones(len(t_start))

    lab = label_drive(drive(images=Images()), FakeEstimator(), PathLabelConfig(velocity_source="odom"), c3_fn=c3_fn)
    c = lab.columns
    assert seen == [len(lab)] and np.isnan(c["c3"][::3]).all() and c["c3"][1] == 1.0
    np.testing.assert_allclose(c["c3_norm"], c["c3"] / 4.0)
    no_cam = label_drive(drive(), FakeEstimator(), PathLabelConfig(velocity_source="odom"), c3_fn=c3_fn)
    assert np.isnan(no_cam.columns["c3"]).all() and no_cam.c3_note == "no camera images"


def test_dead_reckoning_for_wheel_only_runs():
    rec = drive(odom=False, wheel=True)
    lab = label_drive(rec, FakeEstimator(), PathLabelConfig(velocity_source="wheel", pose_source="dead_reckoning"))
    tc = (lab.columns["t_ns"] - T0) * 1e-9
    assert lab.origin is None and np.isnan(lab.columns["lat"]).all()
    np.testing.assert_allclose(lab.columns["x"], tc, atol=1e-3)  # heading 0 at the start: along +x
    np.testing.assert_allclose(lab.columns["y"], 0.0, atol=1e-6)


# ---------------------------------------------------------------------------------------------- grid


def make_labels(windows) -> PathLabels:
    """PathLabels from ``[(x_start, x_end, y, instability, speed)]``, each window 1 s, poses along +x."""
    n = len(windows)
    t_start = T0 + np.arange(n, dtype=np.int64) * 2_000_000_000
    t_end = t_start + 1_000_000_000
    ts, xy = [], []
    for (x0, x1, y, _, _), a in zip(windows, t_start, strict=True):
        ts += [a, a + 1_000_000_000]
        xy += [(x0, y), (x1, y)]
    cols = {k: np.full(n, np.nan) for k in COLUMNS}
    cols.update(
        recording=np.zeros(n, np.int64),
        t_ns=(t_start + t_end) // 2,
        t_start_ns=t_start,
        t_end_ns=t_end,
        instability=np.array([w[3] for w in windows], float),
        speed=np.array([w[4] for w in windows], float),
    )
    track = PoseTrack(np.asarray(ts, np.int64), np.asarray(xy, float), np.zeros(len(ts)))
    return PathLabels(cols, track, "hand", "odom", None, "odom", "odom", n)


GRID_CFG = GridConfig(resolution_m=0.5, footprint_m=(0.1, 0.1), bounds_m=(-1.0, -1.0, 3.0, 2.0))


def test_grid_layers_count_mean_max_and_nan_where_unobserved():
    labels = make_labels([(0.1, 0.8, 0.25, 0.2, 0.4), (0.6, 1.3, 0.25, 0.6, 1.2)])
    grid = build_grid([labels], GRID_CFG)
    assert grid.shape == (6, 8) and grid.origin_m == (-1.0, -1.0) and grid.resolution_m == 0.5
    count, mean, peak, speed = (grid.layers[k] for k in ("count", "instability_mean", "instability_max", "speed_mean"))
    # Window 1 covers x 0.05..0.85 (columns 2, 3), window 2 x 0.55..1.35 (columns 3, 4); y 0.2..0.3 is row 2.
    np.testing.assert_array_equal(count[2, 2:5], [1, 2, 1])
    np.testing.assert_allclose(mean[2, 2:5], [0.2, 0.4, 0.6], rtol=1e-6)
    np.testing.assert_allclose(peak[2, 2:5], [0.2, 0.6, 0.6], rtol=1e-6)
    np.testing.assert_allclose(speed[2, 2:5], [0.4, 0.8, 1.2], rtol=1e-6)
    unobserved = np.ones(grid.shape, bool)
    unobserved[2, 2:5] = False
    assert (count[unobserved] == 0).all()
    for layer in (mean, peak, speed):
        assert np.isnan(layer[unobserved]).all() and np.isfinite(layer[~unobserved]).all()


def test_footprint_marks_cells_once_per_window_and_speed_levels():
    labels = make_labels([(0.1, 0.8, 0.25, 0.2, 0.4), (0.6, 1.3, 0.25, 0.6, 1.2)])
    wide = build_grid([labels], dataclasses.replace(GRID_CFG, footprint_m=(0.1, 1.2), speed_levels_mps=(0.5, 1.0)))
    # 1.2 m wide across +x: y -0.35..0.85 covers rows 1, 2, 3; each window counts once per cell.
    np.testing.assert_array_equal(wide.layers["count"][1:4, 3], [2, 2, 2])
    np.testing.assert_array_equal(wide.layers["count"][0, :], 0)
    np.testing.assert_array_equal(wide.layers["count_0"][2, 2:5], [1, 1, 0])  # 0.4 m/s -> level 0.5
    np.testing.assert_allclose(wide.layers["instability_mean_1"][2, 3:5], [0.6, 0.6])
    assert np.isnan(wide.layers["instability_mean_1"][2, 2])


def test_grid_follows_the_costmap_layout_and_loads_as_stability_costmap(tmp_path):
    from stability_nav.planners.costmap import StabilityCostmap

    labels = make_labels([(0.1, 0.8, 0.25, 0.2, 0.4), (0.6, 1.3, 0.25, 0.6, 1.2)])
    grid = build_grid([labels], GRID_CFG)
    grid.save(tmp_path / "grid.npz")
    with np.load(tmp_path / "grid.npz") as z:
        assert float(z["resolution"]) == 0.5 and z["origin"].tolist() == [-1.0, -1.0]
    cm = StabilityCostmap.from_grid(Grid.load(tmp_path / "grid.npz"), [0.8])
    assert cm.instability.shape == (1, 6, 8) and cm.origin_m == (-1.0, -1.0)
    np.testing.assert_allclose(cm.instability[0, 2, 2:5], [0.2, 0.4, 0.6], rtol=1e-6)
    assert np.isnan(cm.instability[0, 0, 0])


def test_nav2_cost_values():
    img = nav2_cost_values(np.array([[0.0, 1.0], [0.25, np.nan]], np.float32))
    np.testing.assert_array_equal(img, [[1, 252], [64, NAV2_NO_INFORMATION]])  # round(1 + 251 r); 255 unknown
    assert img.dtype == np.uint8


# ---------------------------------------------------------------------------------------------- outputs


def test_outputs_all_or_nothing_and_overwrite(tmp_path):
    labels = make_labels([(0.1, 0.8, 0.25, 0.2, 0.4), (0.6, 1.3, 0.25, 0.6, 1.2)])
    grid = build_grid([labels], GRID_CFG)
    cols = concat_columns([labels])
    out = tmp_path / "out"

    def boom(folder):
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        write_outputs(out, [labels], cols, grid, {}, extra=boom)
    assert sorted(os.listdir(tmp_path)) == []  # neither out nor a temporary folder
    files = write_outputs(out, [labels], cols, grid, {"n": 1})
    assert {p.name for p in files} >= {"labels.csv", "labels.parquet", "grid.npz", "nav2_costmap.yaml", "path.png"}
    with pytest.raises(OutputExistsError, match="already holds label-path results.*--overwrite"):
        check_out_dir(out, overwrite=False)
    check_out_dir(out, overwrite=True)
    with pytest.raises(OSError):
        write_outputs(out, [labels], cols, grid, {"n": 2}, extra=boom)
    assert (out / "meta.json").read_text().count('"n": 1') == 1  # a failed overwrite keeps the old results
    write_outputs(out, [labels], cols, grid, {"n": 2})
    assert '"n": 2' in (out / "meta.json").read_text() and sorted(os.listdir(tmp_path)) == ["out"]
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("mine")
    with pytest.raises(ConfigError, match="did not write"):
        check_out_dir(tmp_path / "other", overwrite=True)
    table = read_labels(out / "labels.csv")
    np.testing.assert_allclose(table["instability"], [0.2, 0.6])


# ---------------------------------------------------------------------------------------------- bad input


def test_no_pose_source():
    rec = drive(odom=False, wheel=True)
    with pytest.raises(RecordingError, match="no pose source.*--pose-source dead_reckoning"):
        label_drive(rec, FakeEstimator(), PathLabelConfig(velocity_source="wheel"))


def test_no_pose_source_names_the_option_that_reads_an_unread_odometry_topic():
    rec = drive(odom=False, wheel=True)
    rec.topics = {"/jackal_velocity_controller/odom": "nav_msgs/msg/Odometry", "/imu/data": "sensor_msgs/msg/Imu"}
    with pytest.raises(RecordingError, match=r"--odom-topic /jackal_velocity_controller/odom reads it\); or pass"):
        label_drive(rec, FakeEstimator(), PathLabelConfig(velocity_source="wheel"))


def test_missing_velocity_source_offers_only_what_the_recording_has():
    from stability_nav.estimator.labels.velocity import missing_velocity_source

    rec = drive(odom=True)
    rec.topics = {"/fix": "sensor_msgs/msg/NavSatFix", "/odom": "nav_msgs/msg/Odometry"}
    gps = str(missing_velocity_source(rec, "gps"))
    assert "no GPS fixes: its sensor_msgs/msg/NavSatFix topic '/fix' was not read (--gps-topic /fix reads it)" in gps
    assert "or use velocity_source='odom' (CLI --velocity-source odom)" in gps and "wheel" not in gps
    rec = drive(odom=False, gps=True)
    rec.topics = {"/jackal_velocity_controller/odom": "nav_msgs/msg/Odometry"}
    odom = str(missing_velocity_source(rec, "odom"))
    assert "--odom-topic /jackal_velocity_controller/odom reads it" in odom and "--velocity-source gps" in odom
    bare = str(missing_velocity_source(drive(odom=False), "odom"))
    assert "has no odometry, and no other velocity source either" in bare and "use velocity_source" not in bare


def test_empty_drive():
    rec = drive(speed=0.0)
    with pytest.raises(LabelError, match="empty drive: the robot never moved"):
        label_drive(rec, FakeEstimator(), PathLabelConfig(velocity_source="odom"))


def test_model_whose_window_spec_does_not_fit():
    class Slow(FakeEstimator):
        spec = WindowSpec(rate_hz=100.0)

    with pytest.raises(ModelError, match="100 Hz.*200 Hz"):
        label_drive(drive(), Slow(), PathLabelConfig(velocity_source="odom"))


def test_cli_refuses_model_of_another_rate_and_data_of_another_rate(tmp_path, capsys, testdata):
    from stability_nav.estimator.checkpoint import load_checkpoint, save_checkpoint
    from stability_nav.estimator.runtime import default_weights_path

    ckpt = load_checkpoint(default_weights_path())
    spec = WindowSpec(rate_hz=100.0)  # an ensemble's members carry the spec too
    members = tuple(dataclasses.replace(m, spec=spec) for m in ckpt.members)
    save_checkpoint(tmp_path / "100hz.pt", dataclasses.replace(ckpt, spec=spec, members=members))
    snow = str(testdata / "borealtc" / "SNOW")
    base = [snow, "--velocity-source", "wheel", "--pose-source", "dead_reckoning", "--out", str(tmp_path / "o")]
    assert main(["label-path", *base, "--model", str(tmp_path / "100hz.pt"), "--resample"]) == 2
    assert main(["label-path", *base]) == 2  # 100 Hz IMU without --resample
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(line.startswith("ERROR: ") for line in err)
    assert "100.0 Hz" in err[0] and "--resample" in err[1]
    assert not (tmp_path / "o").exists()


def test_cli_output_checked_before_any_work(tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "labels.csv").write_text("old")
    assert main(["label-path", str(tmp_path / "missing.bag"), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "already holds label-path results" in err and "--overwrite" in err
    assert (out / "labels.csv").read_text() == "old"


# ---------------------------------------------------------------------------------------------- simulated


def test_simulated_drive_labelled_in_memory():
    from stability_nav.envs import MemorySink, RobotSim, WorldSpec
    from stability_nav.estimator import load_default
    from stability_nav.terrain import TERRAIN_CLASSES

    sink = MemorySink()
    world = WorldSpec(terrain=TERRAIN_CLASSES["pavement"], field_x_m=(-2.0, 10.0), field_y_m=(-3.0, 3.0))
    with RobotSim(world, sink=sink, seed=1) as sim:
        sim.settle(0.3)
        sim.command(1.0, 0.0)
        sim.advance(4.0)
    rec = sink.recording("sim")
    lab = label_drive(rec, load_default(num_threads=1), PathLabelConfig(velocity_source="odom", pose_source="odom"))
    c = lab.columns
    assert len(lab) >= 5 and np.isfinite(c["instability"]).all() and (0 <= c["instability"]).all()
    assert np.all(np.diff(c["x"]) > 0) and np.abs(c["y"]).max() < 0.3  # straight ahead along +x
    odom_x = np.interp(c["t_ns"], rec.odom.t_ns, rec.odom.position[:, 0])
    np.testing.assert_allclose(c["x"], odom_x, atol=1e-3)
    grid = build_grid([lab], GridConfig(resolution_m=0.5))
    assert np.nanmax(grid.layers["count"]) >= 2 and np.isfinite(grid.layers["instability_mean"]).any()


# ---------------------------------------------------------------------------------------------- Husky bag


@pytest.fixture(scope="module")
def husky_out(tmp_path_factory, testdata):
    out = tmp_path_factory.mktemp("husky") / "labels"
    args = [str(testdata / "rosbag" / "husky_outdoor_gps.bag"), "--gps-topic", "/fix"]
    args += ["--odom-topic", "/husky_velocity_controller/odom", "--resample", "--imu-to-body=-z,-x,y"]
    args += ["--footprint", "0.99,0.67", "--resolution", "0.5", "--out", str(out)]
    assert main(["label-path", *args]) == 0
    return out


def test_husky_bag_end_to_end(husky_out):
    from stability_nav.planners.costmap import StabilityCostmap

    table = read_labels(husky_out / "labels.parquet")
    csv = read_labels(husky_out / "labels.csv")
    assert 780 <= len(table["t_ns"]) <= 790 and list(table) == list(COLUMNS)
    np.testing.assert_allclose(csv["instability"], table["instability"], atol=1e-6)
    np.testing.assert_allclose(csv["lat"], table["lat"], atol=1e-9)
    assert np.nanmean(table["lat"]) == pytest.approx(42.3765, abs=2e-3)
    assert np.nanmean(table["speed"]) == pytest.approx(0.9, abs=0.1)
    assert ((table["instability"] >= 0) & (table["instability"] <= 1)).all()
    grid = Grid.load(husky_out / "grid.npz")
    assert {"count", "instability_mean", "instability_max", "speed_mean"} <= set(grid.layers)
    seen = grid.layers["count"] > 0
    assert 0.02 < seen.mean() < 0.5 and np.isnan(grid.layers["instability_mean"][~seen]).all()
    img, meta = read_map_server(husky_out / "nav2_costmap.yaml")
    np.testing.assert_array_equal(img, nav2_cost_values(grid.layers["instability_mean"]))
    assert meta["resolution"] == 0.5 and meta["origin"][:2] == list(grid.origin_m) and meta["mode"] == "raw"
    cm = StabilityCostmap.load(husky_out / "costmap.npz")
    np.testing.assert_array_equal(cm.instability[0], grid.layers["instability_mean"])
    assert (husky_out / "path.png").stat().st_size > 10_000


def test_husky_dataset_rows_and_patches(husky_out):
    rows = PathLabelDataset.from_folder(husky_out)
    pose, speed, label = rows[3]
    assert pose.shape == (3,) and speed.shape == () and label.shape == ()
    assert float(label) == pytest.approx(float(rows.columns["instability"][3]))
    patches = PathLabelDataset.from_folder(husky_out, mode="patches", patch_cells=5)
    patch, label = patches[3]
    assert patch.shape == (2, 5, 5) and float(patch[1, 2, 2]) >= 1  # the pose's own cell was driven over
    with pytest.raises(ConfigError, match="needs a grid"):
        PathLabelDataset(read_labels(husky_out / "labels.parquet"), mode="patches")


@pytest.mark.slow
def test_simulated_trial_bag_gets_c3_where_the_marker_was_seen(sim_bag, tmp_path):
    out = tmp_path / "labels"
    assert main(["label-path", str(sim_bag), "--velocity-source", "gps", "--out", str(out)]) == 0
    table = read_labels(out / "labels.parquet")
    has_c3 = np.isfinite(table["c3"])
    assert has_c3.any() and np.isfinite(table["instability"]).all()
    from stability_nav.estimator import load_default

    c3_max = load_default().c3_max
    np.testing.assert_allclose(table["c3_norm"][has_c3], table["c3"][has_c3] / c3_max, rtol=1e-6)
