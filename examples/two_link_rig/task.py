"""The two-link rig as a VIBR-ROS task: the MJCF beside this file, a dm_control task (reset,
observation, reward) and ``make_task``, the one function the simulator calls:

    ros_ws/run vibr_learner train --task examples.two_link_rig.task:make_task \\
        --observers C0 C2 C2 --cameras front side overhead

Nothing here imports VIBR-ROS: a factory returns a dm_control ``control.Environment`` and, if it
likes, the simulator's settings for it (a plain dict). Copy this folder to start your own robot.
"""

from __future__ import annotations

import collections
from pathlib import Path

import numpy as np
from dm_control.mujoco import Physics
from dm_control.rl import control
from dm_control.suite import base
from dm_control.utils import rewards

MODEL = Path(__file__).with_name("two_link_rig.xml")
CONTROL_TIMESTEP = 0.02  # s: the MJCF's physics timestep, one control step each
TIME_LIMIT = 20.0        # s: 1000 control steps, so returns are out of 1000 as DMC's
REACH = (0.08, 0.33)     # m: the target's distance from the shoulder (the arm reaches 0.37)
TARGET_RADIUS = 0.05     # m: the green disc; the fingertip inside it earns the full reward
SHAPING = 0.1            # m beyond the disc where the reward has fallen to 0.1

# What the simulator needs besides the environment (every key optional; these are its names).
SETTINGS = {
    "action_repeat": 4,          # control steps per agent step: 250 agent steps per episode
    "floor_alpha": 0.3,          # the "grid" floor over the background video, as DCS's
    "camera_upper_half": True,   # a walking camera stays above the table and does not roll
    "camera_body": "arm",        # the body whose centre the walking cameras' look-at distance uses
}


class Reach(base.Task):
    """Bring the fingertip onto the target: reward 1 on it, falling smoothly to 0.1 at 15 cm from
    its centre (a random policy scores ~70 of 1000, holding still ~110, reaching it ~965)."""

    def initialize_episode(self, physics: Physics) -> None:
        shoulder, elbow = self.random.uniform(-np.pi, np.pi), self.random.uniform(-2.5, 2.5)
        physics.named.data.qpos["shoulder"], physics.named.data.qpos["elbow"] = shoulder, elbow
        angle, distance = self.random.uniform(-np.pi, np.pi), self.random.uniform(*REACH)
        physics.named.model.geom_pos["target", "x"] = distance * np.cos(angle)
        physics.named.model.geom_pos["target", "y"] = distance * np.sin(angle)
        super().initialize_episode(physics)

    def to_target(self, physics: Physics) -> np.ndarray:
        """The fingertip-to-target vector in the table's plane (m)."""
        return (physics.named.data.geom_xpos["target"] - physics.named.data.geom_xpos["fingertip"])[:2]

    def get_observation(self, physics: Physics) -> collections.OrderedDict:
        # dm_control wants one; the simulator's observation is the rig's images.
        return collections.OrderedDict(position=physics.data.qpos.copy(), to_target=self.to_target(physics),
                                       velocity=physics.data.qvel.copy())

    def get_reward(self, physics: Physics) -> float:
        distance = float(np.linalg.norm(self.to_target(physics)))
        return float(rewards.tolerance(distance, bounds=(0.0, TARGET_RADIUS), margin=SHAPING))


def make_task() -> tuple[control.Environment, dict]:
    """The entry point: the environment and the simulator's settings for it."""
    physics = Physics.from_xml_path(str(MODEL))
    environment = control.Environment(physics, Reach(random=None), time_limit=TIME_LIMIT,
                                      control_timestep=CONTROL_TIMESTEP)
    return environment, SETTINGS
