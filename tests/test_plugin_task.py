"""Tasks beyond the six DCS tasks, without ROS: a plug-in task (a tiny MJCF with two named cameras
and no skybox, made by the test, as ``file.py:factory`` and ``package.module:factory``) seen by
observers that name its cameras, through the curriculum, with the intrinsics a camera_info
carries; dm_control suite tasks by ``domain_task``; and every bad plug-in as one clear error."""

from __future__ import annotations

import math
import sys

import numpy as np
import pytest

from tests.plugin_rig import write_plugin
from vibr_sim.cameras import intrinsics
from vibr_sim.tasks import TASKS, TaskError, TaskSettings, task_settings
from vibr_sim.world import World


@pytest.fixture(scope="module")
def plugin(tmp_path_factory) -> str:
    """The tiny rig's file; its entry point is ``<file>:make``."""
    return str(write_plugin(tmp_path_factory.mktemp("plugin")))


def _run(world: World, steps: int, seed: int) -> list[list[np.ndarray]]:
    frames = [world.reset(seed=seed).images]
    for t in range(steps):
        frames.append(world.step([math.sin(t)]).images)
    return frames


def test_a_plug_in_file_runs_its_task_seen_by_observers_that_name_its_cameras(plugin) -> None:
    with World(f"{plugin}:make", ["C0-camfront_left", "C2-camtop", "C0-camtop"], image_size=48, seed=3) as world:
        assert world.camera_names == ["front_left", "top", "top"]
        assert world.observer_names == ["C0-train-camfront_left-seed1", "C2-train-camtop-seed2",
                                        "C0-train-camtop-seed3"]
        assert (world.action_repeat, world.control_timestep, world.joint_names) == (2, 0.02, ["slide_x"])
        assert world.settings == TaskSettings(2, 0.3, True, "puck")
        assert world._scene.agent_body == 1  # the body named by camera_body
        frames = _run(world, 6, seed=5)
        step = world.step([0.0])
        assert 0.0 <= step.reward <= 2.0  # the factory's reward, summed over the action repeat
        frames.append(step.images)
        again = _run(world, 6, seed=5)
    for a, b in zip(frames, again):  # the same seed replays the same images
        assert all(np.array_equal(x, y) for x, y in zip(a, b))
    first, last = frames[0], frames[-2]
    assert not np.array_equal(first[0], first[2])  # two cameras of the model, two pictures
    # The model has no skybox: C0 leaves the empty sky black, C2 puts its background video there
    # (and through the translucent floor) and walks the colours and the camera at every step.
    assert first[2][0, 0].max() < 30 and first[1][0, 0].max() > 30
    assert not np.array_equal(first[1], last[1])
    assert np.abs(first[1].astype(int) - first[2].astype(int)).mean() > 10


def test_a_plug_in_package_imports_from_the_current_directory_and_its_settings_default(tmp_path,
                                                                                       monkeypatch) -> None:
    write_plugin(tmp_path / "rig_pkg", "task.py")
    (tmp_path / "rig_pkg" / "__init__.py").write_text("")
    monkeypatch.chdir(tmp_path)
    monkeypatch.delitem(sys.modules, "rig_pkg", raising=False)
    monkeypatch.delitem(sys.modules, "rig_pkg.task", raising=False)
    with World("rig_pkg.task:make_defaults", ["C1-camtop"], image_size=32) as world:
        assert world.settings == TaskSettings()  # an Environment alone takes the defaults
        assert world.action_repeat == 4 and world.camera_names == ["top"]
        assert world.step([1.0]).first and world.step([1.0]).step_index == 1
    assert task_settings("rig_pkg.task:make").action_repeat == 2


def test_camera_info_is_the_pinhole_of_the_cameras_fovy_and_projects_where_mujoco_draws(plugin) -> None:
    """fy = (h/2) / tan(fovy/2) = fx, the principal point at the image centre; the puck's centre
    projected with K from each camera's pose lands on the puck MuJoCo draws (a wide image, so a
    wrong aspect, or a principal point half a pixel off, shows)."""
    with World(f"{plugin}:make", ["C0-camfront_left", "C0-camtop"], image_size=(180, 320)) as world:
        infos = world.camera_intrinsics
        for info, fovy in zip(infos, (50.0, 70.0)):
            assert info.fy == pytest.approx(90.0 / math.tan(math.radians(fovy) / 2)) and info.fx == info.fy
            assert (info.width, info.height, info.cx, info.cy) == (320, 180, 159.5, 89.5)
            assert info.k == [info.fx, 0, info.cx, 0, info.fy, info.cy, 0, 0, 1]
            assert info.p == [info.fx, 0, info.cx, 0, 0, info.fy, info.cy, 0, 0, 0, 1, 0]
            assert info.d == [0.0] * 5 and info.r == [1, 0, 0, 0, 1, 0, 0, 0, 1]
        world.reset(seed=0)
        step = world.pose({"slide_x": 0.25})
        data = world._scene.data
        puck = data.xpos[1]
        for view, info in enumerate(infos):
            cam = world._observers[view].camera_id
            local = data.cam_xmat[cam].reshape(3, 3).T @ (puck - data.cam_xpos[cam])
            x, y, z = local[0], -local[1], -local[2]  # MuJoCo's camera (-z ahead, y up) -> optical frame
            u, v = info.fx * x / z + info.cx, info.fy * y / z + info.cy
            image = step.images[view].astype(int)
            red = (image[..., 0] > 150) & (image[..., 1] < 90)
            rows, cols = np.nonzero(red)
            assert len(rows) > 20
            assert abs(cols.mean() - u) < 0.35 and abs(rows.mean() - v) < 0.35, (view, cols.mean(), u, rows.mean(), v)
    assert intrinsics(90.0, 84, 84).fy == pytest.approx(42.0)


def test_a_fixed_camera_on_a_moving_link_walks_with_it_not_where_it_started(plugin) -> None:
    """A rig's camera on a moving body (mode fixed) moves with the body; in C2 its walk follows
    the agent's centre, as DCS's tracking cameras do, and is not frozen at its start."""
    with World(f"{plugin}:wrist", ["C2-camwrist"], image_size=32) as world:
        world.reset(seed=0)
        observer = world._observers[0]
        assert not observer.camera.fixed
        start, puck = observer._pose[0].copy(), world._scene.data.xpos[1].copy()
        for _ in range(40):
            world.step([1.0])
        moved = world._scene.data.xpos[1] - puck
        assert moved[0] > 0.3
        followed = observer._pose[0] - start
        assert followed[0] > 0.5 * moved[0], (followed, moved)


def test_dm_control_suite_tasks_run_by_domain_task_with_their_domains_settings() -> None:
    with World("cartpole_balance", ["C0", "C2"], image_size=32) as world:
        assert world.action_repeat == 8 and world.camera_names == ["fixed", "fixed"]
        assert world.step([0.0]).first and world.step([0.0]).step_index == 1
    assert task_settings("walker_run") == TASKS["walker_walk"].settings
    assert task_settings("point_mass_easy") == TaskSettings()
    assert task_settings("reacher_hard").camera_upper_half is False


@pytest.mark.parametrize("entry, message", [
    ("cartpole_bogus", "unknown task 'cartpole_bogus'; valid tasks: cartpole_swingup, walker_walk"),
    ("no_such_package.rig:make", "no module 'no_such_package'"),
    ("{dir}/missing.py:make", "no such file"),
    ("{plugin}:", "a plug-in entry point is package.module:factory or path/file.py:factory"),
    ("{dir}/broken.py:make", "running {dir}/broken.py failed: SyntaxError"),
    ("{plugin}:nothing", "has no 'nothing' (it has"),
    ("{plugin}:NOT_CALLABLE", "is a int, not a function"),
    ("{plugin}:raises", "its factory raised RuntimeError: the rig is not connected"),
    ("{plugin}:wrong", "its factory returned a str; expected a dm_control.rl.control.Environment"),
    ("{plugin}:bad_settings", "unknown settings colour; valid settings: action_repeat, floor_alpha"),
    ("{plugin}:bad_repeat", "action_repeat must be an integer >= 1, got 0"),
    ("{plugin}:bad_body", "unknown camera_body 'gripper'; valid bodies: 0 (world), 1 (puck)"),
    ("{plugin}:no_cameras", "its model has no cameras"),
], ids=lambda v: v.split(":")[-1][:24] if ":" in v else v[:24])
def test_each_bad_task_is_one_clear_error_naming_it(plugin, tmp_path, entry, message) -> None:
    (tmp_path / "broken.py").write_text("def make(:\n")
    entry, message = (s.format(plugin=plugin, dir=tmp_path) for s in (entry, message))
    with pytest.raises(TaskError) as error:
        World(entry, ["C0"], image_size=16)
    assert message in str(error.value)
    assert repr(entry) in str(error.value)  # it names the task


def test_the_worked_example_runs_its_rig_of_three_cameras_for_250_agent_steps_out_of_1000() -> None:
    """examples.two_link_rig: three named cameras, action repeat 4 over 1000 control steps (returns
    out of 1000, as evaluate normalizes them), the reward within [0, 1] per control step."""
    with World("examples.two_link_rig.task:make_task", ["C0-camfront", "C2-camside", "C2-camoverhead"],
               image_size=24) as world:
        assert world.camera_names == ["front", "side", "overhead"] and world.joint_names == ["shoulder", "elbow"]
        assert (world.action_repeat, world.control_period_s, world.action_dim) == (4, pytest.approx(0.08), 2)
        step, total, steps = world.reset(seed=1), 0.0, 0
        while not step.last:
            step = world.step([0.3, -0.3])
            assert 0.0 <= step.reward <= 4.0
            total, steps = total + step.reward, steps + 1
        assert steps == 250 and step.discount == 1.0 and 0.0 <= total <= 1000.0
