"""``call_service`` over real DDS against a server in another process that loses or delays its
first answer: a lost response is asked for again, a slow server is not flooded, and the answer
used is always the last request's."""

from __future__ import annotations

import math
import time
from pathlib import Path

import pytest

import rclpy  # noqa: F401, E402 - a missing rclpy fails the DDS tier loudly, never skips it
from vibr_interface.ros import call_service  # noqa: E402
from vibr_msgs.srv import ResetEpisode  # noqa: E402

from tests.waiting import LiveLog, wait_for  # noqa: E402

PEER = Path(__file__).parent / "ros_peers" / "forgetful_server.py"


@pytest.fixture
def client(ros_node):
    return ros_node.create_client(ResetEpisode, "reset")


def start_server(processes, ros_env, client, *mode: str) -> LiveLog:
    log = LiveLog(processes.python([str(PEER), *mode], env=ros_env))
    log.wait_line(lambda line: line.strip() == "ready", 30, "the server to start")
    wait_for(client.service_is_ready, 30, "the reset service", log.proc, log)
    time.sleep(0.5)  # the server's side of the match too: what is tested here is a loss on purpose
    return log


def requests(log: LiveLog) -> int:
    return sum(line.startswith("request ") for line in list(log.lines))


def test_a_dropped_response_is_asked_for_again(client, processes, ros_env):
    log = start_server(processes, ros_env, client, "drop")
    started = time.monotonic()
    response = call_service(client, ResetEpisode.Request(seed=1), timeout_s=30, resend_after_s=1.0)
    assert response is not None and response.success
    assert response.episode_index == 2  # the second request's answer; the first was never sent
    # The server's line for a request may reach its log after the answer reached us.
    wait_for(lambda: requests(log) >= 2, 10, "the server's log of the second request", log.proc, log)
    assert requests(log) == 2
    assert time.monotonic() - started >= 1.0


def test_a_slow_server_gets_one_resend_and_its_last_answer_is_used(client, processes, ros_env):
    log = start_server(processes, ros_env, client, "slow", "2.5")
    response = call_service(client, ResetEpisode.Request(seed=1), timeout_s=30, resend_after_s=2.0)
    assert response is not None and response.episode_index == 2  # both served, in order: the last is current
    time.sleep(1.0)  # a third request would be taken at once now
    assert requests(log) == 2  # the first answer (at 2.5 s) stopped the resend due at 4 s; the second came at 5 s


def test_a_request_that_must_not_run_twice_is_sent_once_and_times_out(client, processes, ros_env):
    log = start_server(processes, ros_env, client, "drop")
    started = time.monotonic()
    response = call_service(client, ResetEpisode.Request(seed=1), timeout_s=2.5, resend_after_s=math.inf)
    assert response is None
    assert time.monotonic() - started >= 2.5
    assert requests(log) == 1
