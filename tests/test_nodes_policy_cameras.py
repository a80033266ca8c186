"""The policy node beside a rig of free-running cameras, over real DDS: three camera processes
(tests/ros_peers/free_camera.py), each with its own clock, a fixed stamp offset, +-10 ms of
jitter, one at 15 Hz, none stamped like another. The node acts at the control period from the
sets it joins (not silent, as an exact-stamp join is), goes on from the others when one camera
dies, takes it back when it returns, and sends the safe action when all die or when frames come
that never make a set."""

from __future__ import annotations

import signal
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tests.test_serving import make_policy
from tests.waiting import LiveLog, wait_for

PEER = Path(__file__).parent / "ros_peers" / "free_camera.py"
PERIOD_S = 0.08  # the policy's control period
SAFE = [0.5, 0.25]  # a safe action no untrained policy output equals
TOPICS = [f"cam_{k}/image_raw" for k in range(3)]
RIG = [(30.0, 0.0), (30.0, 4.0), (15.0, -7.0)]  # rate (Hz) and stamp offset (ms) of each camera
JITTER_MS = 10.0


@pytest.fixture(scope="module")
def rig_policy_file(tmp_path_factory) -> Path:
    return make_policy(tmp_path_factory.mktemp("policy") / "rig.pt", control_period_s=PERIOD_S)


class Listener:
    """The commands the node sends (with their arrival times) and its diagnostics."""

    def __init__(self) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor
        from std_msgs.msg import Float64MultiArray

        from vibr_interface.ros import BackgroundSpin

        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node("camera_rig_listener", context=self.context)
        self.heard: list[tuple[float, float, list[float]]] = []
        self.diagnostics: list = []
        self.node.create_subscription(Float64MultiArray, "forward_command_controller/commands", self._heard, 100)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self.diagnostics.append, 10)
        executor = SingleThreadedExecutor(context=self.context)
        executor.add_node(self.node)
        self.spin = BackgroundSpin(executor, name="camera-rig")

    def _heard(self, msg, info: dict) -> None:
        now = time.monotonic()  # the sender's publish time, on this host's monotonic clock
        sent = now - (time.time() - info["source_timestamp"] / 1e9)
        self.heard.append((now, sent, msg.data.tolist()))

    def since(self, t: float) -> list[tuple[float, bool]]:
        """(arrival, is the safe action) of each command since ``t``."""
        return [(at, bool(np.allclose(data, SAFE))) for at, _, data in list(self.heard) if at >= t]

    def sent_between(self, t0: float, t1: float) -> list[tuple[float, bool]]:
        """(the node's send time, is the safe action) of each command it sent in [t0, t1]: the
        node's own pacing, whatever delays this process's receiving thread on a loaded machine."""
        return [(sent, bool(np.allclose(data, SAFE))) for _, sent, data in list(self.heard) if t0 <= sent <= t1]

    def diagnosed(self) -> dict[str, str]:
        if not self.diagnostics:
            return {}
        (status,) = self.diagnostics[-1].status
        return {kv.key: kv.value for kv in status.values}

    def close(self) -> None:
        import rclpy

        self.spin.stop()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


@pytest.fixture
def listener(ros_env):
    listener = Listener()
    yield listener
    listener.close()


def start_camera(processes, ros_env, view: int, rate: float, offset_ms: float):
    proc = processes.start([sys.executable, str(PEER), TOPICS[view], str(rate), str(offset_ms), str(JITTER_MS),
                            "48", str(view)], env=ros_env)
    LiveLog(proc).wait_line(lambda line: "ready" in line, 30, f"camera {view} to start")
    return proc


def start_node(processes, ros_env, policy: Path, *params: str) -> LiveLog:
    args = ["--ros-args", "-p", f"policy:={policy}", "-p", f"image_topics:=[{', '.join(TOPICS)}]",
            "-p", f"safe_action:=[{SAFE[0]}, {SAFE[1]}]", "-p", "image_timeout_s:=0.5",
            "-p", "diagnostics_period_s:=0.25"]
    for param in params:
        args += ["-p", param]
    return LiveLog(processes.executable("vibr_learner", "policy", args, env=ros_env))


def acting(listener: Listener, log: LiveLog, timeout: float = 60.0) -> None:
    """Waits until the node sends the policy's actions with every camera live in its sets (on a
    loaded machine one camera's subscription can match seconds after the others')."""
    def policy_actions() -> bool:
        recent = listener.since(time.monotonic() - 1.0)
        diag = listener.diagnosed()
        return (len(recent) >= 5 and not any(safe for _, safe in recent)
                and all(diag.get(f"camera{k}_state") == "live" for k in range(len(TOPICS))))

    wait_for(policy_actions, timeout, "the node to act from all three cameras", log.proc, log)


def gaps(commands: list[tuple[float, bool]], start: float) -> np.ndarray:
    return np.diff([start] + [at for at, _ in commands])


def assert_paced(spacing: np.ndarray) -> None:
    """Commands at the control period: nine in ten within two periods of the one before, and none
    later than the watchdog would have been (this test's side of the wire runs at normal priority
    on a loaded machine, where its receiving thread now and then waits a few hundred ms)."""
    assert np.quantile(spacing, 0.9) <= 2 * PERIOD_S + 0.02, np.round(spacing, 3)
    assert spacing.max() < 0.5, np.round(spacing, 3)


def test_three_free_running_cameras_are_acted_on_at_the_control_period(rig_policy_file, listener, processes,
                                                                        ros_env):
    log = start_node(processes, ros_env, rig_policy_file)
    for view, (rate, offset) in enumerate(RIG):
        start_camera(processes, ros_env, view, rate, offset)
    acting(listener, log)
    start = time.monotonic()
    time.sleep(4.0)
    commands = listener.since(start)
    assert not any(safe for _, safe in commands), "the watchdog's safe action came while all cameras streamed"
    rate = len(commands) / (time.monotonic() - start)
    assert rate == pytest.approx(1 / PERIOD_S, abs=1.5), rate
    assert_paced(gaps(commands, start))
    diag = listener.diagnosed()
    assert [diag[f"camera{k}_state"] for k in range(3)] == ["live"] * 3, diag
    assert float(diag["camera2_rate_hz"]) == pytest.approx(15.0, rel=0.2), diag
    assert all(abs(float(diag[f"camera{k}_skew_ms"])) <= 40.0 for k in range(3)), diag


def test_a_camera_that_dies_leaves_the_set_and_returns_and_all_dead_is_the_safe_action(
        rig_policy_file, listener, processes, ros_env):
    log = start_node(processes, ros_env, rig_policy_file)
    cameras = [start_camera(processes, ros_env, view, rate, offset) for view, (rate, offset) in enumerate(RIG)]
    acting(listener, log)
    killed, logged = time.monotonic(), len(log.lines)
    processes.stop(cameras[1], sig=signal.SIGKILL)
    time.sleep(2.0)
    after = listener.since(killed)
    assert not any(safe for _, safe in after), "a safe action came though two cameras still stream"
    assert_paced(gaps(after, killed))
    wait_for(lambda: listener.diagnosed().get("camera1_state") == "silent", 10, "camera 1 reported silent")

    def said() -> list[str]:
        return [line for line in list(log.lines)[logged:] if "camera 1 (" in line]

    wait_for(lambda: said(), 10, "the log line of camera 1's failure", log.proc, log)
    time.sleep(0.5)  # frames of the others keep coming: the change must not be logged again
    assert len(said()) == 1 and "out of the set" in said()[0], said()  # its change of state is logged once

    cameras[1] = start_camera(processes, ros_env, 1, *RIG[1])
    wait_for(lambda: listener.diagnosed().get("camera1_state") == "live", 30, "camera 1 back in the set", log.proc,
             log)
    assert "back in the set" in log.text()

    acting(listener, log)
    for camera in cameras:
        processes.stop(camera, sig=signal.SIGKILL)
    killed = time.monotonic()  # the last camera is gone (stopping each waits for its exit, slow on a loaded machine)
    wait_for(lambda: any(safe for _, safe in listener.since(killed)), 10, "the safe action after all cameras died")
    first_safe = next(at for at, safe in listener.since(killed) if safe)
    assert first_safe - killed <= 0.5 + 0.1 + 0.15  # the image timeout, a watchdog period and the wire


def test_frames_that_never_make_a_set_bring_the_safe_action_not_silence(rig_policy_file, listener, processes,
                                                                          ros_env):
    log = start_node(processes, ros_env, rig_policy_file, "min_cameras:=3")
    for view, (rate, offset) in enumerate(RIG):  # stamps 300 ms apart: no set within the skew
        start_camera(processes, ros_env, view, rate, offset + 300.0 * (view - 1))
    wait_for(lambda: len(listener.since(0.0)) >= 10, 60, "commands from the node", log.proc, log)
    start = time.monotonic()
    time.sleep(2.5)  # the window's 2 s, and time for its last commands to arrive
    commands = listener.sent_between(start, start + 2.0)
    assert commands and all(safe for _, safe in commands)
    assert gaps(commands, start).max() <= 0.1 + 0.1  # the watchdog's period, with room for a loaded machine
    assert int(listener.diagnosed()["images"]) > 50  # the frames did come
