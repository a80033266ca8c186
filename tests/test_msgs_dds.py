"""Every vibr_msgs type crosses real DDS between two processes intact."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

import rclpy  # noqa: F401, E402 - a missing rclpy fails the DDS tier loudly, never skips it
from vibr_interface.ros import call_service  # noqa: E402
from vibr_msgs.msg import ActionCommand, StepInfo  # noqa: E402
from vibr_msgs.srv import ResetEpisode  # noqa: E402

from tests.waiting import wait_for  # noqa: E402

PEER = Path(__file__).parent / "ros_peers" / "msgs_echo.py"


@pytest.fixture
def echo_peer(ros_env, processes):
    proc = processes.python([str(PEER)], env=ros_env)
    assert proc.stdout.readline().strip() == "ready", "echo peer did not start"
    return proc


def _round_trip(node, msg_type, msg, topic_in: str, topic_out: str):
    received = []
    node.create_subscription(msg_type, topic_out, received.append, 10)
    pub = node.create_publisher(msg_type, topic_in, 10)
    wait_for(lambda: pub.get_subscription_count() > 0, 20, f"the peer to subscribe to {topic_in}")
    # The peer's publisher must match our subscription too before anything is echoed.
    wait_for(lambda: node.count_publishers(topic_out) > 0, 20, f"the peer to publish {topic_out}")
    time.sleep(0.2)
    pub.publish(msg)
    wait_for(lambda: received, 10, f"the echo on {topic_out}")
    return received[0]


def test_step_info_round_trip(echo_peer, ros_node):
    msg = StepInfo()
    msg.header.stamp.sec, msg.header.stamp.nanosec = 12, 345
    msg.header.frame_id = "world"
    msg.episode_index, msg.step_index = 7, 124
    msg.reward, msg.discount = 0.75, 1.0
    msg.first, msg.last = False, True
    msg.task, msg.action_repeat = "cartpole_swingup", 8
    msg.observer_names = ["C0-train-cam0-seed0", "C2-train-cam0-seed1"]
    back = _round_trip(ros_node, StepInfo, msg, "step_info_in", "step_info_out")
    assert back == msg


def test_action_command_round_trip(echo_peer, ros_node):
    msg = ActionCommand()
    msg.header.stamp.sec, msg.header.stamp.nanosec = 3, 999
    msg.episode_index, msg.step_index = 2, 5
    msg.data = [0.5, -1.0, 0.25]
    back = _round_trip(ros_node, ActionCommand, msg, "action_in", "action_out")
    assert back == msg
    assert list(back.data) == [0.5, -1.0, 0.25]


def test_reset_episode_service(echo_peer, ros_node):
    client = ros_node.create_client(ResetEpisode, "reset")
    assert client.wait_for_service(timeout_sec=20), "reset service never appeared"
    request = ResetEpisode.Request(seed=41, domains=["C0", "C3"], split="eval")
    response = call_service(client, request, timeout_s=10)  # sent again if Fast DDS drops the answer
    assert response is not None, "no response from the reset service"
    assert response.success
    assert response.message == "seed=41 split=eval"
    assert response.episode_index == 42
    assert list(response.observer_names) == ["C0-eval", "C3-eval"]
