"""Episodes in MCAP files, laid out as rosbag2's MCAP plugin writes them, and read back.

Writing: :class:`EpisodeWriter` writes one MCAP file (profile ``ros2``, schema encoding
``ros2msg`` with full concatenated definitions, ``cdr`` messages, zstd chunks, a Statistics
record, a ``vibr`` metadata record) to ``<name>.mcap.part`` and renames it when closed, so a
file without ``.part`` is always complete. :class:`EpisodeRecorder` routes the raw CDR
messages of one simulator (as the recorder node receives them) into one such file per
episode, camera images as they came or compressed (JPEG, PNG) as image_transport sends them.

Reading: :func:`iter_episodes` / :func:`read_episodes` turn our files and files recorded by
``ros2 bag record -s mcap`` (same topics, any namespace, several namespaces per file; camera
topics as ``sensor_msgs/Image`` or as ``<camera>/compressed`` ``sensor_msgs/CompressedImage``) into
:class:`Episode` objects (steps joined by :class:`~vibr_learner.sync.StepSynchronizer`), and
:func:`fill_replay` turns those into ``MultiViewReplay`` transitions. A truncated or corrupt
file raises :class:`McapError` naming the file and the byte offset where it broke;
``salvage=True`` keeps the complete chunks before that point instead.

Everything here is ROS-free: message definitions come from the ``.msg`` files installed under
``AMENT_PREFIX_PATH``, CDR (de)serialization from ``mcap_ros2``.
"""

from __future__ import annotations

import json
import logging
import os
import platform
import re
import struct
import time
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from functools import lru_cache
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping, Sequence

import mcap.exceptions
import numpy as np
import zstandard
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer
from mcap_ros2._dynamic import serialize_dynamic
from mcap_ros2.decoder import DecoderFactory

from .images import decode_compressed, decode_image, encode_compressed, fit_to
from .sync import StepSynchronizer, SyncedStep

log = logging.getLogger(__name__)

IMAGE_TYPE = "sensor_msgs/msg/Image"
COMPRESSED_IMAGE_TYPE = "sensor_msgs/msg/CompressedImage"
IMAGE_CODECS = ("jpeg", "png")  # what camera images can be recorded as, besides raw
JOINT_STATE_TYPE = "sensor_msgs/msg/JointState"
STEP_INFO_TYPE = "vibr_msgs/msg/StepInfo"
ACTION_TYPE = "vibr_msgs/msg/ActionCommand"

JOINT_STATES_TOPIC = "joint_states"
STEP_INFO_TOPIC = "step_info"
ACTION_TOPIC = "action"

METADATA_NAME = "vibr"
MCAP_SUFFIX = ".mcap"
PART_SUFFIX = ".part"
DEFAULT_CHUNK_SIZE = 1024 * 1024

_SEPARATOR = "=" * 80
_PRIMITIVES = frozenset({
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32",
    "uint32", "int64", "uint64", "string", "wstring"})
# A camera topic, raw or as image_transport's compressed transport names it.
_CAMERA_RE = re.compile(r"^(?P<ns>.*?)/camera_(?P<view>\d+)/image_raw(?P<compressed>/compressed)?$")


def camera_topic(view: int, compressed: bool = False) -> str:
    """Topic of view ``view``, relative to the simulator's namespace (``.../compressed``: the
    ``sensor_msgs/CompressedImage`` stream of image_transport's compressed transport)."""
    return f"camera_{view}/image_raw" + ("/compressed" if compressed else "")


def full_topic(namespace: str, relative: str) -> str:
    """The absolute topic name rosbag2 records: ``/<namespace>/<relative>``."""
    namespace = namespace.strip("/")
    return f"/{namespace}/{relative}" if namespace else f"/{relative}"


def topic_type(relative: str) -> str:
    """The message type of one of the simulator's topics (relative name)."""
    camera = _CAMERA_RE.match("/" + relative)
    if camera:
        return COMPRESSED_IMAGE_TYPE if camera["compressed"] else IMAGE_TYPE
    types = {JOINT_STATES_TOPIC: JOINT_STATE_TYPE, STEP_INFO_TOPIC: STEP_INFO_TYPE, ACTION_TOPIC: ACTION_TYPE}
    if relative not in types:
        raise ValueError(f"{relative!r} is not one of the simulator's topics "
                         f"(camera_<k>/image_raw[/compressed], joint_states, step_info, action)")
    return types[relative]


class McapError(mcap.exceptions.McapError):
    """An MCAP file that cannot be read as episodes; names the file and where it broke."""

    def __init__(self, path: str | os.PathLike, problem: str, offset: int | None = None) -> None:
        self.path = str(path)
        self.offset = offset
        self.problem = problem
        where = f" at byte {offset}" if offset is not None else ""
        super().__init__(f"{self.path}{where}: {problem}")


# --- message definitions -------------------------------------------------------------------

def _msg_file(type_name: str) -> Path:
    pkg, _, name = _split_type(type_name)
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    for prefix in prefixes:
        candidate = Path(prefix) / "share" / pkg / "msg" / f"{name}.msg"
        if candidate.is_file():
            return candidate
    raise FileNotFoundError(f"no {pkg}/msg/{name}.msg under AMENT_PREFIX_PATH ({':'.join(prefixes) or 'unset'}); "
                            "source ros_ws/env.bash or a ROS installation")


def _split_type(type_name: str) -> tuple[str, str, str]:
    """``pkg/msg/Type`` or ``pkg/Type`` -> (pkg, "msg", Type)."""
    parts = type_name.split("/")
    if len(parts) == 3 and parts[1] == "msg":
        return parts[0], "msg", parts[2]
    if len(parts) == 2:
        return parts[0], "msg", parts[1]
    raise ValueError(f"not a message type name: {type_name!r}")


def _field_types(text: str, pkg: str) -> list[str]:
    """The non-primitive field types (``pkg/Type``) that a ``.msg`` text uses, in order."""
    found: list[str] = []
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        ftype = line.split()[0]
        base = re.sub(r"\[.*\]$", "", ftype)
        base = re.sub(r"<=\d+$", "", base)
        if base in _PRIMITIVES:
            continue
        if base == "Header":
            base = "std_msgs/Header"
        elif "/" not in base:
            base = f"{pkg}/{base}"
        else:
            bpkg, _, bname = _split_type(base)
            base = f"{bpkg}/{bname}"
        if base not in found:
            found.append(base)
    return found


@lru_cache(maxsize=None)
def message_definition(type_name: str) -> str:
    """The full definition of ``type_name`` as rosbag2 stores it in a ``ros2msg`` schema.

    The type's own ``.msg`` text, then every type it depends on (depth first, each once) after
    an ``=====`` separator line and a ``MSG: pkg/Type`` line.
    """
    pkg, _, name = _split_type(type_name)
    main = _msg_file(type_name).read_text()
    parts = [main.rstrip("\n")]
    seen = {f"{pkg}/{name}"}
    queue = _field_types(main, pkg)
    while queue:
        dep = queue.pop(0)
        if dep in seen:
            continue
        seen.add(dep)
        dep_pkg = dep.split("/")[0]
        text = _msg_file(dep).read_text()
        parts.append(f"{_SEPARATOR}\nMSG: {dep}\n{text.rstrip(chr(10))}")
        queue = _field_types(text, dep_pkg) + queue
    return "\n".join(parts) + "\n"


@lru_cache(maxsize=None)
def _encoder(type_name: str):
    return serialize_dynamic(type_name, message_definition(type_name))[type_name]


def cdr_stamp_ns(data: bytes | memoryview) -> int:
    """``header.stamp`` in nanoseconds of a CDR message that starts with a ``std_msgs/Header``."""
    if len(data) < 12:
        raise ValueError(f"CDR message of {len(data)} bytes is too short to hold a header stamp")
    endian = "<" if data[1] & 1 else ">"  # encapsulation id: 0x0001 CDR_LE, 0x0000 CDR_BE
    sec, nanosec = struct.unpack_from(endian + "iI", data, 4)
    return sec * 1_000_000_000 + nanosec


def _stamp(stamp_ns: int) -> dict[str, int]:
    return {"sec": stamp_ns // 1_000_000_000, "nanosec": stamp_ns % 1_000_000_000}


def encode_image(stamp_ns: int, rgb: np.ndarray, frame_id: str = "") -> bytes:
    """A ``sensor_msgs/Image`` (rgb8) in CDR."""
    rgb = np.ascontiguousarray(rgb, dtype=np.uint8)
    height, width = rgb.shape[:2]
    return _encoder(IMAGE_TYPE)({
        "header": {"stamp": _stamp(stamp_ns), "frame_id": frame_id}, "height": height, "width": width,
        "encoding": "rgb8", "is_bigendian": 0, "step": 3 * width, "data": rgb.tobytes()})


def encode_compressed_image(stamp_ns: int, rgb: np.ndarray, codec: str = "jpeg", jpeg_quality: int = 90,
                            frame_id: str = "") -> bytes:
    """A ``sensor_msgs/CompressedImage`` (JPEG or PNG, as image_transport sends it) in CDR."""
    format, data = encode_compressed(rgb, codec, jpeg_quality)
    return _encoder(COMPRESSED_IMAGE_TYPE)({
        "header": {"stamp": _stamp(stamp_ns), "frame_id": frame_id}, "format": format, "data": data})


def encode_joint_state(stamp_ns: int, names: Sequence[str], positions: Sequence[float],
                       velocities: Sequence[float]) -> bytes:
    """A ``sensor_msgs/JointState`` in CDR."""
    return _encoder(JOINT_STATE_TYPE)({
        "header": {"stamp": _stamp(stamp_ns), "frame_id": ""}, "name": list(names),
        "position": [float(v) for v in positions], "velocity": [float(v) for v in velocities], "effort": []})


def encode_step_info(stamp_ns: int, step: Any, task: str = "", action_repeat: int = 1,
                     observer_names: Sequence[str] = ()) -> bytes:
    """A ``vibr_msgs/StepInfo`` in CDR from a ``WorldStep``/``SyncedStep``-shaped step."""
    names = list(observer_names or getattr(step, "observer_names", ()) or ())
    return _encoder(STEP_INFO_TYPE)({
        "header": {"stamp": _stamp(stamp_ns), "frame_id": ""}, "episode_index": int(step.episode_index),
        "step_index": int(step.step_index), "reward": float(step.reward), "discount": float(step.discount),
        "first": bool(step.first), "last": bool(step.last), "task": task, "action_repeat": int(action_repeat),
        "observer_names": names})


def encode_action(stamp_ns: int, episode_index: int, step_index: int, action: Sequence[float]) -> bytes:
    """A ``vibr_msgs/ActionCommand`` in CDR (``action`` in task units)."""
    return _encoder(ACTION_TYPE)({
        "header": {"stamp": _stamp(stamp_ns), "frame_id": ""}, "episode_index": int(episode_index),
        "step_index": int(step_index), "data": [float(v) for v in np.asarray(action).ravel()]})


# --- writing -------------------------------------------------------------------------------

_DURATION_INF = "    sec: 9223372036\n    nsec: 854775807\n"


def offered_qos_yaml(best_effort: bool, depth: int) -> str:
    """A channel's ``offered_qos_profiles`` as rosbag2 (Jazzy) writes it."""
    return (f"- history: keep_last\n  depth: {depth}\n"
            f"  reliability: {'best_effort' if best_effort else 'reliable'}\n  durability: volatile\n"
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
        image = type_name in (IMAGE_TYPE, COMPRESSED_IMAGE_TYPE)
        qos = offered_qos_yaml(best_effort=image, depth=5 if image else 10)
        channel_id = self._writer.register_channel(topic, "cdr", schema_id, {"offered_qos_profiles": qos})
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

    def write_step(self, step: Any, stamp_ns: int, namespace: str = "", task: str = "",
                   action_repeat: int = 1, log_time_ns: int | None = None, image_codec: str | None = None,
                   jpeg_quality: int = 90) -> None:
        """Writes the K images (raw, or compressed with ``image_codec`` jpeg or png), the joint
        state and the step info of one ``WorldStep``."""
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


@dataclass
class RecorderStats:
    """What the recorder wrote and what it could not place."""

    messages: int = 0
    steps: int = 0
    episodes: int = 0
    late: int = 0          # a message for an episode whose file was already closed
    repeated: int = 0      # a copy of a message already recorded (a lockstep simulator republishes its waiting step)
    orphaned: int = 0      # a message whose step_info never came, written where it fits
    step_gaps: int = 0     # step_info messages missed (gaps in step_index)
    missing: Counter = field(default_factory=Counter)  # per topic: steps recorded without it

    def as_dict(self) -> dict[str, Any]:
        return {"messages": self.messages, "steps": self.steps, "episodes": self.episodes, "late": self.late,
                "repeated": self.repeated,
                "orphaned": self.orphaned, "step_gaps": self.step_gaps, "missing": dict(self.missing)}


class _OpenEpisode:
    __slots__ = ("writer", "episode_index", "first_stamp", "last_info_stamp", "last_step_index", "parts",
                 "ended_ns")

    def __init__(self, writer: EpisodeWriter, episode_index: int, stamp: int, step_index: int) -> None:
        self.writer = writer
        self.episode_index = episode_index
        self.first_stamp = stamp
        self.last_info_stamp = stamp
        self.last_step_index = step_index
        self.parts: dict[int, set[str]] = defaultdict(set)  # stamp -> relative topics seen
        self.ended_ns: int | None = None  # log time of the last step's step_info


class EpisodeRecorder:
    """Routes one simulator's raw CDR messages into one MCAP file per episode.

    The simulator publishes a step's images and joint state before its ``step_info``, and only
    ``step_info`` says which episode a stamp belongs to, so messages of a stamp not yet
    announced wait (at most ``max_buffered_stamps`` stamps) until its ``step_info`` comes.
    Stamps increase within one simulator. An episode's file is closed ``linger_s`` after its
    last step's ``step_info`` (messages of other topics may still be on their way: the action
    answering the step before it), when the next episode starts, or by ``close()``; the node
    calls ``poll()`` periodically so that happens without further traffic. Files are named
    ``<prefix>[<namespace>-]episode_<index>.mcap`` in ``output_dir``. With ``image_codec``
    (jpeg or png) camera images are stored as ``sensor_msgs/CompressedImage`` on
    ``camera_<k>/image_raw/compressed``, as image_transport's compressed transport sends them.
    """

    def __init__(self, output_dir: str | os.PathLike, num_views: int, namespace: str = "",
                 seed: int | None = None, prefix: str | None = None, chunk_size: int = DEFAULT_CHUNK_SIZE,
                 max_buffered_stamps: int = 64, linger_s: float = 1.0, record_action: bool = True,
                 image_codec: str | None = None, jpeg_quality: int = 90) -> None:
        if image_codec is not None and image_codec not in IMAGE_CODECS:
            raise ValueError(f"image codec must be one of {', '.join(IMAGE_CODECS)} (or none), got {image_codec!r}")
        if not 1 <= int(jpeg_quality) <= 100:
            raise ValueError(f"jpeg_quality must be within 1..100, got {jpeg_quality!r}")
        self.image_codec = image_codec
        self.jpeg_quality = int(jpeg_quality)
        self.output_dir = Path(output_dir)
        self.output_dir.mkdir(parents=True, exist_ok=True)
        self.num_views = num_views
        self.namespace = namespace.strip("/")
        self.seed = seed
        self.prefix = prefix if prefix is not None else time.strftime("rec-%Y%m%dT%H%M%SZ-", time.gmtime())
        self.chunk_size = chunk_size
        self.max_buffered_stamps = max_buffered_stamps
        self.linger_ns = int(linger_s * 1e9)
        self.stats = RecorderStats()
        self.files: list[Path] = []
        self._current: _OpenEpisode | None = None
        self._closed_until = -1  # last stamp of the episodes closed so far
        self._buffer: dict[int, list[tuple[str, bytes, int, int]]] = {}
        self._decode_step_info = DecoderFactory().decoder_for(
            "cdr", Schema(id=0, name=STEP_INFO_TYPE, encoding="ros2msg",
                          data=message_definition(STEP_INFO_TYPE).encode()))
        self._decode_image = DecoderFactory().decoder_for(
            "cdr", Schema(id=0, name=IMAGE_TYPE, encoding="ros2msg", data=message_definition(IMAGE_TYPE).encode()))
        self._expected = [camera_topic(k, compressed=image_codec is not None) for k in range(num_views)]
        self._expected.append(JOINT_STATES_TOPIC)
        if record_action:
            self._expected.append(ACTION_TOPIC)

    def add(self, relative_topic: str, cdr: bytes, log_time_ns: int, publish_time_ns: int | None = None) -> None:
        """Takes one message of ``relative_topic`` (e.g. ``camera_0/image_raw``) as CDR bytes."""
        if topic_type(relative_topic) == IMAGE_TYPE and self.image_codec is not None:
            relative_topic, cdr = relative_topic + "/compressed", self._compress(cdr)
        self.poll(log_time_ns)
        stamp = cdr_stamp_ns(cdr)
        item = (relative_topic, bytes(cdr), log_time_ns, log_time_ns if publish_time_ns is None else publish_time_ns)
        if relative_topic == STEP_INFO_TOPIC:
            self._add_step_info(stamp, item)
            return
        current = self._current
        if current is not None and current.first_stamp <= stamp <= current.last_info_stamp:
            self._write(current, stamp, item)
        elif stamp <= self._closed_until or (current is not None and stamp < current.first_stamp):
            self.stats.late += 1
        else:
            self._buffer.setdefault(stamp, []).append(item)
            while len(self._buffer) > self.max_buffered_stamps:
                oldest = min(self._buffer)
                self._flush_orphans(oldest)

    def _compress(self, cdr: bytes) -> bytes:
        """A raw ``sensor_msgs/Image`` (CDR) as the CompressedImage (CDR) that is recorded instead."""
        msg = self._decode_image(bytes(cdr))
        rgb = decode_image(msg.encoding, msg.height, msg.width, msg.step, msg.data)
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        return encode_compressed_image(stamp, rgb, self.image_codec, self.jpeg_quality, msg.header.frame_id)

    def poll(self, now_ns: int) -> None:
        """Closes the open episode once ``linger_s`` passed since its last step arrived."""
        current = self._current
        if current is not None and current.ended_ns is not None and now_ns - current.ended_ns > self.linger_ns:
            self._close_current()

    def close(self) -> list[Path]:
        """Writes what is still buffered and closes the open episode; returns all files written."""
        for stamp in sorted(self._buffer):
            self._flush_orphans(stamp)
        self._close_current()
        return self.files

    def _add_step_info(self, stamp: int, item: tuple[str, bytes, int, int]) -> None:
        info = self._decode_step_info(item[1])
        episode_index, step_index = int(info.episode_index), int(info.step_index)
        current = self._current
        if current is not None and episode_index == current.episode_index:
            if stamp == current.last_info_stamp:
                self.stats.repeated += 1  # the simulator published its waiting step again
                return
            if stamp < current.last_info_stamp:
                self.stats.late += 1  # a reordered step_info
                return
            self.stats.step_gaps += max(0, step_index - current.last_step_index - 1)
        elif stamp <= self._closed_until or (current is not None and stamp < current.last_info_stamp):
            self.stats.late += 1  # step_info of an episode already closed
            return
        else:
            for older in sorted(s for s in self._buffer if s < stamp):
                self._flush_orphans(older)  # they belong to the episode that ends now
            self._close_current()
            self._open(info, episode_index, stamp, step_index)  # joined late, it starts past step 0
            current = self._current
        current.last_info_stamp = stamp
        current.last_step_index = step_index
        for older in sorted(s for s in self._buffer if s < stamp):
            self._flush_orphans(older)
        for buffered in self._buffer.pop(stamp, []):
            self._write(current, stamp, buffered)
        self._write(current, stamp, item)
        self.stats.steps += 1
        if info.last:
            current.ended_ns = item[2]

    def _open(self, info: Any, episode_index: int, stamp: int, step_index: int) -> None:
        ns = f"{self.namespace.replace('/', '_')}-" if self.namespace else ""
        stem = f"{self.prefix}{ns}episode_{episode_index:06d}"
        path, n = self.output_dir / f"{stem}{MCAP_SUFFIX}", 0
        while path.exists() or path.with_name(path.name + PART_SUFFIX).exists():  # never overwrite a recording
            n += 1
            path = self.output_dir / f"{stem}-{n}{MCAP_SUFFIX}"
        metadata = episode_metadata(
            task=str(info.task), observers=list(info.observer_names), seed=self.seed, num_views=self.num_views,
            namespace=self.namespace, episode_index=episode_index, action_repeat=int(info.action_repeat))
        writer = EpisodeWriter(path, metadata, chunk_size=self.chunk_size)
        for relative in self._expected + [STEP_INFO_TOPIC]:  # every topic listed, even one left empty
            writer.channel(full_topic(self.namespace, relative), topic_type(relative))
        self._current = _OpenEpisode(writer, episode_index, stamp, step_index)
        self.stats.episodes += 1

    def _close_current(self) -> None:
        current = self._current
        if current is None:
            return
        self._current = None
        self._closed_until = max(self._closed_until, current.last_info_stamp)
        missing = Counter()
        for seen in current.parts.values():
            if STEP_INFO_TOPIC not in seen:
                continue
            for topic in self._expected:
                if topic not in seen:
                    missing[topic] += 1
        # The last step of an episode is answered by no action.
        if missing[ACTION_TOPIC]:
            missing[ACTION_TOPIC] -= 1
        missing = +missing
        self.stats.missing.update(missing)
        current.writer.add_metadata("vibr_recording", {
            "steps": str(sum(1 for seen in current.parts.values() if STEP_INFO_TOPIC in seen)),
            "missing": json.dumps(dict(missing))})
        self.files.append(current.writer.close())

    def _flush_orphans(self, stamp: int) -> None:
        items = self._buffer.pop(stamp, [])
        current = self._current
        if current is None or stamp < current.first_stamp:
            self.stats.late += len(items)
            return
        self.stats.orphaned += len(items)
        for item in items:
            self._write(current, stamp, item)

    def _write(self, current: _OpenEpisode, stamp: int, item: tuple[str, bytes, int, int]) -> None:
        relative, cdr, log_time, publish_time = item
        if relative in current.parts[stamp]:
            self.stats.repeated += 1  # the first copy is kept
            return
        current.writer.write(full_topic(self.namespace, relative), topic_type(relative), cdr, log_time, publish_time)
        current.parts[stamp].add(relative)
        self.stats.messages += 1


# --- reading -------------------------------------------------------------------------------

@dataclass
class Episode:
    """One recorded episode: its steps in order and the action that answered each step."""

    path: str
    namespace: str
    episode_index: int
    steps: list[SyncedStep]
    actions: dict[int, np.ndarray]  # step_index -> action (task units) sent in answer to that step
    metadata: dict[str, str] = field(default_factory=dict)
    missing: Counter = field(default_factory=Counter)  # steps dropped, per absent part

    @property
    def complete(self) -> bool:
        """True when the episode starts at its first step and ends at its last."""
        return bool(self.steps) and self.steps[0].first and self.steps[-1].last

    @property
    def episode_return(self) -> float:
        return float(sum(s.reward for s in self.steps if not s.first))


@dataclass
class _RawFile:
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    messages: list[Message] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)


def _describe_break(path: Path, offset: int, cause: BaseException) -> str:
    size = path.stat().st_size
    if isinstance(cause, mcap.exceptions.InvalidMagic):
        return f"not an MCAP file ({size} bytes; {type(cause).__name__}: {cause})"
    with open(path, "rb") as f:
        f.seek(offset)
        head = f.read(9)
    if len(head) < 9:
        return (f"the file ends ({size} bytes) before the next record, without a footer "
                f"(truncated, or its writer never closed it)")
    opcode, length = struct.unpack("<BQ", head)
    try:
        name = Opcode(opcode).name
    except ValueError:
        name = f"unknown opcode 0x{opcode:02x}"
    if offset + 9 + length > size:
        return (f"{name} record of {length} bytes extends past the end of the file ({size} bytes): "
                f"the file is truncated")
    return f"{name} record of {length} bytes is corrupt ({type(cause).__name__}: {cause})"


# What the stream reader raises on a damaged file (ValueError covers CRCValidationError and
# UnicodeDecodeError; a record's length is capped at the file's size, so no huge allocation).
_READ_ERRORS = (mcap.exceptions.McapError, struct.error, ValueError, zstandard.ZstdError, EOFError, IndexError)


def _read_raw(path: Path, salvage: bool) -> _RawFile:
    """Schemas, channels, messages and metadata of a file; stops at the first break."""
    raw = _RawFile()
    with open(path, "rb") as f:
        offset = 0
        try:
            reader = StreamReader(f, emit_chunks=True, validate_crcs=True,
                                  record_size_limit=max(path.stat().st_size, 1 << 20))
            for record in reader.records:
                if isinstance(record, Chunk):
                    inner = breakup_chunk(record, validate_crc=True)
                else:
                    inner = [record]
                for rec in inner:
                    if isinstance(rec, Schema):
                        raw.schemas[rec.id] = rec
                    elif isinstance(rec, Channel):
                        raw.channels[rec.id] = rec
                    elif isinstance(rec, Message):
                        raw.messages.append(rec)
                    elif isinstance(rec, Metadata):
                        raw.metadata[rec.name] = dict(rec.metadata)
                    elif isinstance(rec, Footer):
                        return raw
                offset = f.tell()
            raise EOFError("the records end without a footer")
        except _READ_ERRORS as cause:
            if offset == 0 and not isinstance(cause, mcap.exceptions.InvalidMagic) and path.stat().st_size >= 8:
                offset = 8  # the magic was fine: the first record broke
            problem = _describe_break(path, offset, cause)
            if isinstance(cause, mcap.exceptions.InvalidMagic):
                raise McapError(path, problem, 0) from cause  # nothing to salvage
            if not salvage:
                raise McapError(path, f"{problem}; {len(raw.messages)} complete messages precede it "
                                      "(read with salvage=True / --salvage to keep them)", offset) from cause
            log.warning("%s at byte %d: %s; salvaged %d complete messages before it",
                        path, offset, problem, len(raw.messages))
            return raw


def _split_topic(topic: str) -> tuple[str, str] | None:
    """``/<ns>/<relative>`` -> (ns, relative) for the simulator's topics, else None."""
    if not topic.startswith("/"):
        topic = "/" + topic
    match = _CAMERA_RE.match(topic)
    if match:
        return match["ns"].strip("/"), camera_topic(int(match["view"]), compressed=bool(match["compressed"]))
    for relative in (JOINT_STATES_TOPIC, STEP_INFO_TOPIC, ACTION_TOPIC):
        if topic == "/" + relative or topic.endswith("/" + relative):
            return topic[: -len(relative) - 1].strip("/"), relative
    return None


def _normal_type(name: str) -> str:
    pkg, _, base = _split_type(name)
    return f"{pkg}/msg/{base}"


def _assemble(path: Path, raw: _RawFile, num_views: int | None) -> list[Episode]:
    topics = sorted({c.topic for c in raw.channels.values()})
    by_namespace: dict[str, dict[str, Channel]] = defaultdict(dict)
    for channel in raw.channels.values():
        split = _split_topic(channel.topic)
        if split is None:
            continue
        ns, relative = split
        schema = raw.schemas.get(channel.schema_id)
        expected = topic_type(relative)
        if schema is None or _normal_type(schema.name) != expected:
            found = schema.name if schema is not None else "no schema"
            raise McapError(path, f"topic {channel.topic} has type {found}, expected {expected}")
        if channel.message_encoding != "cdr":
            raise McapError(path, f"topic {channel.topic} is encoded {channel.message_encoding!r}, expected 'cdr'")
        by_namespace[ns][relative] = channel
    meta = raw.metadata.get(METADATA_NAME, {})
    episodes: list[Episode] = []
    namespaces = [ns for ns, chans in by_namespace.items() if STEP_INFO_TOPIC in chans]
    if not namespaces:
        raise McapError(path, f"no step_info topic; topics present: {', '.join(topics) or 'none'}")
    for ns in sorted(namespaces):
        chans = by_namespace[ns]
        cameras = {int(m["view"]) for m in (_CAMERA_RE.match("/" + r) for r in chans) if m}
        views = num_views if num_views is not None else (
            int(meta["num_views"]) if meta.get("num_views") else len(cameras))
        absent = [full_topic(ns, camera_topic(k)) for k in range(views) if k not in cameras]
        absent += [full_topic(ns, r) for r in (JOINT_STATES_TOPIC, STEP_INFO_TOPIC, ACTION_TOPIC) if r not in chans]
        if views == 0 or absent:
            raise McapError(path, f"missing topics {', '.join(absent) or 'camera_<k>/image_raw'}; "
                                  f"topics present: {', '.join(topics)}")
        episodes += _assemble_namespace(path, raw, ns, chans, views, meta)
    return episodes


def _assemble_namespace(path: Path, raw: _RawFile, ns: str, chans: dict[str, Channel], views: int,
                        meta: dict[str, str]) -> list[Episode]:
    factory = DecoderFactory()
    role = {}
    for relative, channel in chans.items():
        match = _CAMERA_RE.match("/" + relative)
        view = int(match["view"]) if match else None
        if view is not None and (view >= views or (match["compressed"] and camera_topic(view) in chans)):
            continue  # a view beyond those used, or a compressed copy of a raw stream that is read instead
        role[channel.id] = (relative, view, factory.decoder_for("cdr", raw.schemas[channel.schema_id]))
    sync = StepSynchronizer(views, timeout_s=3600.0, max_pending=1 << 20)
    actions: dict[tuple[int, int], np.ndarray] = {}
    rejected: set[str] = set()
    steps: list[SyncedStep] = []
    for message in raw.messages:
        if message.channel_id not in role:
            continue
        relative, view, decode = role[message.channel_id]
        msg = decode(message.data)
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        done = None
        if view is not None:
            try:
                if hasattr(msg, "format"):  # sensor_msgs/CompressedImage
                    rgb = decode_compressed(msg.format, msg.data)
                else:
                    rgb = decode_image(msg.encoding, msg.height, msg.width, msg.step, msg.data)
            except ValueError as err:
                if relative not in rejected:
                    rejected.add(relative)
                    log.warning("%s: rejecting images on %s: %s", path, full_topic(ns, relative), err)
                continue
            done = sync.add_image(view, stamp, rgb, arrival_ns=message.log_time)
        elif relative == JOINT_STATES_TOPIC:
            done = sync.add_joint_state(stamp, msg.name, msg.position, msg.velocity, arrival_ns=message.log_time)
        elif relative == STEP_INFO_TOPIC:
            done = sync.add_step_info(stamp, msg, arrival_ns=message.log_time)
        else:
            actions[(int(msg.episode_index), int(msg.step_index))] = np.asarray(msg.data, dtype=np.float64)
        if done is not None:
            steps.append(done)
    dropped = sync.expire(np.iinfo(np.int64).max)
    by_episode: dict[int, list[SyncedStep]] = defaultdict(list)
    for step in steps:
        by_episode[step.episode_index].append(step)
    episodes = []
    for index in sorted(by_episode):
        ep_steps = sorted(by_episode[index], key=lambda s: s.step_index)
        ep_actions = {s: a for (e, s), a in actions.items() if e == index}
        episodes.append(Episode(str(path), ns, index, ep_steps, ep_actions, dict(meta)))
    for d in dropped:  # a dropped set counts against the episode whose stamps it falls among
        owners = [ep for ep in episodes if ep.steps[0].stamp_ns <= d.stamp_ns] or episodes[:1]
        for owner in owners[-1:]:
            owner.missing.update(d.missing)
    return episodes


def iter_episodes(paths: str | os.PathLike | Iterable[str | os.PathLike], salvage: bool = False,
                  num_views: int | None = None) -> Iterator[Episode]:
    """Yields the episodes of MCAP files (or of every ``*.mcap`` in a folder), file by file.

    Unfinished ``.part`` files in a folder (a recorder still writing, or killed) are skipped
    with a warning unless ``salvage``; named explicitly, they are read like any file.
    ``num_views`` defaults to the file's metadata record, else to the camera topics present.
    Raises :class:`McapError` for a file that is truncated or corrupt (unless ``salvage``),
    that lacks a needed topic (listing those present), or has a topic of the wrong type.
    """
    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    for path in _expand(paths, salvage):
        if not path.is_file():
            raise McapError(path, "no such file")
        yield from _assemble(path, _read_raw(path, salvage), num_views)


def read_episodes(paths: str | os.PathLike | Iterable[str | os.PathLike], salvage: bool = False,
                  num_views: int | None = None) -> list[Episode]:
    """All episodes of ``paths`` (see :func:`iter_episodes`)."""
    return list(iter_episodes(paths, salvage=salvage, num_views=num_views))


def _expand(paths: Iterable[str | os.PathLike], salvage: bool) -> list[Path]:
    """Files as given; a folder's ``*.mcap``, and its unfinished ``*.mcap.part`` when salvaging."""
    out: list[Path] = []
    for p in map(Path, paths):
        if not p.is_dir():
            out.append(p)
            continue
        out += sorted(p.glob(f"*{MCAP_SUFFIX}"))
        parts = sorted(p.glob(f"*{MCAP_SUFFIX}{PART_SUFFIX}"))
        if salvage:
            out += parts
        elif parts:
            log.warning("%s: skipping %d unfinished .part file(s) (%s); salvage=True reads them",
                        p, len(parts), ", ".join(f.name for f in parts))
    return out


def fill_replay(episodes: Iterable[Episode], replay: Any, action_low: np.ndarray | None = None,
                action_high: np.ndarray | None = None, frame_size: int | tuple[int, int] | None = None) -> int:
    """Adds the episodes' steps to a ``MultiViewReplay``; returns the transitions added.

    Each step goes in as dm_env gives it: its views, the action that led to it (the recorded
    answer to the previous step), its reward and discount. A step whose previous step or
    action is missing starts a new segment (added as ``first``), so no transition joins steps
    that were not consecutive. Actions are scaled from task units to [-1, 1] when the bounds
    are given; images are fitted to ``frame_size`` (default: the replay's frame shape).
    """
    if frame_size is None and getattr(replay, "frame_shape", None) is not None:
        frame_size = tuple(replay.frame_shape[:2])
    low = None if action_low is None else np.asarray(action_low, dtype=np.float64)
    high = None if action_high is None else np.asarray(action_high, dtype=np.float64)
    added = 0
    for episode in episodes:
        action_dim = getattr(replay, "action_dim", None) or (
            len(next(iter(episode.actions.values()))) if episode.actions else 1)
        previous: SyncedStep | None = None
        for step in episode.steps:
            views = np.stack([img if frame_size is None else fit_to(img, frame_size) for img in step.images])
            action = episode.actions.get(step.step_index - 1)
            joined = (previous is not None and not step.first and action is not None
                      and previous.step_index == step.step_index - 1)
            if joined:
                if low is not None and high is not None:
                    action = 2.0 * (action - low) / (high - low) - 1.0
                replay.add(views, action.astype(np.float32), float(step.reward), float(step.discount), False)
                added += 1
            else:
                replay.add(views, np.zeros(action_dim, np.float32), 0.0, 1.0, True)
            previous = step
            if step.last:
                previous = None
    return added
