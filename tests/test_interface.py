"""The shared interface (vibr_interface): the StepInfo twin matches the message and survives
every path a step takes (ROS message, synchronizer, MCAP file), the names import without ROS,
the nodes' defaults use them, and no topic literal lives outside it."""

from __future__ import annotations

import ast
import dataclasses
import json
import re
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import yaml

from vibr_interface import (ACTION_TOPIC, IMAGE_QOS, JOINT_STATES_TOPIC, RESET_SERVICE, STATE_QOS, STEP_INFO_TOPIC,
                            StepInfo, camera_info_of, camera_info_topic, camera_of, camera_topic, full_topic,
                            split_topic, stamp_fields, stamp_ns, topic_type, type_qos)

REPO = Path(__file__).resolve().parents[1]
TWIN_FIELDS = [f.name for f in dataclasses.fields(StepInfo)]


def world_step(**extra):
    """A WorldStep-shaped step with numpy values, as the simulator's World returns them."""
    return SimpleNamespace(episode_index=np.int64(2), step_index=np.int64(5), reward=np.float32(0.5),
                           discount=np.float64(1.0), first=np.bool_(False), last=np.bool_(True), **extra)


def test_the_twin_has_the_fields_of_the_message_in_its_order():
    from vibr_msgs.msg import StepInfo as StepInfoMsg

    assert TWIN_FIELDS == [f for f in StepInfoMsg.get_fields_and_field_types() if f != "header"]


def test_a_message_made_from_the_twin_reads_back_field_for_field():
    from rclpy.serialization import deserialize_message, serialize_message
    from vibr_interface.ros import fill_step_info
    from vibr_msgs.msg import StepInfo as StepInfoMsg

    msg = fill_step_info(StepInfoMsg(), world_step(), task="cartpole_swingup", action_repeat=8,
                         observer_names=["C0-train-cam0-seed1"])
    back = StepInfo.of(deserialize_message(serialize_message(msg), StepInfoMsg))
    assert back == StepInfo(2, 5, 0.5, 1.0, False, True, "cartpole_swingup", 8, ["C0-train-cam0-seed1"])
    assert all(type(getattr(back, n)) is type(getattr(StepInfo.of(msg), n)) for n in TWIN_FIELDS)


def test_of_takes_given_values_over_attributes_and_defaults_for_the_rest():
    info = StepInfo.of(world_step(task="from the step"), task=None, action_repeat=4)
    assert (info.task, info.action_repeat, info.observer_names) == ("from the step", 4, [])
    assert isinstance(info.episode_index, int) and isinstance(info.reward, float) and info.last is True
    with pytest.raises(TypeError):
        StepInfo.of(SimpleNamespace(step_index=0))  # no episode_index, reward, ...


def test_every_twin_field_reaches_the_synced_step_and_an_mcap_file(tmp_path):
    from vibr_learner.episodes import EpisodeWriter, read_episodes
    from vibr_learner.observations.sync import StepSynchronizer, SyncedStep

    assert set(TWIN_FIELDS) <= {f.name for f in dataclasses.fields(SyncedStep)}
    written = []
    for t in range(3):
        info = StepInfo(0, t, 0.25 * t, 1.0, t == 0, t == 2, "reacher_easy", 4, ["C1-train-cam0-seed1"])
        sync = StepSynchronizer(1)
        sync.add_image(0, 100 + t, np.zeros((8, 8, 3), np.uint8))
        sync.add_joint_state(100 + t, ["a"], [0.0], [0.0])
        step = sync.add_step_info(100 + t, info)
        assert StepInfo.of(step) == info
        written.append(step)
    with EpisodeWriter(tmp_path / "ep") as writer:
        for step in written:
            writer.write_step(step, step.stamp_ns)  # task and action repeat from the step itself
            writer.write_action(step.stamp_ns, 0, step.step_index, [0.0])
    [episode] = read_episodes(tmp_path / "ep.mcap")
    assert [StepInfo.of(s) for s in episode.steps] == [StepInfo.of(s) for s in written]


def test_task_names_pass_on_with_a_plug_in_file_made_absolute_and_label_folders(tmp_path, monkeypatch):
    from vibr_interface import canonical_task, task_label

    monkeypatch.chdir(tmp_path)
    assert canonical_task("walker_walk") == "walker_walk" and task_label("walker_walk") == "walker_walk"
    assert canonical_task("rigs.arm:make") == "rigs.arm:make" and task_label("rigs.arm:make") == "rigs.arm-make"
    assert canonical_task("rigs/arm.py:make") == f"{tmp_path}/rigs/arm.py:make"
    assert task_label(canonical_task("rigs/arm.py:make")) == "arm-make"
    assert task_label("my rig/arm v2.py:make") == "arm_v2-make"


def test_topic_names_resolve_and_split_back():
    assert camera_topic(3) == "camera_3/image_raw"
    assert camera_topic(1, compressed=True) == "camera_1/image_raw/compressed"
    assert camera_of("camera_3/image_raw/compressed") == (3, True) and camera_of("robot/camera_3/image_raw") is None
    assert camera_info_topic(2) == "camera_2/camera_info" and camera_info_of("camera_2/camera_info") == 2
    assert camera_of(camera_info_topic(2)) is None and camera_info_of(camera_topic(2)) is None
    assert topic_type(camera_info_topic(0)) == "sensor_msgs/msg/CameraInfo"
    assert type_qos(topic_type(camera_info_topic(0))) == type_qos(topic_type(camera_topic(0)))  # sensor data
    assert full_topic("", STEP_INFO_TOPIC) == "/step_info" and full_topic("/a/b/", ACTION_TOPIC) == "/a/b/action"
    for ns in ("", "sim0", "robots/sim1"):
        for relative in (camera_topic(0), camera_topic(2, True), camera_info_topic(1), JOINT_STATES_TOPIC,
                         STEP_INFO_TOPIC, ACTION_TOPIC):
            assert split_topic(full_topic(ns, relative)) == (ns, relative)
            topic_type(relative)
    assert split_topic(full_topic("sim0", RESET_SERVICE)) is None
    with pytest.raises(ValueError, match="not one of the simulator's topics"):
        topic_type("camera_0/image")
    assert stamp_ns(SimpleNamespace(**stamp_fields(1_765_000_000_123_456_789))) == 1_765_000_000_123_456_789


def test_the_rclpy_profiles_are_sensor_data_for_images_and_reliable_for_the_rest():
    from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
    from vibr_interface.ros import IMAGE_PROFILE, STATE_PROFILE, qos_profile

    assert IMAGE_PROFILE == qos_profile_sensor_data and IMAGE_QOS.depth == qos_profile_sensor_data.depth
    assert STATE_PROFILE == QoSProfile(depth=STATE_QOS.depth)
    assert STATE_PROFILE.reliability == ReliabilityPolicy.RELIABLE
    assert qos_profile(IMAGE_QOS, depth=100).reliability == ReliabilityPolicy.BEST_EFFORT


def test_the_names_the_sync_and_the_mcap_reader_import_without_ros():
    code = ("import sys, json, vibr_interface, vibr_learner.observations.sync, vibr_learner.episodes; "
            "print(json.dumps(sorted(m for m in sys.modules if m.split('.')[0] in "
            "('rclpy', 'vibr_msgs', 'builtin_interfaces', 'vibr_sim'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert json.loads(out) == []


def test_the_nodes_default_topics_are_the_interface_names():
    config = REPO / "src" / "vibr_learner" / "config"
    policy = yaml.safe_load((config / "policy.yaml").read_text())["/**"]["ros__parameters"]
    assert (policy["image_topics"], policy["step_info_topic"], policy["action_topic"]) == (
        [camera_topic(0)], STEP_INFO_TOPIC, ACTION_TOPIC)


_TOPIC_LITERAL = re.compile(r"^/?([\w/]*/)?(camera_\d+/image_raw(/compressed)?|joint_states|step_info)$")
_NAMING_CALLS = {"create_publisher", "create_subscription", "create_client", "create_service", "resolve_topic_name",
                 "count_publishers", "count_subscribers", "full_topic"}


def topic_literals(path: Path) -> list[str]:
    """String constants of ``path`` that are topic names: whole strings shaped like a camera
    topic, joint_states or step_info, and any string passed where a topic is named."""
    tree = ast.parse(path.read_text())
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and _TOPIC_LITERAL.match(node.value):
            found.append(f"{path.relative_to(REPO)}:{node.lineno}: {node.value!r}")
        elif isinstance(node, ast.JoinedStr) and any(
                isinstance(v, ast.Constant) and re.search(r"camera_$|/image_raw", v.value) for v in node.values):
            found.append(f"{path.relative_to(REPO)}:{node.lineno}: an f-string camera topic")
        elif isinstance(node, ast.Call) and getattr(node.func, "attr", getattr(node.func, "id", "")) in _NAMING_CALLS:
            found += [f"{path.relative_to(REPO)}:{node.lineno}: {a.value!r} named as a topic" for a in node.args
                      if isinstance(a, ast.Constant) and a.value in (ACTION_TOPIC, RESET_SERVICE)]
    return found


def test_no_topic_name_is_spelled_outside_the_interface():
    interface = REPO / "src" / "vibr_interface"
    files = [p for d in ("src", "benchmarks", "experiments") for p in (REPO / d).rglob("*.py")
             if interface not in p.parents]
    assert len(files) > 40
    assert [hit for path in files for hit in topic_literals(path)] == []
