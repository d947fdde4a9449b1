"""RobotSim: the command's acceleration limit, the 200 Hz IMU from the shared stepping, worlds without a
marker, cheap resets, and MemorySink -> Recording equal to what the bag reader returns."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from stability_nav.envs.sensors import ImuNoise
from stability_nav.envs.sim import MemorySink, RobotSim, wheel_targets
from stability_nav.envs.trial import TrialConfig, run_trial
from stability_nav.envs.world import WorldSpec
from stability_nav.errors import ConfigError
from stability_nav.estimator.labels.windows import WindowConfig, make_windows
from stability_nav.io.bag_writer import BagSink
from stability_nav.io.readers import read_recording
from stability_nav.io.trial_meta import TrialMeta
from stability_nav.marker import MarkerSpec
from stability_nav.robot import SCOUT2
from stability_nav.terrain import TERRAIN_CLASSES

WORLD = WorldSpec(terrain=TERRAIN_CLASSES["pavement"], field_x_m=(-3.0, 8.0), field_y_m=(-3.0, 3.0))
NO_NOISE = ImuNoise(gyro_std_radps=0.0, accel_std_mps2=0.0, gyro_bias_std_radps=0.0, accel_bias_std_mps2=0.0)


def test_command_ramps_at_the_acceleration_limit_and_clamps():
    sim = RobotSim(WORLD)
    sim.settle(0.3)
    dv = SCOUT2.max_linear_accel_mps2 * sim.dt
    sim.command(1.5)
    sim.command(1.5)  # a repeated command before stepping does not ramp twice
    assert sim.applied_speed_mps == pytest.approx(dv)
    n = sim.advance(0.5)
    sim.command(1.5)
    assert n == 300 and sim.applied_speed_mps == pytest.approx(min((n + 1) * dv, 1.5))
    sim.advance(1.5)
    assert sim.applied_speed_mps == 1.5 and sim.body_velocity[0][0] == pytest.approx(1.5, abs=0.05)
    sim.command(-1.5)
    assert sim.applied_speed_mps == pytest.approx(1.5 - dv)  # braking obeys the same ramp
    np.testing.assert_array_equal(wheel_targets(SCOUT2, 9.0, 9.0), wheel_targets(SCOUT2, 1.5, 0.5235))


def test_imu_is_the_200hz_mean_of_the_physics_substeps():
    sink = MemorySink()
    sim = RobotSim(WORLD, imu_noise=NO_NOISE, sink=sink, start_time_ns=10**9)
    sim.settle(0.2)
    sim.command(1.0, 0.3)
    g = sim.sensor_adr["imu_gyro"]
    raw = []
    for _ in range(600):
        sim.step()
        raw.append(sim.data.sensordata[g : g + 6].copy())
    a = sink.arrays()
    assert sim.sensor_every["imu"] == 3 and len(a["imu_t"]) == 200 and np.all(np.diff(a["imu_t"]) == 5_000_000)
    assert a["imu_t"][0] == 10**9 + 5_000_000 and sim.t_ns == 2 * 10**9 and sim.time_s == pytest.approx(1.0)
    means = np.asarray(raw).reshape(200, 3, 6).mean(axis=1)
    np.testing.assert_allclose(np.hstack([a["imu_gyro"], a["imu_accel"]]), means, rtol=0, atol=1e-12)
    assert len(a["odom_t"]) == 50 and len(a["gps_t"]) == 10 and not a["image_t"].size
    np.testing.assert_array_equal(sim.last_imu[0], a["imu_gyro"][-1])


def test_world_needs_no_marker():
    bare = RobotSim(WORLD).model
    board = RobotSim(WorldSpec(terrain=TERRAIN_CLASSES["pavement"], marker=MarkerSpec(distance_m=6.0))).model
    assert mujoco.mj_name2id(bare, mujoco.mjtObj.mjOBJ_BODY, "marker_board") == -1 and bare.ntex == board.ntex - 1
    assert board.body("marker_board").pos[0] == 6.0
    assert RobotSim(WORLD).heightfield.x0_m == -3.0  # the field is its own setting, not the marker's distance
    with pytest.raises(ConfigError, match="field_y_m"):
        WorldSpec(terrain=TERRAIN_CLASSES["pavement"], field_y_m=(1.0, -1.0))


def test_reset_with_the_seed_replays_the_same_drive():
    def drive(sim: RobotSim) -> np.ndarray:
        sim.sink = MemorySink()
        sim.settle(0.2)
        sim.command(1.0, -0.2)
        sim.advance(0.5)
        return np.asarray(sim.sink.imu_accel)

    sim = RobotSim(WORLD, seed=3, start_xy_m=(1.0, 0.5), start_yaw_rad=0.3)
    first = drive(sim)
    assert abs(sim.yaw_rad - 0.3) < 0.2 and sim.position_m[0] > 1.0
    sim.reset(seed=3)
    assert sim.n_steps == 0 and sim.applied_speed_mps == 0.0
    np.testing.assert_array_equal(drive(sim), first)
    assert not np.array_equal(drive(RobotSim(WORLD, seed=4, start_xy_m=(1.0, 0.5), start_yaw_rad=0.3)), first)


class _Tee:
    def __init__(self, *sinks):
        self.sinks = sinks

    def __getattr__(self, name):
        return lambda *args: [getattr(s, name)(*args) for s in self.sinks]


def test_memory_recording_equals_the_bag_reader_and_windows_like_it(tmp_path):
    cfg = TrialConfig(terrain=TERRAIN_CLASSES["grass"], render=False, marker=MarkerSpec(distance_m=4.0))
    mem, bag = MemorySink(), BagSink(tmp_path / "trial")
    run_trial(cfg, _Tee(mem, bag))
    bag.close()
    rec, ref = mem.recording(source="sim"), read_recording(tmp_path / "trial")
    for name, fields in {
        "imu": ("t_ns", "gyro", "accel", "orientation"),
        "odom": ("t_ns", "position", "linear"),
        "gps": ("t_ns", "lat_deg", "lon_deg", "alt_m"),
    }.items():
        for f in fields:
            np.testing.assert_array_equal(getattr(getattr(rec, name), f), getattr(getattr(ref, name), f), f"{name}.{f}")
    assert isinstance(rec.metadata, TrialMeta) and rec.metadata == {} and rec.images is None
    a, b = (make_windows(r, WindowConfig(stride=50), velocity_source="odom") for r in (rec, ref))
    np.testing.assert_array_equal(a.X, b.X)
    assert len(a) > 0


def test_reset_with_a_new_surface_equals_a_sim_built_on_it():
    rough = WorldSpec(terrain=TERRAIN_CLASSES["dirt_rocks"], field_x_m=(-3.0, 8.0), field_y_m=(-3.0, 3.0))
    other = RobotSim(rough, seed=9).heightfield

    def imu(sim: RobotSim) -> np.ndarray:
        sim.sink = MemorySink()
        sim.command(1.5)
        sim.advance(1.0)
        return np.asarray(sim.sink.imu_accel)

    reused = RobotSim(rough, seed=1)
    first = imu(reused)
    reused.reset(seed=1, heightfield=other)
    np.testing.assert_array_equal(imu(reused), imu(RobotSim(rough, seed=1, heightfield=other)))
    assert not np.array_equal(imu(RobotSim(rough, seed=1)), imu(RobotSim(rough, seed=1, heightfield=other)))
    assert first.shape == (200, 3)
    with pytest.raises(ConfigError, match="does not match the model's"):
        reused.reset(heightfield=RobotSim(WORLD).heightfield.__class__(other.heights_m[:-1], -3.0, -3.0, 0.05))


class _BatchSink:
    """Records the IMU only, in batches (``imu_batch``): the fast path of RobotSim."""

    streams = frozenset({"imu"})

    def __init__(self) -> None:
        self.batches: list[tuple] = []

    def imu_batch(self, t_ns, gyro, accel, quat_xyzw, lin_body) -> None:
        self.batches.append((t_ns, gyro, accel, quat_xyzw, lin_body))

    def rows(self) -> list[tuple]:
        return [tuple(part[i] for part in b) for b in self.batches for i in range(len(b[0]))]


class _MessageSink:
    """Records the IMU only, one message at a time, the velocity read off ``data`` at each: the obvious path."""

    streams = frozenset({"imu"})

    def __init__(self, sim: RobotSim) -> None:
        self.data, self.base = sim.data, sim.model.body("base_link").id
        self.messages: list[tuple] = []

    def imu(self, t_ns, gyro, accel, quat_xyzw) -> None:
        lin = self.data.xmat[self.base].reshape(3, 3).T @ self.data.qvel[0:3]
        self.messages.append((t_ns, gyro.copy(), accel.copy(), quat_xyzw.copy(), lin))


#: (v m/s, w rad/s, physics steps) per command: ramps, a stretch at rest, IMU periods split across calls, and more
#: samples at once than RobotSim holds back (IMU_BATCH).
COMMANDS = ((1.2, 0.3, 250), (1.2, 0.3, 100), (0.4, -0.5, 7), (-0.3, 0.0, 2), (0.0, 0.0, 61))


def _plain_loop(seed: int) -> tuple[np.ndarray, np.ndarray, list[tuple]]:
    """The drive of COMMANDS after 0.2 s of settling, stepped one ``mj_step`` at a time on a fresh RobotSim's model
    and data: the ramp and wheel targets per step, the IMU mean of 3 substeps and its noise drawn per sample from
    the generator the seed's ``SeedSequence`` spawns for it. Returns qpos, qvel and (step, gyro, accel, quat xyzw,
    body velocity) per sample."""
    from stability_nav.envs.sensors import ImuModel

    sim = RobotSim(WORLD, seed=seed)
    m, d, robot = sim.model, sim.data, sim.robot
    imu = ImuModel(ImuNoise(), np.random.default_rng(np.random.SeedSequence(seed).spawn(3)[1]))
    g, a, q = (sim.sensor_adr[n] for n in ("imu_gyro", "imu_accel", "imu_quat"))
    base = m.body("base_link").id
    for _ in range(120):  # settle(0.2) at rest
        mujoco.mj_step(m, d)
    dv, v_base, k, acc, samples = robot.max_linear_accel_mps2 * sim.dt, 0.0, 0, np.zeros(6), []
    for v, w, n in COMMANDS:
        for _ in range(n):
            v_cmd = v_base + min(max(v - v_base, -dv), dv)
            d.ctrl[:] = wheel_targets(robot, v_cmd, w)
            mujoco.mj_step(m, d)
            v_base, k = v_cmd, k + 1
            acc[:3] += d.sensordata[g : g + 3]
            acc[3:] += d.sensordata[a : a + 3]
            if k % 3 == 0:
                gyro, accel = imu.sample(acc[:3] / 3, acc[3:] / 3)
                acc[:] = 0.0
                lin = d.xmat[base].reshape(3, 3).T @ d.qvel[0:3]
                samples.append((k, gyro, accel, d.sensordata[[q + 1, q + 2, q + 3, q]], lin))
    return d.qpos.copy(), d.qvel.copy(), samples


@pytest.mark.parametrize("kind", ["batch", "message", "none"])
def test_stepping_equals_one_mj_step_at_a_time_bit_for_bit(kind):
    want_qpos, want_qvel, want = _plain_loop(seed=5)
    sim = RobotSim(WORLD, seed=5, start_time_ns=7)
    sink = {"batch": _BatchSink(), "message": _MessageSink(sim), "none": None}[kind]
    sim.sink = sink
    sim.settle(0.2)
    for v, w, n in COMMANDS:
        sim.command(v, w)
        sim.step(n)
    sim.flush()
    np.testing.assert_array_equal(sim.data.qpos, want_qpos)
    np.testing.assert_array_equal(sim.data.qvel, want_qvel)
    np.testing.assert_array_equal(np.concatenate(sim.last_imu), np.concatenate(want[-1][1:3]))
    if sink is None:
        return
    got = sink.rows() if kind == "batch" else sink.messages
    assert len(got) == len(want) == 140 and (kind != "batch" or len(sink.batches) > 1)
    for (t_ns, *values), (k, *ref) in zip(got, want, strict=True):
        assert t_ns == 7 + k * 1_000_000_000 // 600
        for x, y in zip(values, ref, strict=True):
            np.testing.assert_array_equal(x, y)


def test_samples_held_for_no_sink_go_nowhere_when_a_sink_comes():
    sim = RobotSim(WORLD, seed=2)
    sim.command(0.5)
    sim.step(30)  # 10 samples held for no sink
    sim.sink = sink = MemorySink()  # one message at a time from here on
    sim.step(30)
    assert len(sink.imu_t) == 10 and sink.imu_t[0] == 33 * 1_000_000_000 // 600
    batch = _BatchSink()
    sim.sink = batch
    sim.step(3)
    assert not batch.batches  # held until a flush
    sim.reset()
    assert len(batch.rows()) == 1 and sim.last_imu is None
