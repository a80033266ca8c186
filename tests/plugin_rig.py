"""A tiny plug-in task written by the tests as a user would write one: an MJCF with two named
cameras (and no skybox), a dm_control task and its factory in one ``.py`` file, plus factories
that go wrong in each way the simulator must name. Needs nothing of ours."""

from __future__ import annotations

from pathlib import Path

PLUGIN = '''
"""A puck on a rail, pushed towards the origin; two cameras: front_left and top."""
import collections

import numpy as np
from dm_control.rl import control
from dm_control.suite import base
from dm_control.mujoco import Physics

MJCF = """
<mujoco model="tiny_rig">
  <option timestep="0.02"/>
  <visual><headlight ambient=".5 .5 .5"/></visual>
  <asset>
    <material name="grid" rgba=".35 .4 .45 1"/>
    <material name="puck" rgba=".95 .1 .1 1"/>
  </asset>
  <worldbody>
    <light pos="0 0 3" dir="0 0 -1"/>
    <geom name="floor" type="plane" size=".8 .8 .1" material="grid"/>
    <camera name="front_left" pos="-.6 -1.2 .9" xyaxes=".894 -.447 0 .24 .48 .84" fovy="50"/>
    <camera name="top" pos="0 0 1.6" fovy="70"/>
    <body name="puck" pos="0 0 .06">
      <joint name="slide_x" type="slide" axis="1 0 0" damping="1"/>
      <geom name="puck" type="sphere" size=".06" material="puck" contype="0" conaffinity="0"/>
    </body>
  </worldbody>
  <actuator><motor name="push" joint="slide_x" gear="3" ctrlrange="-1 1" ctrllimited="true"/></actuator>
</mujoco>
"""
SETTINGS = {"action_repeat": 2, "floor_alpha": 0.3, "camera_upper_half": True, "camera_body": "puck"}


class Centre(base.Task):
    """Reward 1 at the origin, falling linearly to 0 at 0.5 m."""

    def initialize_episode(self, physics):
        physics.named.data.qpos["slide_x"] = self.random.uniform(-0.4, 0.4)
        super().initialize_episode(physics)

    def get_observation(self, physics):
        return collections.OrderedDict(position=physics.data.qpos.copy(), velocity=physics.data.qvel.copy())

    def get_reward(self, physics):
        return float(max(0.0, 1.0 - abs(physics.data.qpos[0]) / 0.5))


def environment(xml=MJCF, time_limit=1.0):
    return control.Environment(Physics.from_xml_string(xml), Centre(random=None), time_limit=time_limit)


def make():
    return environment(), SETTINGS


def make_defaults():
    return environment()


NOT_CALLABLE = 3


def raises():
    raise RuntimeError("the rig is not connected")


def wrong():
    return "an environment"


def bad_settings():
    return environment(), {"action_repeat": 2, "colour": "red"}


def bad_repeat():
    return environment(), {"action_repeat": 0}


def bad_body():
    return environment(), {"camera_body": "gripper"}


def no_cameras():
    xml = MJCF.replace('<camera name="front_left" pos="-.6 -1.2 .9" xyaxes=".894 -.447 0 .24 .48 .84" fovy="50"/>',
                       "").replace('<camera name="top" pos="0 0 1.6" fovy="70"/>', "")
    return environment(xml), SETTINGS


def wrist():
    """The rig with a third camera fixed to the moving puck."""
    xml = MJCF.replace('<joint name="slide_x"', '<camera name="wrist" pos="0 -.5 .4" xyaxes="1 0 0 0 .6 .8"/>'
                       '<joint name="slide_x"')
    return environment(xml, time_limit=10.0), SETTINGS
'''


def write_plugin(folder: Path, name: str = "tiny_rig.py") -> Path:
    """The plug-in file in ``folder``; its entry points are ``<path>:make`` and the others above."""
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    path.write_text(PLUGIN)
    return path
