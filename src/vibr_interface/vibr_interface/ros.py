"""The rclpy side of ``vibr_interface``: QoS profiles, ``builtin_interfaces/Time`` stamps and
``vibr_msgs/StepInfo`` messages made from the twin. Kept apart so that importing the names
needs no ROS."""

from __future__ import annotations

from typing import Any

from builtin_interfaces.msg import Time
from rclpy.qos import QoSProfile, qos_profile_sensor_data
from vibr_msgs.msg import StepInfo as StepInfoMsg

from vibr_interface import IMAGE_QOS, STATE_QOS, Qos, StepInfo, stamp_fields


def qos_profile(qos: Qos, depth: int | None = None) -> QoSProfile:
    """The rclpy profile of ``qos`` (with another history ``depth`` if given): best effort is
    ROS's sensor-data profile, reliable the default profile."""
    depth = qos.depth if depth is None else depth
    if qos.best_effort:
        return QoSProfile(history=qos_profile_sensor_data.history, depth=depth,
                          reliability=qos_profile_sensor_data.reliability,
                          durability=qos_profile_sensor_data.durability)
    return QoSProfile(depth=depth)


IMAGE_PROFILE = qos_profile(IMAGE_QOS)  # camera_<k>/image_raw[/compressed]
STATE_PROFILE = qos_profile(STATE_QOS)  # joint_states, step_info, action


def to_stamp(ns: int) -> Time:
    """A ``builtin_interfaces/Time`` at ``ns`` nanoseconds."""
    return Time(**stamp_fields(ns))


def fill_step_info(msg: StepInfoMsg, source: Any = None, **values: Any) -> StepInfoMsg:
    """Sets every StepInfo field of ``msg`` (a reused message keeps its header) as
    ``StepInfo.of(source, **values)`` has it: from a ``WorldStep`` and what the world adds."""
    for name, value in StepInfo.of(source, **values).info_fields().items():
        setattr(msg, name, value)
    return msg
