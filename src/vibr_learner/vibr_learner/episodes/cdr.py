"""CDR encoding and decoding of the simulator's messages without ROS (``mcap_ros2``), from
the message definitions; StepInfo from the fields of its twin, ``vibr_interface.StepInfo``."""

from __future__ import annotations

import struct
from functools import lru_cache
from typing import Any, Callable, Sequence

import numpy as np
from mcap.records import Schema
# mcap_ros2's encoders come only from its private ``_dynamic`` module (pinned: mcap-ros2-support
# 0.6.0, ros_ws/constraints.txt). Its public API encodes a message only inside its own MCAP
# ``Writer.write_message``, which registers its own channels and library record; the episode files
# are laid out by ``writer`` itself, and the recorder re-encodes single images, so both need the bare
# bytes. This is its one use; tests/test_episodes.py reads them back with the public decoder.
from mcap_ros2._dynamic import serialize_dynamic
from mcap_ros2.decoder import DecoderFactory

from vibr_interface import (ACTION_TYPE, COMPRESSED_IMAGE_TYPE, IMAGE_TYPE, JOINT_STATE_TYPE, NS_PER_S,
                            STEP_INFO_TYPE, StepInfo, stamp_fields)
from vibr_learner.observations.images import encode_compressed

from .definitions import message_definition


@lru_cache(maxsize=None)
def _encoder(type_name: str) -> Callable[[dict[str, Any]], bytes]:
    return serialize_dynamic(type_name, message_definition(type_name))[type_name]


def decoder(type_name: str) -> Callable[[bytes], Any]:
    """A decoder of ``type_name``'s CDR messages into objects with the message's fields."""
    schema = Schema(id=0, name=type_name, encoding="ros2msg", data=message_definition(type_name).encode())
    return DecoderFactory().decoder_for("cdr", schema)


def cdr_stamp_ns(data: bytes | memoryview) -> int:
    """``header.stamp`` in nanoseconds of a CDR message that starts with a ``std_msgs/Header``."""
    if len(data) < 12:
        raise ValueError(f"CDR message of {len(data)} bytes is too short to hold a header stamp")
    endian = "<" if data[1] & 1 else ">"  # encapsulation id: 0x0001 CDR_LE, 0x0000 CDR_BE
    sec, nanosec = struct.unpack_from(endian + "iI", data, 4)
    return sec * NS_PER_S + nanosec


def encode_image(stamp_ns: int, rgb: np.ndarray, frame_id: str = "") -> bytes:
    """A ``sensor_msgs/Image`` (rgb8) in CDR."""
    rgb = np.ascontiguousarray(rgb, dtype=np.uint8)
    height, width = rgb.shape[:2]
    return _encoder(IMAGE_TYPE)({
        "header": {"stamp": stamp_fields(stamp_ns), "frame_id": frame_id}, "height": height, "width": width,
        "encoding": "rgb8", "is_bigendian": 0, "step": 3 * width, "data": rgb.tobytes()})


def encode_compressed_image(stamp_ns: int, rgb: np.ndarray, codec: str = "jpeg", jpeg_quality: int = 90,
                            frame_id: str = "") -> bytes:
    """A ``sensor_msgs/CompressedImage`` (JPEG or PNG, as image_transport sends it) in CDR."""
    format, data = encode_compressed(rgb, codec, jpeg_quality)
    return _encoder(COMPRESSED_IMAGE_TYPE)({
        "header": {"stamp": stamp_fields(stamp_ns), "frame_id": frame_id}, "format": format, "data": data})


def encode_joint_state(stamp_ns: int, names: Sequence[str], positions: Sequence[float],
                       velocities: Sequence[float]) -> bytes:
    """A ``sensor_msgs/JointState`` in CDR."""
    return _encoder(JOINT_STATE_TYPE)({
        "header": {"stamp": stamp_fields(stamp_ns), "frame_id": ""}, "name": list(names),
        "position": [float(v) for v in positions], "velocity": [float(v) for v in velocities], "effort": []})


def encode_step_info(stamp_ns: int, step: Any, task: str | None = None, action_repeat: int | None = None,
                     **values: Any) -> bytes:
    """A ``vibr_msgs/StepInfo`` in CDR: every field as ``StepInfo.of(step, ...)`` reads it from
    a ``WorldStep``/``SyncedStep``-shaped step and the values given (None: the step's)."""
    info = StepInfo.of(step, task=task, action_repeat=action_repeat, **values)
    return _encoder(STEP_INFO_TYPE)({"header": {"stamp": stamp_fields(stamp_ns), "frame_id": ""},
                                     **info.info_fields()})


def encode_action(stamp_ns: int, episode_index: int, step_index: int, action: Sequence[float]) -> bytes:
    """A ``vibr_msgs/ActionCommand`` in CDR (``action`` in task units)."""
    return _encoder(ACTION_TYPE)({
        "header": {"stamp": stamp_fields(stamp_ns), "frame_id": ""}, "episode_index": int(episode_index),
        "step_index": int(step_index), "data": [float(v) for v in np.asarray(action).ravel()]})

