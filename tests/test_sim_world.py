"""The simulator core without ROS: K observers of one physics state, DCS distractions,
reproducibility, bad input."""

from __future__ import annotations

import copy

import cv2
import mujoco
import numpy as np
import pytest

from vibr_sim import skybox
from vibr_sim.curriculum import DOMAINS
from vibr_sim.distractions import VideoPlayback
from vibr_sim.observers import ObserverSpec
from vibr_sim.tasks import TASKS
from vibr_sim.world import ActionError, World


def _run(world: World, steps: int, seed: int = 0, reset_seed: int | None = None) -> list[list[np.ndarray]]:
    rng = np.random.default_rng(seed)
    frames = [world.reset(seed=reset_seed).images]
    for _ in range(steps):
        frames.append(world.step(rng.uniform(world.action_low, world.action_high)).images)
    return frames


@pytest.fixture(scope="module")
def cartpole_c0_c2():
    with World("cartpole_swingup", ["C0", "C2"]) as world:
        yield world


def test_world_contract_attributes(cartpole_c0_c2: World) -> None:
    w = cartpole_c0_c2
    assert w.task == "cartpole_swingup" and w.action_repeat == TASKS["cartpole_swingup"].action_repeat == 8
    assert w.action_dim == 1 and w.num_views == 2
    np.testing.assert_array_equal(w.action_low, [-1.0])
    np.testing.assert_array_equal(w.action_high, [1.0])
    assert w.observer_names == ["C0-train-cam0-seed1", "C2-train-cam0-seed2"]
    step = w.reset()
    assert step.first and not step.last and step.step_index == 0 and step.reward == 0.0 and step.discount == 1.0
    assert len(step.images) == 2
    for image in step.images:
        assert image.shape == (84, 84, 3) and image.dtype == np.uint8 and image.flags.c_contiguous
    assert step.joint_names == ["slider", "hinge_1"]
    physics = w._env.physics
    np.testing.assert_allclose(step.joint_positions, physics.data.qpos)
    np.testing.assert_allclose(step.joint_velocities, physics.data.qvel)


def test_pose_renders_the_joints_where_they_are_put() -> None:
    with World("cartpole_swingup", ["C0"], 48) as world:
        with pytest.raises(RuntimeError, match="reset"):
            world.pose({"hinge_1": 0.0})
        world.reset(seed=0)
        upright = world.pose({"slider": 0.0, "hinge_1": 0.0})
        tilted = world.pose({"slider": 0.0, "hinge_1": np.deg2rad(5.0)})
        np.testing.assert_allclose(tilted.joint_positions, [0.0, np.deg2rad(5.0)])
        np.testing.assert_array_equal(tilted.joint_velocities, [0.0, 0.0])
        assert not np.array_equal(upright.images[0], tilted.images[0])
        np.testing.assert_array_equal(world.pose({"hinge_1": 0.0}).images[0], upright.images[0])  # slider stayed
        with pytest.raises(ValueError, match="unknown joints \\['elbow'\\]"):
            world.pose({"elbow": 1.0})


def test_two_c0_observers_on_one_camera_give_identical_images() -> None:
    with World("walker_walk", [ObserverSpec("C0", seed=1), ObserverSpec("C0", seed=9)]) as world:
        for views in _run(world, 5):
            np.testing.assert_array_equal(views[0], views[1])


def test_two_c2_observers_with_different_seeds_see_the_same_state_differently() -> None:
    with World("cartpole_swingup", [ObserverSpec("C2", seed=1), ObserverSpec("C2", seed=2)]) as world:
        for views in _run(world, 5):
            assert np.abs(views[0].astype(int) - views[1].astype(int)).mean() > 5.0


def test_same_seed_gives_the_same_images_again() -> None:
    observers = ["C0", "C2", "C4"]
    with World("finger_spin", observers, seed=3) as a:
        first = _run(a, 6)
        again = _run(a, 6, reset_seed=1234)
        repeat = _run(a, 6, reset_seed=1234)
    with World("finger_spin", observers, seed=3) as b:
        second = _run(b, 6)
    for x, y in zip(first, second):
        for u, v in zip(x, y):
            np.testing.assert_array_equal(u, v)
    for x, y in zip(again, repeat):
        for u, v in zip(x, y):
            np.testing.assert_array_equal(u, v)
    assert any(np.any(u != v) for x, y in zip(first, again) for u, v in zip(x, y))


def test_distractions_change_every_step(cartpole_c0_c2: World) -> None:
    """Between every two steps the C2 view changes where the C0 view of the same state does not:
    there only the distractions (background video, colours, camera) can have moved it."""
    frames = _run(cartpole_c0_c2, 8)
    observer = cartpole_c0_c2._observers[1]
    assert observer.background is not None and observer.colours is not None and observer.camera is not None
    for before, after in zip(frames[1:], frames[2:]):
        still = np.all(before[0] == after[0], axis=-1)  # pixels the cart's motion left alone in C0
        assert still.mean() > 0.5
        change = np.abs(after[1].astype(int) - before[1].astype(int)).max(axis=-1)
        assert change[still].mean() > 1.0


def test_nothing_leaks_between_observers() -> None:
    """A C0 view is the same whether or not a distracted observer rendered just before it,
    and the model and data are as the physics left them after a step."""
    with World("cheetah_run", ["C0"], seed=5) as alone, World("cheetah_run", ["C4", "C0"], seed=5) as after:
        model = after._scene.model
        rgba = model.mat_rgba.copy()
        for views_alone, views_after in zip(_run(alone, 4), _run(after, 4)):
            np.testing.assert_array_equal(views_alone[0], views_after[1])
            np.testing.assert_array_equal(model.mat_rgba, rgba)
        data = after._scene.data
        cam_xpos = data.cam_xpos.copy()
        mujoco.mj_kinematics(model, data)
        mujoco.mj_camlight(model, data)
        np.testing.assert_allclose(data.cam_xpos, cam_xpos)


def test_colours_stay_within_their_alpha_box() -> None:
    with World("ball_in_cup_catch", ["C4"]) as world:
        observer = world._observers[0]
        original = world._scene.model.mat_rgba[:, :3].copy()
        alpha = DOMAINS["C4"].color_alpha
        world.reset()
        seen = []
        for _ in range(200):
            observer.step()  # the walk alone; the physics is not needed for it
            rgb = observer.colours.rgb
            seen.append(rgb.copy())
            assert np.all(rgb >= np.clip(original - alpha, 0, 1) - 1e-12)
            assert np.all(rgb <= np.clip(original + alpha, 0, 1) + 1e-12)
        assert np.ptp(np.array(seen), axis=0).max() > 0.01  # it does walk


@pytest.mark.parametrize("task, camera", [("cartpole_swingup", 0), ("walker_walk", 0), ("reacher_easy", 0)])
def test_camera_stays_within_its_bounds(task: str, camera: int) -> None:
    with World(task, [ObserverSpec("C4", camera=camera)]) as world:
        observer = world._observers[0]
        world.reset()
        walk = observer.camera
        b = walk.bounds
        alpha = DOMAINS["C4"].camera_alpha
        assert b.roll == pytest.approx((-np.pi / 2 * alpha, np.pi / 2 * alpha))
        if TASKS[task].camera_upper_half:
            assert b.polar[1] <= np.pi / 2 + 1e-12
        radii = []
        for _ in range(300):
            observer.step()
            assert b.contains(walk.radius, walk.azimuth, walk.polar, walk.roll)
            pos, mat = observer._pose
            np.testing.assert_allclose(mat @ mat.T, np.eye(3), atol=1e-3)
            centre = walk._target if walk.fixed else world._scene.data.subtree_com[1]
            if walk.fixed:
                radii.append(np.linalg.norm(pos))
            else:
                radii.append(np.linalg.norm(pos - centre))
            assert b.radius[0] - 1e-9 <= radii[-1] <= b.radius[1] + 1e-9
        assert np.ptp(radii) > 0.0


def _segmentation(world: World, camera_id: int) -> np.ndarray:
    """Geom id per pixel (-1 for none) from MuJoCo's segmentation render of the current pose."""
    r = world._renderer
    flags = r._scene.flags
    flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = 1
    try:
        seg, _ = r.render(world._scene.data, camera_id, skybox=False)
    finally:
        flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = 0
    ids = seg[..., 0].astype(int) + 256 * seg[..., 1].astype(int) + 65536 * seg[..., 2].astype(int)
    geoms = r._scene.geoms
    lookup = np.array([-1] + [geoms[i].objid if geoms[i].objtype == mujoco.mjtObj.mjOBJ_GEOM else -2
                              for i in range(r._scene.ngeom)])
    return lookup[ids]


@pytest.mark.parametrize("task", ["cartpole_swingup", "reacher_easy", "finger_spin", "walker_walk"])
def test_background_goes_exactly_where_sky_and_floor_show(task: str) -> None:
    """The sky/floor masks of the observer's render (floor translucent, no skybox) equal
    MuJoCo's segmentation, also for a moved camera; the segmentation pass also draws planes
    seen from behind, which the colour pass leaves out, so those pixels are not compared."""
    with World(task, ["C4"]) as world:
        observer = world._observers[0]
        scene = world._scene
        world.reset()
        for _ in range(5):
            world.step(np.zeros(world.action_dim))
        data, model = scene.data, scene.model
        data.cam_xpos[observer.camera_id], mat = observer._pose
        data.cam_xmat[observer.camera_id] = mat.reshape(-1)
        opaque = model.mat_rgba[scene.floor_material, 3]
        model.mat_rgba[scene.floor_material, 3] = scene.floor_alpha
        _, raw = world._renderer.render(data, observer.camera_id, skybox=False, with_depth=True)
        sky, floor = world._renderer.background_masks(raw.copy(), scene.floor_geoms, data)
        model.mat_rgba[scene.floor_material, 3] = opaque
        truth = _segmentation(world, observer.camera_id)
        on_floor = np.isin(truth, scene.floor_geoms)
        cam = data.cam_xpos[observer.camera_id]
        behind = [g for g in range(model.ngeom) if int(model.geom_type[g]) == int(mujoco.mjtGeom.mjGEOM_PLANE)
                  and data.geom_xmat[g].reshape(3, 3)[:, 2] @ (cam - data.geom_xpos[g]) < 0]
        compared = ~np.isin(truth, behind)
        if scene.floor_alpha < 1.0:
            assert on_floor.sum() > 100
            # Objects touching the floor may share a few boundary pixels with it.
            assert (floor != on_floor)[compared].sum() <= 3
            assert (sky != (truth == -1))[compared].sum() <= 3
        else:  # an opaque floor (walker) hides the skybox: only the sky shows it
            assert not floor.any()
            assert np.array_equal(sky, truth == -1)


def test_background_plays_forward_then_backward_in_the_world() -> None:
    with World("cartpole_swingup", ["C1"]) as world:
        world.reset(seed=11)
        playback = world._observers[0].background
        n = len(playback.frames)
        indices = [playback.index]
        for _ in range(2 * n // world.action_repeat + 5):
            world.step([0.0])
            indices.append(playback.index)
        steps = np.diff(indices)
        assert np.abs(steps).max() <= world.action_repeat  # one frame per control step
        assert (steps > 0).any() and (steps < 0).any()
        assert min(indices) <= world.action_repeat and max(indices) >= n - 1 - world.action_repeat
        shown = world.step([0.0]).images[0]
        assert shown.shape == (84, 84, 3)


def test_episode_ends_and_the_next_starts_by_itself() -> None:
    with World("cartpole_swingup", ["C0"], image_size=16) as world:
        world.reset()
        steps = 0
        while True:
            s = world.step([0.5])
            steps += 1
            if s.last:
                break
        assert steps == 1000 // 8 + (1000 % 8 > 0)  # 10 s at 0.01 s, action repeat 8
        assert s.discount == 1.0 and s.episode_index == 0
        nxt = world.step([0.5])
        assert nxt.first and nxt.step_index == 0 and nxt.episode_index == 1 and nxt.reward == 0.0


def test_actions_are_clipped_and_bad_actions_refused() -> None:
    with World("reacher_easy", ["C0"], image_size=16) as world:
        world.reset()
        np.testing.assert_array_equal(world.check_action([5.0, -7.0]), [1.0, -1.0])
        with pytest.raises(ActionError) as length:
            world.step([0.1])
        assert length.value.kind == "length" and "takes 2" in str(length.value)
        for bad in ([np.nan, 0.0], [0.0, np.inf]):
            with pytest.raises(ActionError) as nonfinite:
                world.step(bad)
            assert nonfinite.value.kind == "nonfinite"
        assert world.step([5.0, -7.0]).step_index == 1  # refused actions did not step


def test_unknown_names_list_the_valid_choices(tmp_path) -> None:
    with pytest.raises(ValueError, match="valid tasks: cartpole_swingup, walker_walk"):
        World("cartpole_bogus", ["C0"])  # (cartpole_balance is a task: dm_control's suite has it)
    with pytest.raises(ValueError, match="valid domains: C0, C1, C2, C3, C4"):
        World("cartpole_swingup", ["C9"])
    with pytest.raises(ValueError, match="valid splits: train, eval"):
        World("cartpole_swingup", ["C2-test"])
    with pytest.raises(ValueError, match=r"valid cameras: 0 \(fixed\), 1 \(lookatcart\)"):
        World("cartpole_swingup", [ObserverSpec("C0", camera=4)])
    with pytest.raises(ValueError, match="does not exist"):
        World("cartpole_swingup", ["C2"], background_dir=str(tmp_path / "missing"))
    with pytest.raises(ValueError, match="valid render qualities|valid qualities"):
        World("cartpole_swingup", ["C0"], quality="ultra")


def test_reset_can_change_domains_and_split() -> None:
    with World("cartpole_swingup", ["C0", "C0"], image_size=32) as world:
        world.reset(domains=["C1", "C3"], split="eval")
        assert world.step([0.0]).images[1].std() > 1.0
        assert world.observer_names == ["C1-eval-cam0-seed1", "C3-eval-cam0-seed2"]
        with pytest.raises(ValueError, match="valid domains"):
            world.reset(domains=["C1", "C7"])
        assert world.observer_names == ["C1-eval-cam0-seed1", "C3-eval-cam0-seed2"]  # unchanged
        with pytest.raises(ValueError, match="3 domains for 2 observers"):
            world.reset(domains=["C1", "C2", "C3"])


@pytest.mark.parametrize("quality", ["fast", "standard"])
def test_a_reset_to_another_image_size_renders_what_a_world_of_that_size_does(quality: str) -> None:
    """What a learner gets from a simulator started at 84 px once it asks for its own 64 px:
    the pixels its own simulators render, not 84 px shrunk; and back again."""
    def episode(world: World, seed: int, **size) -> list[np.ndarray]:
        steps = [world.reset(seed=seed, **size)] + [world.step([0.3]) for _ in range(3)]
        return [np.stack(s.images) for s in steps]

    with World("cartpole_swingup", ["C0", "C4"], image_size=84, quality=quality) as world, \
            World("cartpole_swingup", ["C0", "C4"], image_size=64, quality=quality) as small, \
            World("cartpole_swingup", ["C0", "C4"], image_size=84, quality=quality) as large:
        episode(world, 3)
        resized = episode(world, 7, image_size=64)
        assert world.image_size == (64, 64) and resized[0].shape == (2, 64, 64, 3)
        assert all(np.array_equal(a, b) for a, b in zip(resized, episode(small, 7)))
        assert all(np.array_equal(a, b) for a, b in zip(episode(world, 9), episode(small, 9)))  # it stays
        back = episode(world, 11, image_size=84)
        assert all(np.array_equal(a, b) for a, b in zip(back, episode(large, 11)))
        assert [c.width for c in world.camera_intrinsics] == [84, 84]
        with pytest.raises(ValueError, match="positive"):
            world.reset(image_size=-2)


def test_observer_names_parse_back() -> None:
    spec = ObserverSpec("C3", "eval", 1, 7)
    assert ObserverSpec.parse(spec.name) == spec
    assert ObserverSpec.parse("C2") == ObserverSpec("C2", "train", 0, 1)
    assert ObserverSpec.parse("C2-camlookatcart") == ObserverSpec("C2", "train", "lookatcart", 1)


@pytest.mark.parametrize("task", sorted(TASKS))
def test_every_task_renders_every_domain(task: str) -> None:
    with World(task, list(DOMAINS), image_size=48) as world:
        views = _run(world, 2)[-1]
        assert all(v.shape == (48, 48, 3) for v in views)
        assert all(v.std() > 1.0 for v in views)


def test_standard_and_fast_quality_differ_slightly() -> None:
    with World("walker_walk", ["C0"], quality="standard") as standard, World("walker_walk", ["C0"]) as fast:
        for s, f in zip(_run(standard, 3), _run(fast, 3)):
            diff = np.abs(s[0].astype(int) - f[0].astype(int))
            assert 0.0 < diff.mean() < 25.0


@pytest.mark.parametrize(("size", "expected_map"), [(64, 512), (84, 1024)])
def test_standard_quality_scales_the_shadow_map_and_keeps_dmc_pixels(
        size: int, expected_map: int, monkeypatch: pytest.MonkeyPatch) -> None:
    """The scaled shadow map changes only shadow-edge pixels of DMC's look (its 2048 map)."""
    from vibr_sim import rendering

    with World("cartpole_swingup", ["C0", "C0"], image_size=size, quality="standard") as scaled:
        assert int(scaled._env.physics.model.vis.quality.shadowsize) == expected_map
        frames = _run(scaled, 6)
    monkeypatch.setattr(rendering, "shadow_map_size", lambda model_size, height, width: model_size)
    with World("cartpole_swingup", ["C0", "C0"], image_size=size, quality="standard") as dmc:
        assert int(dmc._env.physics.model.vis.quality.shadowsize) == 2048
        reference = _run(dmc, 6)
    diff = np.abs(np.stack([v for step in frames for v in step]).astype(int)
                  - np.stack([v for step in reference for v in step]).astype(int))
    changed = (diff.max(-1) > 0).mean()
    assert 0.0 < changed < 1e-3  # shadows are drawn, and only their edges move
    assert diff.mean() < 0.05


def test_compositing_replaces_the_sky_and_adds_the_skybox_through_the_floor() -> None:
    from vibr_sim.observers import _composite

    rng = np.random.default_rng(0)
    image = rng.integers(0, 100, (20, 30, 3), dtype=np.uint8)  # the translucent floor over black
    background = rng.integers(0, 256, (20, 30, 3), dtype=np.uint8)
    sky = np.zeros((20, 30), bool)
    sky[:5] = True
    floor = np.zeros((20, 30), bool)
    floor[15:] = True
    out = image.copy()
    _composite(out, background, sky, floor, 0.3)
    np.testing.assert_array_equal(out[sky], background[sky])
    np.testing.assert_array_equal(out[5:15], image[5:15])
    expected = np.minimum(image[floor].astype(float) + 0.49 * background[floor].astype(float), 255)
    assert np.abs(out[floor].astype(float) - expected).max() <= 1.0


@pytest.mark.parametrize("quality", ["fast", "standard"])
def test_background_video_shows_in_both_qualities(quality: str) -> None:
    with World("cartpole_swingup", ["C1"], quality=quality) as world:
        world.reset(seed=4)
        for _ in range(2):
            image = world.step([0.0]).images[0]
        sky = skybox.sample(world._observers[0].background.frame, world._scene.renderer.view_directions())
        same = np.all(image == sky, axis=-1).mean()
        assert 0.3 < same < 0.95  # the sky shows the video's skybox exactly; cart, rails, floor do not


def test_one_agent_step_advances_the_distractions_by_every_control_step() -> None:
    """DCS moves colours, camera and video on each control step of the action repeat and the
    view is rendered once at its end: one agent step of cartpole (repeat 8) is 8 walk steps."""
    with World("cartpole_swingup", ["C4"]) as world:  # camera 0 is fixed: its walk ignores the physics
        world.reset(seed=3)
        observer = world._observers[0]
        colours, camera, video = (copy.deepcopy(x) for x in (observer.colours, observer.camera, observer.background))
        once = copy.deepcopy(observer.colours)
        once.step()
        task_pose = observer._task_camera()
        world.step([0.0])
        for _ in range(world.action_repeat):
            colours.step()
            video.step()
            pose = camera.step(*task_pose)
        np.testing.assert_array_equal(observer.colours.rgb, colours.rgb)
        assert observer.background.index == video.index
        np.testing.assert_allclose(observer._pose[0], pose[0])
        np.testing.assert_allclose(observer._pose[1], pose[1])
        assert np.abs(observer.colours.rgb - once.rgb).max() > 1e-4  # not where a single step puts it


def _hold_video(observer) -> None:
    """Replaces the observer's video by its current frame alone (a clip that cannot move)."""
    frames = observer.background.frames
    observer.background = VideoPlayback(frames[observer.background.index:][:1], np.random.default_rng(0))


def test_the_background_moves_with_the_camera_even_when_the_video_is_held() -> None:
    """On the skybox (DCS), the background turns in the image as the camera walks; pasted in
    screen space it would stay put while the frame is held."""
    with World("cartpole_swingup", ["C2", "C1"]) as world:  # C2: camera walk; C1: fixed camera
        world.reset(seed=5)
        for observer in world._observers:
            _hold_video(observer)
        before = world.step([0.0]).images
        after = world.step([0.0]).images
        sky_rows = slice(0, 12)  # above the cart and rails in cartpole's views
        moving = np.abs(before[0][sky_rows].astype(int) - after[0][sky_rows].astype(int)).mean()
        still = np.abs(before[1][sky_rows].astype(int) - after[1][sky_rows].astype(int)).mean()
        assert still == 0.0
        assert moving > 1.0


def _upload_as_dcs(renderer, frame: np.ndarray) -> None:
    """DCS's own way (``background.py``: ``_reset_background``, ``size_and_flatten``,
    ``_apply``): the sky texture's height set to 800, the frame resized to that height and the
    texture's width (bilinear in floats, no antialiasing, truncated to uint8: cv2 standing in
    for ``tf.image.resize``), written at the texture's address and uploaded."""
    model = renderer._model
    sky = 0  # DCS's SKY_TEXTURE_INDEX
    assert int(model.tex_type[sky]) == int(mujoco.mjtTexture.mjTEXTURE_SKYBOX)
    model.tex_height[sky] = 800
    height, width, address = int(model.tex_height[sky]), int(model.tex_width[sky]), int(model.tex_adr[sky])
    resized = cv2.resize(frame.astype(np.float32), (width, height), interpolation=cv2.INTER_LINEAR)
    model.tex_data[address:address + height * width * 3] = resized.astype(np.uint8).reshape(-1)
    renderer.make_current()
    mujoco.mjr_uploadTexture(model, renderer._context, sky)


def _restore_sky(renderer, saved: tuple[int, np.ndarray]) -> None:
    model = renderer._model
    model.tex_height[0], model.tex_data[:] = saved
    renderer.make_current()
    mujoco.mjr_uploadTexture(model, renderer._context, 0)


def test_the_composited_background_matches_dcs_own_skybox_upload() -> None:
    """The cheap path (the frame sampled along each pixel's ray, the floor's share of the sky
    added) against DCS's: the video's frame at DAVIS's 480p size uploaded as DCS uploads it
    (texture height 800, the frame squashed to 800 x 800, the one face repeated on all six),
    rendered with the observer's colours, camera pose and translucent floor. The sky shows
    through the floor by (1 - alpha)^2."""
    with World("cartpole_swingup", ["C2"]) as world:
        world.reset(seed=2)
        observer = world._observers[0]
        scene = world._scene
        model, data, renderer = scene.model, scene.data, scene.renderer
        sky_texture = (int(model.tex_height[0]), model.tex_data.copy())
        errors, through = [], []
        for _ in range(3):
            ours = world.step([0.5]).images[0]
            frame = scene.backgrounds.frames(observer.video, 480, 854)[observer.background.index]
            saved_rgba, saved_pos, saved_mat = model.mat_rgba.copy(), data.cam_xpos.copy(), data.cam_xmat.copy()
            model.mat_rgba[:, :3] = observer.colours.rgb
            model.mat_rgba[scene.floor_material, 3] = scene.floor_alpha
            data.cam_xpos[observer.camera_id] = observer._pose[0]
            data.cam_xmat[observer.camera_id] = observer._pose[1].reshape(-1)
            try:
                _upload_as_dcs(renderer, frame)
                dcs, _ = renderer.render(data, observer.camera_id, skybox=True)
                floor_over_black, depth = renderer.render(data, observer.camera_id, skybox=False, with_depth=True)
                sky, floor = renderer.background_masks(depth.copy(), scene.floor_geoms, data)
                sampled = skybox.sample(observer.background.frame, renderer.view_directions())
            finally:
                _restore_sky(renderer, sky_texture)
                model.mat_rgba[:], data.cam_xpos[:], data.cam_xmat[:] = saved_rgba, saved_pos, saved_mat
            errors.append(np.abs(dcs.astype(int) - ours.astype(int)))
            assert sky.sum() > 500 and floor.sum() > 500  # both show in cartpole's view
            unsaturated = (dcs[floor] < 250).ravel()
            shown = dcs[floor].astype(float).ravel() - floor_over_black[floor].astype(float).ravel()
            behind = sampled[floor].astype(float).ravel()
            through.append((behind[unsaturated] @ shown[unsaturated]) / (behind[unsaturated] @ behind[unsaturated]))
        error = np.stack(errors)
        assert error.mean() < 1.0, error.mean()
        assert np.percentile(error, 99) <= 4, np.percentile(error, 99)
        assert np.allclose(through, (1.0 - scene.floor_alpha) ** 2, atol=0.01), through


def test_the_renderers_skybox_upload_is_dcs_own() -> None:
    """``ViewRenderer.upload_skybox`` of ``skybox.texture`` (the benchmark's reference) renders
    what DCS's upload renders, and ``upload_skybox(None)`` gives back the model's own sky."""
    with World("walker_walk", ["C1"]) as world:
        world.reset(seed=1)
        observer, scene = world._observers[0], world._scene
        model, data, renderer = scene.model, scene.data, scene.renderer
        frame = scene.backgrounds.frames(observer.video, 480, 854)[0]
        plain, _ = renderer.render(data, observer.camera_id)
        sky_texture = (int(model.tex_height[0]), model.tex_data.copy())
        try:
            _upload_as_dcs(renderer, frame)
            dcs, _ = renderer.render(data, observer.camera_id)
        finally:
            _restore_sky(renderer, sky_texture)
        renderer.upload_skybox(skybox.texture(frame))
        ours, _ = renderer.render(data, observer.camera_id)
        renderer.upload_skybox(None)
        np.testing.assert_array_equal(ours, dcs)
        assert np.abs(dcs.astype(int) - plain.astype(int)).mean() > 5.0  # the frame shows
        np.testing.assert_array_equal(renderer.render(data, observer.camera_id)[0], plain)


def test_the_world_names_each_action_entry_by_the_actuator_it_drives():
    """dm_control's action vector is the model's actuators in order: what a controller's joints
    are matched against by name on the robot (the policy's metadata carries these)."""
    for task, names in (("cartpole_swingup", ["slide"]),
                        ("walker_walk", ["right_hip", "right_knee", "right_ankle", "left_hip", "left_knee",
                                         "left_ankle"])):
        with World(task, ["C0"], image_size=16) as world:
            assert world.actuator_names == names and len(names) == world.action_dim
