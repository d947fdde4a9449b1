"""The label camera's renderer: the pixels of a plain mujoco.Renderer (shadows and reflections off) within one
grey level on the scene and SKY_TOLERANCE on the synthesised sky, the model left as it was, and an RGB view whose
BGR reverse is contiguous for cv2.imencode."""

from __future__ import annotations

import numpy as np
import pytest

from stability_nav.envs.trial import TrialConfig
from stability_nav.envs.world import CameraSpec
from stability_nav.errors import RenderError
from stability_nav.marker import MarkerSpec
from stability_nav.terrain import TERRAIN_CLASSES


def _sim(width: int, height: int, terrain: str = "dirt", run: int = 0):
    """A rendering RobotSim of one trial (marker 4 m ahead), or the test skipped where no GL backend works."""
    cfg = TrialConfig(
        terrain=TERRAIN_CLASSES[terrain],
        run=run,
        marker=MarkerSpec(distance_m=4.0),
        camera=CameraSpec(width=width, height=height),
    )
    try:
        return cfg.sim()
    except RenderError as err:
        pytest.skip(str(err))


def _depth_of_last_frame(renderer) -> np.ndarray:
    """(H, W) float32 depth buffer (0 where nothing was drawn, GL row order) of the renderer's last frame."""
    import mujoco

    h, w = renderer._gl_rgb.shape[:2]
    rgb, depth = np.empty((h, w, 3), np.uint8), np.empty((h, w), np.float32)
    renderer._make_current()
    mujoco.mjr_readPixels(rgb, depth, renderer._rect, renderer._mjr_context)
    return depth


def test_label_renderer_matches_a_plain_renderer_within_one_grey_level():
    import cv2
    import mujoco

    from stability_nav.envs.sensors import SKY_TOLERANCE

    sim = _sim(424, 240)
    sizes = sim.model.geom_size.copy()
    plain = mujoco.Renderer(sim.model, 240, 424)
    plain.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
    plain.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
    sim.command(1.5, 0.4)
    for _ in range(3):
        sim.advance(0.4)
        plain.update_scene(sim.data, camera="front_color", scene_option=sim._scene_opt)
        want, got = plain.render(), sim.frame_rgb()
        assert got.shape == want.shape == (240, 424, 3) and got.dtype == np.uint8
        diff = np.abs(want.astype(int) - got.astype(int)).max(axis=2)
        sky = cv2.flip(_depth_of_last_frame(sim._renderer), 0) <= 0  # nothing drawn: the synthesised sky
        assert 0.2 < sky.mean() < 0.8  # the view has sky and scene
        assert (diff[~sky] > 1).sum() <= 5  # the fine plane grid's single-pixel cracks, nothing else
        assert diff[sky].max() <= SKY_TOLERANCE
        assert got[:, :, ::-1].flags.c_contiguous  # BGR for imencode without a copy
    plain.close()
    sim.close()
    np.testing.assert_array_equal(sim.model.geom_size, sizes)  # the coarse planes live in the GL context only


def test_overlapped_camera_frames_equal_the_synchronous_ones_and_the_last_arrives_at_close():
    """RobotSim(overlap_camera=True) renders each frame at its stamp and hands it over one frame later: the same
    stamps and pixels as the synchronous path, the last frame delivered by close()."""
    from stability_nav.envs.sim import MemorySink

    cfg = TrialConfig(
        terrain=TERRAIN_CLASSES["dirt"], marker=MarkerSpec(distance_m=4.0), camera=CameraSpec(width=160, height=120)
    )
    frames = {}
    for overlap in (False, True):
        sink = MemorySink()
        try:
            sim = cfg.sim(sink, overlap_camera=overlap)
        except RenderError as err:
            pytest.skip(str(err))
        sim.command(1.0, 0.3)
        sim.advance(0.25)  # 15 frames at 60 Hz
        before_close = len(sink.images)
        sim.close()
        frames[overlap] = (before_close, list(sink.image_t), list(sink.images))
    (n_sync, t_sync, img_sync), (n_lap, t_lap, img_lap) = frames[False], frames[True]
    assert n_sync == 15 and n_lap == 14  # one frame still being drawn until close()
    assert t_lap == t_sync and img_lap == img_sync


def test_renderers_sharing_this_threads_gl_context_draw_what_renderers_with_their_own_draw():
    """Label renderers of two different trials on this thread's GL context, interleaved frame by frame and one
    closed half-way, give the pixels (bit for bit) of renderers with contexts of their own; the context
    outlives them."""
    from stability_nav.envs.sensors import LabelRenderer, thread_gl_context

    sims = [_sim(160, 120, terrain, run) for terrain, run in (("dirt", 0), ("grass", 1))]
    shared = thread_gl_context(160, 120)
    assert thread_gl_context(160, 120) is shared
    own = [LabelRenderer(s.model, 120, 160) for s in sims]
    borrowing = [LabelRenderer(s.model, 120, 160, gl_context=shared) for s in sims]
    for s in sims:
        s.command(1.5, 0.4)
    for step in range(4):
        for k in (0, 1) if step < 2 else (1,):  # the first trial ends after two frames, the second goes on
            sims[k].advance(0.2)
            _assert_same_frame(sims[k], borrowing[k], own[k])
        if step == 1:
            borrowing[0].close()
    # the next trial of a worker on the same context (the sky table comes from a renderer's first frame, so the
    # renderer it is compared with starts at the same frame)
    _assert_same_frame(
        sims[0], LabelRenderer(sims[0].model, 120, 160, gl_context=shared), LabelRenderer(sims[0].model, 120, 160)
    )
    for r in [borrowing[1], *own]:
        r.close()
    for s in sims:
        s.close()


def _assert_same_frame(sim, theirs, mine) -> None:
    for r in (mine, theirs):
        r.update_scene(sim.data, camera="front_color", scene_option=sim._scene_opt)
    np.testing.assert_array_equal(theirs.render(), mine.render())


def test_a_raw_frame_develops_to_the_rendered_image_on_another_thread():
    from concurrent.futures import ThreadPoolExecutor

    sim = _sim(160, 120)
    sim.command(1.0, 0.5)
    r = sim._renderer
    raws, images = [], []
    for _ in range(3):
        sim.advance(0.3)
        r.update_scene(sim.data, camera="front_color", scene_option=sim._scene_opt)
        images.append(np.ascontiguousarray(r.render()))
        r.begin()
        raws.append(r.finish_raw())  # each its own buffers: developed after the next frames were read back
    with ThreadPoolExecutor(1) as pool:
        developed = list(pool.map(lambda raw: np.ascontiguousarray(raw.develop()), raws))
    for want, got in zip(images, developed, strict=True):
        np.testing.assert_array_equal(got, want)
    assert not np.array_equal(images[0], images[-1])  # the camera moved
    sim.close()


def test_the_bgra_read_back_develops_to_the_rgb_and_depth_read_backs_image_bit_for_bit():
    """One BGRA read (alpha 0 where nothing was drawn) gives exactly the image of the RGB + depth reads it
    replaced, sky fill included, over frames with sky and ground."""
    import cv2
    import mujoco

    from stability_nav.envs.sensors import RawFrame

    sim = _sim(424, 240)
    r = sim._renderer
    sim.command(1.5, 0.4)
    for _ in range(3):
        sim.advance(0.4)
        r.update_scene(sim.data, sim._camera_id, sim._scene_opt)
        r.begin()
        raw = r.finish_raw()
        assert raw.gl_pixels.shape == (240, 424, 4) and raw.sky_mask is None
        h, w = 240, 424
        rgb, depth = np.empty((h, w, 3), np.uint8), np.empty((h, w), np.float32)
        r._make_current()
        mujoco.mjr_readPixels(rgb, depth, r._rect, r._mjr_context)
        sky = cv2.compare(depth, 0.0, cv2.CMP_LE)
        assert 0.2 < np.mean(sky > 0) < 0.8  # the view has sky and scene
        legacy = RawFrame(rgb, sky, raw.sky)
        np.testing.assert_array_equal(raw.develop(), legacy.develop())
    sim.close()
