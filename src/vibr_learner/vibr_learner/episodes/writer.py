"""One MCAP file in rosbag2's layout (profile ``ros2``, ``ros2msg`` schemas with full
definitions, ``cdr`` messages, zstd chunks, a Statistics record, a ``vibr`` metadata record),
written to ``<name>.mcap.part`` and renamed when closed, so a file without ``.part`` is always
complete."""

from __future__ import annotations

import json
import os
import platform
import time
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import Any, Mapping, Sequence

from mcap.writer import CompressionType, Writer

from vibr_interface import (ACTION_TOPIC, ACTION_TYPE, COMPRESSED_IMAGE_TYPE, IMAGE_TYPE, JOINT_STATE_TYPE,
                            JOINT_STATES_TOPIC, STEP_INFO_TOPIC, STEP_INFO_TYPE, Qos, camera_topic, full_topic,
                            type_qos)

from .cdr import encode_action, encode_compressed_image, encode_image, encode_joint_state, encode_step_info
from .definitions import message_definition

METADATA_NAME = "vibr"
MCAP_SUFFIX = ".mcap"
PART_SUFFIX = ".part"
DEFAULT_CHUNK_SIZE = 1024 * 1024

_DURATION_INF = "    sec: 9223372036\n    nsec: 854775807\n"


def offered_qos_yaml(qos: Qos) -> str:
    """A channel's ``offered_qos_profiles`` as rosbag2 (Jazzy) writes it."""
    return (f"- history: keep_last\n  depth: {qos.depth}\n"
            f"  reliability: {'best_effort' if qos.best_effort else 'reliable'}\n  durability: volatile\n"
            f"  deadline:\n{_DURATION_INF}  lifespan:\n{_DURATION_INF}  liveliness: automatic\n"
            f"  liveliness_lease_duration:\n{_DURATION_INF}  avoid_ros_namespace_conventions: false")


def package_versions() -> dict[str, str]:
    """Versions of what wrote a file, for its metadata record."""
    versions = {"python": platform.python_version(), "ros_distro": os.environ.get("ROS_DISTRO", "jazzy")}
    for dist in ("vibr_learner", "vibr_sim", "mcap", "mcap-ros2-support", "mujoco", "dm-control", "numpy"):
        try:
            versions[dist] = importlib_metadata.version(dist)
        except importlib_metadata.PackageNotFoundError:
            versions[dist] = "unknown"
    return versions


def episode_metadata(task: str, observers: Sequence[str], seed: int | None, num_views: int,
                     namespace: str = "", episode_index: int | None = None, action_repeat: int | None = None,
                     **extra: Any) -> dict[str, str]:
    """The ``vibr`` metadata record: task, observers, seed, versions (all values strings)."""
    record = {
        "task": task, "observers": json.dumps(list(observers)), "num_views": str(num_views),
        "seed": "" if seed is None else str(seed), "namespace": namespace,
        "episode_index": "" if episode_index is None else str(episode_index),
        "action_repeat": "" if action_repeat is None else str(action_repeat),
        "versions": json.dumps(package_versions(), sort_keys=True),
        "created_unix_ns": str(time.time_ns())}
    record.update({key: str(value) for key, value in extra.items()})
    return record


class EpisodeWriter:
    """One MCAP file in rosbag2's layout, written to ``<path>.part`` and renamed by ``close()``.

    ``write()`` takes CDR bytes as they come off the wire (the recorder's raw subscriptions);
    ``write_step()``/``write_action()`` serialize a ``WorldStep``-shaped step for callers
    without ROS. Topics are absolute (``/<namespace>/<relative>``), as rosbag2 records them.
    """

    def __init__(self, path: str | os.PathLike, metadata: Mapping[str, str] | None = None,
                 chunk_size: int = DEFAULT_CHUNK_SIZE, compression: str = "zstd") -> None:
        path = Path(path)
        if path.suffix != MCAP_SUFFIX:
            path = path.with_name(path.name + MCAP_SUFFIX)
        self.path = path
        self.part_path = path.with_name(path.name + PART_SUFFIX)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        compressions = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
        if compression not in compressions:
            raise ValueError(f"compression must be one of {sorted(compressions)}, got {compression!r}")
        self._file = open(self.part_path, "wb")
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=compressions[compression])
        self._writer.start(profile="ros2", library=f"vibr_learner.episodes ({_library()})")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self.message_count = 0
        self._closed = False
        if metadata:
            self._writer.add_metadata(METADATA_NAME, dict(metadata))

    def __enter__(self) -> "EpisodeWriter":
        return self

    def __exit__(self, *exc_info: Any) -> None:
        self.close()

    def channel(self, topic: str, type_name: str) -> int:
        """The channel id of ``topic`` (registered with its schema and QoS on first use)."""
        channel_id = self._channels.get(topic)
        if channel_id is not None:
            return channel_id
        schema_id = self._schemas.get(type_name)
        if schema_id is None:
            schema_id = self._writer.register_schema(type_name, "ros2msg",
                                                     message_definition(type_name).encode())
            self._schemas[type_name] = schema_id
        channel_id = self._writer.register_channel(topic, "cdr", schema_id,
                                                   {"offered_qos_profiles": offered_qos_yaml(type_qos(type_name))})
        self._channels[topic] = channel_id
        return channel_id

    def write(self, topic: str, type_name: str, cdr: bytes, log_time_ns: int,
              publish_time_ns: int | None = None) -> None:
        """Appends one CDR-serialized message."""
        if self._closed:
            raise ValueError(f"{self.path} is closed")
        channel_id = self.channel(topic, type_name)
        self._writer.add_message(channel_id, log_time_ns, bytes(cdr),
                                 log_time_ns if publish_time_ns is None else publish_time_ns)
        self.message_count += 1

    def write_step(self, step: Any, stamp_ns: int, namespace: str = "", task: str | None = None,
                   action_repeat: int | None = None, log_time_ns: int | None = None, image_codec: str | None = None,
                   jpeg_quality: int = 90) -> None:
        """Writes the K images (raw, or compressed with ``image_codec`` jpeg or png), the joint
        state and the step info of one ``WorldStep``/``SyncedStep`` (``task`` and
        ``action_repeat``, when given, in place of the step's)."""
        log_time = stamp_ns if log_time_ns is None else log_time_ns
        for view, rgb in enumerate(step.images):
            if image_codec is None:
                self.write(full_topic(namespace, camera_topic(view)), IMAGE_TYPE, encode_image(stamp_ns, rgb), log_time)
            else:
                self.write(full_topic(namespace, camera_topic(view, compressed=True)), COMPRESSED_IMAGE_TYPE,
                           encode_compressed_image(stamp_ns, rgb, image_codec, jpeg_quality), log_time)
        self.write(full_topic(namespace, JOINT_STATES_TOPIC), JOINT_STATE_TYPE,
                   encode_joint_state(stamp_ns, step.joint_names, step.joint_positions, step.joint_velocities),
                   log_time)
        self.write(full_topic(namespace, STEP_INFO_TOPIC), STEP_INFO_TYPE,
                   encode_step_info(stamp_ns, step, task, action_repeat), log_time)

    def write_action(self, stamp_ns: int, episode_index: int, step_index: int, action: Sequence[float],
                     namespace: str = "", log_time_ns: int | None = None) -> None:
        """Writes the action answering the step stamped ``stamp_ns``."""
        self.write(full_topic(namespace, ACTION_TOPIC), ACTION_TYPE,
                   encode_action(stamp_ns, episode_index, step_index, action),
                   stamp_ns if log_time_ns is None else log_time_ns)

    def add_metadata(self, name: str, record: Mapping[str, str]) -> None:
        """Adds a metadata record (string keys and values)."""
        self._writer.add_metadata(name, {str(k): str(v) for k, v in record.items()})

    def close(self) -> Path:
        """Finishes the file (summary, Statistics, footer), fsyncs it and renames it into place."""
        if not self._closed:
            self._closed = True
            try:
                self._writer.finish()
                self._file.flush()
                os.fsync(self._file.fileno())
            finally:
                self._file.close()
            os.replace(self.part_path, self.path)
            _fsync_dir(self.path.parent)
        return self.path


def _fsync_dir(directory: Path) -> None:
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _library() -> str:
    versions = package_versions()
    return f"mcap {versions['mcap']}, mcap-ros2-support {versions['mcap-ros2-support']}"

