"""What the VIBR-ROS nodes share, in one place and without ROS: the names of a simulator's
topics and service (relative to its namespace), their message types and QoS, stamp
conversions, and :class:`StepInfo`, the twin of ``vibr_msgs/StepInfo``.

Per step a simulator publishes K images on ``camera_<k>/image_raw``, each with its intrinsics on
``camera_<k>/camera_info`` (best effort, as camera drivers do), then ``joint_states`` and
``step_info`` (reliable), all with one ``header.stamp``;
it takes ``action`` and serves ``reset``. A recorder may store the images as image_transport's
compressed transport sends them, on ``camera_<k>/image_raw/compressed``.

Plain Python, so that the MCAP reader, the synchronizer and the learner import it without
rclpy (and the learner without the simulator); ``vibr_interface.ros`` holds the rclpy side:
QoS profiles, ``builtin_interfaces/Time`` stamps and messages made from the twin.
"""

from __future__ import annotations

import dataclasses
import re
import typing
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any, Callable, Mapping

# --- topics and service, relative to a simulator's namespace ------------------------------
JOINT_STATES_TOPIC = "joint_states"
STEP_INFO_TOPIC = "step_info"
ACTION_TOPIC = "action"
RESET_SERVICE = "reset"
STATE_TOPICS = (JOINT_STATES_TOPIC, STEP_INFO_TOPIC, ACTION_TOPIC)
COMPRESSED_SUFFIX = "/compressed"  # image_transport's compressed transport: <image topic>/compressed

# A camera topic, under any namespace, raw or compressed; a camera's intrinsics beside it.
_CAMERA_RE = re.compile(r"^(?P<ns>.*?)/camera_(?P<view>\d+)/image_raw(?P<compressed>/compressed)?$")
_CAMERA_INFO_RE = re.compile(r"^(?P<ns>.*?)/camera_(?P<view>\d+)/camera_info$")

# --- message types, as ROS names them (and MCAP schemas record them) ----------------------
IMAGE_TYPE = "sensor_msgs/msg/Image"
COMPRESSED_IMAGE_TYPE = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO_TYPE = "sensor_msgs/msg/CameraInfo"
IMAGE_TYPES = (IMAGE_TYPE, COMPRESSED_IMAGE_TYPE)
SENSOR_TYPES = (*IMAGE_TYPES, CAMERA_INFO_TYPE)  # what travels with sensor-data QoS
JOINT_STATE_TYPE = "sensor_msgs/msg/JointState"
STEP_INFO_TYPE = "vibr_msgs/msg/StepInfo"
ACTION_TYPE = "vibr_msgs/msg/ActionCommand"
_STATE_TYPES = {JOINT_STATES_TOPIC: JOINT_STATE_TYPE, STEP_INFO_TOPIC: STEP_INFO_TYPE, ACTION_TOPIC: ACTION_TYPE}


def camera_name(view: int) -> str:
    """``camera_<k>``: view ``k``'s name (its topics' first part; the synchronizer counts a
    missing image under it)."""
    return f"camera_{view}"


def camera_topic(view: int, compressed: bool = False) -> str:
    """Topic of view ``view`` (``.../compressed``: its ``sensor_msgs/CompressedImage`` stream)."""
    topic = f"{camera_name(view)}/image_raw"
    return compressed_topic(topic) if compressed else topic


def camera_info_topic(view: int) -> str:
    """Topic of view ``view``'s intrinsics (``sensor_msgs/CameraInfo``), beside its images, as
    a camera driver names it."""
    return f"{camera_name(view)}/camera_info"


def camera_info_of(relative: str) -> int | None:
    """The view of a camera_info topic given relative to its namespace; None for others."""
    match = _CAMERA_INFO_RE.match("/" + relative.lstrip("/"))
    return int(match["view"]) if match and not match["ns"] else None


def compressed_topic(image_topic: str) -> str:
    """The topic image_transport's compressed transport publishes ``image_topic`` on."""
    return image_topic.rstrip("/") + COMPRESSED_SUFFIX


def camera_of(relative: str) -> tuple[int, bool] | None:
    """(view, compressed) of a camera topic given relative to its namespace; None for others."""
    match = _CAMERA_RE.match("/" + relative.lstrip("/"))
    return (int(match["view"]), bool(match["compressed"])) if match and not match["ns"] else None


def full_topic(namespace: str, relative: str) -> str:
    """The absolute name ``/<namespace>/<relative>`` ("" or "/" for no namespace), as nodes
    resolve it and rosbag2 records it."""
    namespace = namespace.strip("/")
    return f"/{namespace}/{relative}" if namespace else f"/{relative}"


def split_topic(topic: str) -> tuple[str, str] | None:
    """``/<ns>/<relative>`` -> (ns, relative) for a simulator's topics, else None."""
    if not topic.startswith("/"):
        topic = "/" + topic
    match = _CAMERA_RE.match(topic)
    if match:
        return match["ns"].strip("/"), camera_topic(int(match["view"]), compressed=bool(match["compressed"]))
    match = _CAMERA_INFO_RE.match(topic)
    if match:
        return match["ns"].strip("/"), camera_info_topic(int(match["view"]))
    for relative in STATE_TOPICS:
        if topic == "/" + relative or topic.endswith("/" + relative):
            return topic[: -len(relative) - 1].strip("/"), relative
    return None


def topic_type(relative: str) -> str:
    """The message type of one of a simulator's topics (relative name); ValueError for others."""
    camera = camera_of(relative)
    if camera is not None:
        return COMPRESSED_IMAGE_TYPE if camera[1] else IMAGE_TYPE
    if camera_info_of(relative) is not None:
        return CAMERA_INFO_TYPE
    if relative not in _STATE_TYPES:
        raise ValueError(f"{relative!r} is not one of the simulator's topics "
                         f"(camera_<k>/image_raw[/compressed], camera_<k>/camera_info, {', '.join(STATE_TOPICS)})")
    return _STATE_TYPES[relative]


# --- task names -----------------------------------------------------------------------------
# The paper's action repeat of each DCS task (appendix F: 8 for cartpole, 2 for walker and finger,
# 4 otherwise): the simulator steps with it (vibr_sim.tasks), and train's budget counts a task's
# frames in it without importing the simulator (an attached learner never does).
DCS_ACTION_REPEATS: dict[str, int] = {"cartpole_swingup": 8, "walker_walk": 2, "cheetah_run": 4, "finger_spin": 2,
                                      "reacher_easy": 4, "ball_in_cup_catch": 4}

# A task is named as the simulator takes it (``vibr_sim.tasks``): a DCS or dm_control suite task
# (``walker_walk``), or a plug-in entry point ``package.module:factory`` / ``path/file.py:factory``.
# The learner only passes names on (its config, run directory, exported policy, reset response).
def canonical_task(name: str) -> str:
    """``name`` as it is passed on and stored: a plug-in's ``.py`` file path made absolute (a run
    evaluated or resumed from another directory finds it), anything else as given."""
    target, sep, factory = name.rpartition(":")
    if not sep or not target.endswith(".py"):
        return name
    return f"{Path(target).expanduser().absolute()}:{factory}"


def task_label(name: str) -> str:
    """A short, path-safe name of a task for file and folder names: ``walker_walk`` as it is, a
    plug-in as its module (or file stem) and factory (``two_link_rig.task-make_task``)."""
    target, sep, factory = name.rpartition(":")
    if sep:
        stem = Path(target).stem if target.endswith(".py") else target
        name = f"{stem}-{factory}"
    return re.sub(r"[^\w.-]+", "_", name).strip("._") or "task"


# --- QoS ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Qos:
    """A topic's QoS as data (keep last ``depth``, volatile); ``vibr_interface.ros`` makes the
    rclpy profile of it, the MCAP writer its ``offered_qos_profiles``."""

    best_effort: bool
    depth: int


IMAGE_QOS = Qos(best_effort=True, depth=5)    # ROS's sensor-data profile: a late frame is worth nothing
# (camera_info travels with it, as camera drivers send it)
STATE_QOS = Qos(best_effort=False, depth=10)  # joint_states, step_info, action: every one counts


def type_qos(type_name: str) -> Qos:
    """The QoS that messages of ``type_name`` travel with."""
    return IMAGE_QOS if type_name in SENSOR_TYPES else STATE_QOS


# --- stamps -------------------------------------------------------------------------------
NS_PER_S = 1_000_000_000


def stamp_ns(stamp: Any) -> int:
    """Nanoseconds of a ``builtin_interfaces/Time`` (anything with ``sec`` and ``nanosec``)."""
    return stamp.sec * NS_PER_S + stamp.nanosec


def stamp_fields(ns: int) -> dict[str, int]:
    """``{"sec", "nanosec"}`` of a ``builtin_interfaces/Time`` at ``ns`` nanoseconds."""
    sec, nanosec = divmod(int(ns), NS_PER_S)
    return {"sec": sec, "nanosec": nanosec}


# --- StepInfo -------------------------------------------------------------------------------
@dataclass
class StepInfo:
    """ROS-free twin of ``vibr_msgs/StepInfo``: its fields (less the header) in its order.

    The simulator's message, the synchronizer's step, the MCAP encoder and decoder are all
    made from these fields, so a field added to ``StepInfo.msg`` and here reaches all of them
    (give it a default: files recorded before it lack it). :meth:`of` reads them from anything
    that has them by name: a ``vibr_msgs/StepInfo``, a decoded MCAP message, a ``WorldStep``.
    """

    episode_index: int
    step_index: int
    reward: float
    discount: float
    first: bool
    last: bool
    task: str = ""
    action_repeat: int = 1
    observer_names: list[str] = field(default_factory=list)

    @classmethod
    def of(cls, source: Any = None, **values: Any) -> "StepInfo":
        """The fields from ``values`` (None counts as not given), else from ``source``'s
        attributes of the same name, else the defaults; each converted to its field's type."""
        given = {}
        for name, convert in _converters().items():
            value = values.get(name)
            if value is None:
                value = getattr(source, name, None)
            if value is not None:
                given[name] = convert(value)
        return StepInfo(**given)

    def info_fields(self) -> dict[str, Any]:
        """The StepInfo fields by name, as a message or a CDR encoder takes them."""
        return {name: getattr(self, name) for name in _converters()}


@cache
def _converters() -> Mapping[str, Callable[[Any], Any]]:
    """Each StepInfo field's conversion: ``int``, ``float``, ``bool``, ``str``, a list of them."""
    hints = typing.get_type_hints(StepInfo)
    converters: dict[str, Callable[[Any], Any]] = {}
    for f in dataclasses.fields(StepInfo):
        hint = hints[f.name]
        if typing.get_origin(hint) in (list, tuple):
            item = typing.get_args(hint)[0]
            converters[f.name] = lambda value, item=item: [item(v) for v in value]
        else:
            converters[f.name] = hint
    return converters
