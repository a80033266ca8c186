"""The simulator's fast paths against the plain ways they replace: the control step without
dm_control's observation against dm_control's own step, and the vectorized cube-map lookup
against the OpenGL table applied direction by direction."""

from __future__ import annotations

import numpy as np
from dm_control import suite

from vibr_sim import skybox
from vibr_sim.world import World


def test_the_world_steps_the_physics_as_dm_control_does() -> None:
    """A whole episode (to its time limit) of rewards, discounts, ends and joint states equals
    dm_control's ``Environment.step`` with the same seed and actions."""
    with World("cartpole_swingup", ["C0"], image_size=8) as world:
        env = suite.load("cartpole", "swingup", task_kwargs={"random": np.random.RandomState(0)})
        world.reset(seed=7)
        env.task.random.seed(7)
        env.reset()
        np.testing.assert_array_equal(world._env.physics.data.qpos, env.physics.data.qpos)
        rng = np.random.default_rng(1)
        for _ in range(10_000):
            action = rng.uniform(-1.0, 1.0, 1)
            step = world.step(action)
            reward, ts = 0.0, None
            for _ in range(world.action_repeat):
                ts = env.step(action)
                reward += ts.reward
                if ts.last():
                    break
            assert step.reward == reward
            assert step.last == ts.last() and step.discount == (ts.discount if ts.last() else 1.0)
            np.testing.assert_array_equal(step.joint_positions, env.physics.data.qpos)
            np.testing.assert_array_equal(step.joint_velocities, env.physics.data.qvel)
            if step.last:
                break
        assert step.last and step.step_index == 125
        assert world.step([0.0]).first  # and the next episode starts


def _reference_coordinates(direction: np.ndarray, frame_height: int, frame_width: int) -> tuple[float, float]:
    """One direction's frame coordinates straight from the OpenGL cube-map table (major axis
    by argmax, first on ties), in the same float32 arithmetic."""
    r = np.array([direction[0], direction[2], -direction[1]], np.float32)
    axis = int(np.abs(r).argmax())
    face = 2 * axis + int(r[axis] < 0)
    sc_axis, sc_sign = [(2, -1), (2, 1), (0, 1), (0, 1), (0, 1), (0, -1)][face]
    tc_axis, tc_sign = [(1, -1), (1, -1), (2, 1), (2, -1), (1, -1), (1, -1)][face]
    magnitude = np.abs(r[axis])
    s = np.float32(0.5) * (r[sc_axis] * np.float32(sc_sign) / magnitude + np.float32(1.0))
    t = np.float32(0.5) * (r[tc_axis] * np.float32(tc_sign) / magnitude + np.float32(1.0))
    # Every face shows the whole frame (DCS's one square face, repeated on all six).
    x = np.clip(s * np.float32(frame_width) - np.float32(0.5), 0.0, frame_width - 1.0)
    y = np.clip(t * np.float32(frame_height) - np.float32(0.5), 0.0, frame_height - 1.0)
    return float(np.float32(x)), float(np.float32(y))


def test_the_cube_map_lookup_follows_the_opengl_table_exactly() -> None:
    rng = np.random.default_rng(0)
    directions = rng.standard_normal((40, 50, 3)).astype(np.float32)
    # The axes and the ties between them (the major axis is the first of the largest).
    special = [(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1), (1, 1, 0), (-1, 0, -1),
               (0, 1, 1), (1, -1, 1), (-2, 2, -2), (0.5, 0.5, -0.5)]
    directions[0, : len(special)] = special
    x, y = skybox.frame_coordinates(directions, 120, 84)
    assert x.dtype == y.dtype == np.float32
    for i, j in np.ndindex(*directions.shape[:2]):
        assert (float(x[i, j]), float(y[i, j])) == _reference_coordinates(directions[i, j], 120, 84), (i, j)
