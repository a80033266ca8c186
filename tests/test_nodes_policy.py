"""The policy node (vibr_learner.nodes.policy), a separate process over real DDS, on real exported
policies: a padded bgr8 camera gets the core's action (tests/test_serving.py), unsupported
encodings are rejected once per topic, the watchdog publishes the safe action when the camera
stops, NaN is never published, latency diagnostics appear on /diagnostics, bad parameters end it
with one line, and, in closed loop, it alone drives a lockstep vibr_sim node from camera_0 (or
ensembling both cameras), action for action what the core computes; as a managed node, driven
as an operator does.
"""

from __future__ import annotations

import itertools
import math
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from tests.test_observations_images import encode
from tests.test_serving import camera_frames, camera_stamps, make_policy, serve, spacings_ms
from vibr_learner.serving.server import Observation, PolicyServer, StepMark
from vibr_learner.training.export import load_policy


# --- the node, a separate process over real DDS -----------------------------------------------

import rclpy  # noqa: E402 - a missing rclpy fails the DDS tier loudly, never skips it
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.qos import qos_profile_sensor_data  # noqa: E402
from sensor_msgs.msg import CompressedImage, Image  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402
from vibr_interface.ros import SERVICE_RESEND_AFTER_S, BackgroundSpin, call_service  # noqa: E402
from vibr_msgs.msg import ActionCommand, StepInfo  # noqa: E402

from tests.test_observations_images import photo, psnr  # noqa: E402
from tests.waiting import LiveLog, wait_for  # noqa: E402
from vibr_learner.observations.images import decode_compressed, encode_compressed  # noqa: E402


OUTPUTS = ("/action", "/forward_command_controller/commands")  # the node's outputs, as it logs them


class Rig:
    """The test's side of the wire: a camera publisher and subscribers to everything the node says."""

    def __init__(self) -> None:
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node("policy_test_rig", context=self.context)
        self.actions: list[ActionCommand] = []
        self.commands: list[Float64MultiArray] = []
        self.heard: list[tuple[float, list[float]]] = []  # each command with its arrival (monotonic s)
        self.diagnostics: list[DiagnosticArray] = []
        self.action_sub = self.node.create_subscription(ActionCommand, "action", self.actions.append, 50)
        self.command_sub = self.node.create_subscription(Float64MultiArray, "forward_command_controller/commands",
                                                         self._on_command, 50)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self.diagnostics.append, 10)
        self.camera = self.node.create_publisher(Image, "camera_0/image_raw", qos_profile_sensor_data)
        self.compressed = self.node.create_publisher(CompressedImage, "camera_0/image_raw/compressed",
                                                     qos_profile_sensor_data)
        self.step_info = None  # a simulator's step info, made by simulate_steps()
        executor = SingleThreadedExecutor(context=self.context)
        executor.add_node(self.node)
        self.spin = BackgroundSpin(executor, name="camera-rig")

    def _on_command(self, msg: Float64MultiArray) -> None:
        self.heard.append((time.monotonic(), msg.data.tolist()))
        self.commands.append(msg)

    def diagnosed(self) -> dict[str, str]:
        """The values of the node's last /diagnostics status, with its message as ``message``."""
        if not self.diagnostics:
            return {}
        (status,) = self.diagnostics[-1].status
        return {"message": status.message, **{kv.key: kv.value for kv in status.values}}

    def simulate_steps(self) -> None:
        """Publishes step info as a simulator does, so the node joins each image to its step."""
        self.step_info = self.node.create_publisher(StepInfo, "step_info", 10)

    def wait_for_node(self, proc, camera=None) -> LiveLog:
        """Waits until the node's topics are matched both ways (the node logs when a subscriber
        matches its outputs: an answer published before that would be lost) and returns its log."""
        camera = camera or self.camera
        log = LiveLog(proc)

        def matched() -> bool:
            # Matched (not merely seen in the graph): its subscriptions to our camera (and step
            # info), our subscriptions to its outputs, and its outputs to our subscriptions.
            return (camera.get_subscription_count() > 0 and self.action_sub.get_publisher_count() > 0
                    and self.command_sub.get_publisher_count() > 0
                    and (self.step_info is None or self.step_info.get_subscription_count() > 0)
                    and all(f"{topic}: a subscriber matched" in log.text() for topic in OUTPUTS))

        wait_for(matched, 30, "the policy node's topics to match", proc, log)
        return log

    def send(self, encoding: str, height: int, width: int, step: int, data: bytes, stamp_ns: int) -> None:
        msg = Image(height=height, width=width, encoding=encoding, step=step, data=data)
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
        msg.header.frame_id = "camera_optical"
        self.camera.publish(msg)

    def exchange(self, encoding: str, height: int, width: int, step: int, data: bytes, stamp_ns: int,
                 timeout: float = 15.0) -> ActionCommand:
        """Sends an image and returns its action (see ``answer``)."""
        return self.answer(lambda: self.send(encoding, height, width, step, data, stamp_ns), stamp_ns, timeout)

    def answer(self, publish, stamp_ns: int, timeout: float = 15.0) -> ActionCommand:
        """Calls ``publish``, which sends an image stamped ``stamp_ns``, and returns its action,
        sending it again each second it is not answered: images are best effort, and a loaded
        machine does lose one now and then (the node ignores a copy of a stamp it has answered).
        The node takes images in order, so once it is answered every image before it was handled."""
        deadline = time.monotonic() + timeout
        while True:
            publish()
            try:
                return self.action_for(stamp_ns, timeout=1.0)
            except AssertionError:
                if time.monotonic() > deadline:
                    raise

    def action_for(self, stamp_ns: int, timeout: float = 10.0) -> ActionCommand:
        def found():
            return next((a for a in list(self.actions)
                         if a.header.stamp.sec * 1_000_000_000 + a.header.stamp.nanosec == stamp_ns), None)

        wait_for(lambda: found() is not None, timeout, f"the action for stamp {stamp_ns}")
        return found()

    def close(self) -> None:
        self.spin.stop()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


@pytest.fixture
def rig(ros_env):
    rig = Rig()
    yield rig
    rig.close()


def start_policy_node(processes, ros_env, policy: Path, *params: str):
    args = ["--ros-args", "-p", f"policy:={policy}"]
    for param in params:
        args += ["-p", param]
    return processes.executable("vibr_learner", "policy", args, env=ros_env)


def test_node_serves_a_padded_bgr8_camera_like_the_core_and_rejects_bad_encodings(
        policy_file, rig, processes, ros_env):
    proc = start_policy_node(processes, ros_env, policy_file, "diagnostics_period_s:=0.5",
                             "image_timeout_s:=30.0", "gap_timeout_s:=30.0")  # no watchdog, no restarts
    node_log = rig.wait_for_node(proc)
    # 320x240 keeps the frames below Fast DDS's default 512 KiB shared-memory segment, which
    # larger best-effort images need config/fastdds_large_images.xml for (docs/deployment.md).
    height, width, padding = 240, 320, 32
    frames = camera_frames(4, height, width)
    expected = serve(PolicyServer(load_policy(policy_file, device="cpu")),
                     [("rgb8", width * 3, f.tobytes()) for f in frames], height, width)
    stamp0 = 1_700_000_000_000_000_000
    for i, frame in enumerate(frames):
        if i == 2:  # unusable images in between: rejected, nothing published, nothing lost
            for _ in range(3):  # best effort may lose one; two suffice to see "once per topic"
                rig.send("yuv422", height, width, width * 2, bytes(height * width * 2), stamp0 - 1)
                time.sleep(0.03)
        stamp = stamp0 + i * 33_000_000
        action = rig.exchange("bgr8", height, width, *encode(frame, "bgr8", padding), stamp)
        np.testing.assert_allclose(action.data, expected[i], rtol=1e-5, atol=1e-6)
        assert action.header.frame_id == "camera_optical"
    assert not any(a.header.stamp.sec * 1_000_000_000 + a.header.stamp.nanosec == stamp0 - 1 for a in rig.actions)
    wait_for(lambda: len(rig.commands) >= 4, 5, "the forward controller commands")
    np.testing.assert_allclose([c.data for c in rig.commands[:4]], expected, rtol=1e-5, atol=1e-6)

    def diagnosed():
        for array in list(rig.diagnostics):
            values = {kv.key: kv.value for status in array.status for kv in status.values}
            if values.get("actions") == "4" and int(values.get("images_rejected", 0)) >= 2:
                return values
        return None

    wait_for(lambda: diagnosed() is not None, 5, "diagnostics counting 4 actions and 2 rejected images")
    values = diagnosed()
    assert float(values["latency_p99_ms"]) >= float(values["latency_p50_ms"]) > 0
    assert values["latency_samples"] == "4" and values["nonfinite_outputs"] == "0"
    processes.stop(proc)
    log = node_log.text()
    assert log.count("rejecting images on /camera_0/image_raw") == 1, log
    assert "unsupported image encoding 'yuv422'" in log


def test_node_sends_the_safe_action_at_the_watchdog_period_while_the_camera_is_silent(policy_file, rig, processes,
                                                                                     ros_env):
    """Over DDS, timed by the node's own stamps (images are stamped when sent, the watchdog's
    actions when published): before the first image the safe action goes to the command topic
    only (an ActionCommand would answer an observation there is none of); once the camera stops,
    the first safe ActionCommand is stamped more than the timeout and at most the timeout plus
    two periods after the last image it served (one period for the check, one for delivery and
    scheduling on a loaded machine), and the next ones one period apart on average; when images
    return they are served again and no safe action comes between them."""
    timeout, period, safe = 1.0, 0.2, [0.5, 0.25]
    proc = start_policy_node(processes, ros_env, policy_file, f"safe_action:={safe}",
                             f"image_timeout_s:={timeout}", f"watchdog_period_s:={period}")
    node_log = rig.wait_for_node(proc)
    wait_for(lambda: sum(c.data.tolist() == safe for c in list(rig.commands)) >= 3, 30,
             "the safe action before the first image")
    assert not rig.actions
    frame = camera_frames(1, 48, 64)[0].tobytes()

    def camera(seconds: float) -> set[int]:
        """Sends the frame at 20 Hz for ``seconds``, stamped when sent; returns the stamps."""
        stamps, end = set(), time.monotonic() + seconds
        while time.monotonic() < end:
            stamps.add(time.time_ns())
            rig.send("rgb8", 48, 64, 64 * 3, frame, max(stamps))
            time.sleep(0.05)
        return stamps

    def served(stamps: set[int]) -> list[int]:
        """Indices in ``rig.actions`` of the actions that answer images of ``stamps``."""
        return [i for i, a in enumerate(list(rig.actions)) if stamp_of(a) in stamps]

    first_images = camera(1.0)
    wait_for(lambda: served(first_images), 10, "the node to serve the camera")
    wait_for(lambda: sum(a.data.tolist() == safe for a in list(rig.actions)) >= 7, 30,
             "seven safe actions after the camera stopped")
    actions = list(rig.actions)
    answered = served(first_images)
    last = actions[answered[-1]]
    assert all(a.data.tolist() != safe for a in actions[answered[0]:answered[-1] + 1])  # none while served
    silence = actions[answered[-1] + 1:]
    assert all(a.data.tolist() == safe for a in silence)
    assert all((a.episode_index, a.step_index) == (last.episode_index, last.step_index) for a in silence)
    stamps = np.array([stamp_of(a) for a in silence], np.int64) / 1e9
    first, spacing = stamps[0] - stamp_of(last) / 1e9, np.diff(stamps)
    print(f"watchdog (timeout {timeout} s, period {period} s): first safe action {first:.3f} s after the last "
          f"image served, spacing median {np.median(spacing):.3f} s, range {spacing.min():.3f}-{spacing.max():.3f} s",
          file=sys.stderr)
    assert timeout < first <= timeout + 2 * period, first
    assert abs(stamps[-1] - stamps[0] - len(spacing) * period) <= 1.5 * period, spacing  # one per period
    assert np.median(spacing) == pytest.approx(period, rel=0.25), spacing

    later_images = camera(1.0)  # images return
    wait_for(lambda: served(later_images), 10, "the node to serve the camera again")
    answered = served(later_images)
    assert len(answered) >= 5 and all(a.data.tolist() != safe for a in list(rig.actions)[answered[0]:answered[-1] + 1])
    assert [0.5, 0.25] in [c.data.tolist() for c in rig.commands]
    processes.stop(proc)
    log = node_log.text()
    assert log.count("publishing the safe action [0.5, 0.25]") == 2, log  # before the first image, and once here
    assert log.count("images arrive again") == 2, log


def stamp_of(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def stream(publish, stamps: list[int], frames: list) -> None:
    """Publishes ``frames[i]`` stamped ``stamps[i]`` at the times the stamps say, as a camera does."""
    start = time.monotonic()
    for stamp, frame in zip(stamps, frames):
        delay = start + (stamp - stamps[0]) / 1e9 - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        publish(frame, stamp)


def core_actions(policy_file: Path, frames: list[np.ndarray], stamps: list[int]) -> np.ndarray:
    """What a fresh core acting on exactly these frames (one stack, no restarts) answers."""
    server = PolicyServer(load_policy(policy_file, device="cpu"), gap_timeout_s=1e6)
    return np.stack([server.act(Observation(s, server.frame("rgb8", *f.shape[:2], f.shape[1] * 3, f.tobytes())[None]),
                                (s - stamps[0]) / 1e9).action for f, s in zip(frames, stamps)])


@pytest.fixture(scope="module")
def paced_policy_file(tmp_path_factory) -> Path:
    return make_policy(tmp_path_factory.mktemp("policy") / "paced.pt", control_period_s=0.08)


@pytest.mark.parametrize("rate_hz", [30.0, 100.0, 10.0])
def test_node_acts_at_the_trained_control_period_whatever_the_camera_rate(rate_hz, paced_policy_file, rig,
                                                                           processes, ros_env):
    """A policy trained at 80 ms beside cameras at 30 and 100 Hz acts at 12.5 Hz on frames 80 +- 20 ms
    apart (what each action's frame stack holds, checked against the core on exactly those frames);
    beside a 10 Hz camera it says so and acts on every frame."""
    proc = start_policy_node(processes, ros_env, paced_policy_file, "image_timeout_s:=30.0",
                             "gap_timeout_s:=30.0", "diagnostics_period_s:=0.5")
    node_log = rig.wait_for_node(proc)
    seconds = 4.0
    stamps = camera_stamps(rate_hz, seconds, start_ns=time.time_ns())
    frames = camera_frames(len(stamps), 48, 64)
    by_stamp = dict(zip(stamps, frames))
    # Once the node answers a frame its subscription has matched our camera (a best-effort reader
    # drops frames of a writer it has not matched yet, which this side cannot see). Stamped after
    # the stream, that frame makes the stream's first go backwards: the pacer's grid and the frame
    # stack start again there, as at start-up.
    rig.exchange("rgb8", 48, 64, 64 * 3, frames[0].tobytes(), stamps[-1] + 100_000_000_000)
    stream(lambda f, s: rig.send("rgb8", 48, 64, 64 * 3, f.tobytes(), s), stamps, frames)
    # One more frame a second later, which the node acts on: once answered, all before it were handled.
    rig.exchange("rgb8", 48, 64, 64 * 3, frames[-1].tobytes(), stamps[-1] + 1_000_000_000)
    acted = sorted(stamp_of(a) for a in list(rig.actions) if stamps[0] <= stamp_of(a) <= stamps[-1])
    assert acted and acted[0] == stamps[0] and set(acted) <= set(stamps)
    rate = (len(acted) - 1) / ((acted[-1] - acted[0]) / 1e9)
    gaps = spacings_ms(acted)
    if rate_hz < 12.5:
        assert rate == pytest.approx(rate_hz, abs=0.5) and len(acted) >= 0.9 * len(stamps)
    else:
        assert rate == pytest.approx(12.5, abs=1.0), (rate, gaps)
        # A frame lost on the way (best effort) moves one choice to the next frame, no further.
        assert np.mean(np.abs(gaps - 80.0) <= 20.0 + 1e-3) >= 0.95, sorted(np.round(gaps, 1))
    # Each action is the policy on a stack of the acted frames only, one period apart.
    answers = {stamp_of(a): np.asarray(a.data) for a in list(rig.actions)}
    np.testing.assert_allclose(np.stack([answers[s] for s in acted]),
                               core_actions(paced_policy_file, [by_stamp[s] for s in acted], acted),
                               rtol=1e-5, atol=1e-6)
    processes.stop(proc)
    log = node_log.text()
    assert "acting every 80 ms on the newest frame" in log, log
    assert ("slower than the control period 80 ms" in log) == (rate_hz < 12.5), log


def test_node_decodes_jpeg_compressed_images_and_answers_at_the_trained_period(paced_policy_file, rig,
                                                                                processes, ros_env):
    proc = start_policy_node(processes, ros_env, paced_policy_file, "image_transport:=compressed",
                             "image_timeout_s:=30.0", "gap_timeout_s:=30.0")
    node_log = rig.wait_for_node(proc, camera=rig.compressed)
    assert rig.camera.get_subscription_count() == 0  # the raw topic is not what it listens to
    picture = photo(480, 640)
    stamps = camera_stamps(30.0, 3.0, start_ns=time.time_ns())
    frames = [np.ascontiguousarray(np.roll(picture, 4 * i, axis=1)) for i in range(len(stamps))]  # a moving scene
    compressed = [encode_compressed(f, "jpeg", jpeg_quality=90) for f in frames]
    for (format, data), raw in zip(compressed[:5], frames):
        assert psnr(decode_compressed(format, data), raw) >= 30.0  # within JPEG's error at quality 90

    def publish(item, stamp):
        msg = CompressedImage(format=item[0], data=item[1])
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
        rig.compressed.publish(msg)

    stream(publish, stamps, compressed)
    last = stamps[-1] + 1_000_000_000  # one more frame, acted on once all before it were handled
    rig.answer(lambda: publish(compressed[-1], last), last)
    acted = sorted(stamp_of(a) for a in list(rig.actions) if stamp_of(a) <= stamps[-1])
    rate = (len(acted) - 1) / ((acted[-1] - acted[0]) / 1e9)
    assert rate == pytest.approx(12.5, abs=1.0), (rate, spacings_ms(acted))
    # The node acted on the decoded JPEG frames, as the core does.
    decoded = {s: decode_compressed(*c) for s, c in zip(stamps, compressed)}
    answers = {stamp_of(a): np.asarray(a.data) for a in list(rig.actions)}
    np.testing.assert_allclose(np.stack([answers[s] for s in acted]),
                               core_actions(paced_policy_file, [decoded[s] for s in acted], acted),
                               rtol=1e-5, atol=1e-6)
    processes.stop(proc)
    assert "(compressed)" in node_log.text()


def test_beside_a_simulator_a_repeated_step_is_answered_again_and_the_watchdog_answers_none(
        paced_policy_file, rig, processes, ros_env):
    """A lockstep simulator that publishes its step again (its action subscription matched after
    the answer went out) gets the same answer again; the watchdog's safe action goes to the
    command topic only, so it never advances a lockstep simulator by itself."""
    rig.simulate_steps()
    proc = start_policy_node(processes, ros_env, paced_policy_file, "safe_action:=[0.5, 0.25]",
                             "image_timeout_s:=0.5", "watchdog_period_s:=0.05")
    node_log = rig.wait_for_node(proc)
    frame = camera_frames(1, 48, 64)[0]
    stamp = time.time_ns()

    def publish_step() -> None:
        rig.send("rgb8", 48, 64, 64 * 3, frame.tobytes(), stamp)
        info = StepInfo(episode_index=3, step_index=0, first=True, task="test_task", action_repeat=8)
        info.header.stamp.sec, info.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
        rig.step_info.publish(info)

    deadline = time.monotonic() + 15
    while not rig.actions:  # images are best effort: publish the step until it is answered
        assert time.monotonic() < deadline, "no answer to the step"
        publish_step()
        time.sleep(0.2)
    # A spacing, not a wait for an event: a copy is answered again at most every 0.1 s after the last answer.
    time.sleep(0.3)
    answered = len(rig.actions)
    publish_step()  # the simulator publishes its step again: it did not get the answer
    wait_for(lambda: len(rig.actions) > answered, 5, "the answer again")
    first, again = rig.actions[0], rig.actions[-1]
    assert (again.episode_index, again.step_index) == (first.episode_index, first.step_index) == (3, 0)
    assert again.data.tolist() == first.data.tolist() and stamp_of(again) == stamp_of(first) == stamp
    # The camera stops: the safe action goes out on the command topic, never as an ActionCommand.
    count, commands = len(rig.actions), len(rig.commands)
    # Five times (the watchdog's every 50 ms), each of which would have sent an ActionCommand too.
    wait_for(lambda: [c.data.tolist() for c in list(rig.commands)[commands:]].count([0.5, 0.25]) >= 5, 10,
             "the safe action five times")
    assert len(rig.actions) == count and all(a.data.tolist() != [0.5, 0.25] for a in rig.actions)
    processes.stop(proc)
    log = node_log.text()
    assert "on the command topic only" in log, log


def test_node_never_publishes_a_nan_action(nan_policy_file, rig, processes, ros_env):
    proc = start_policy_node(processes, ros_env, nan_policy_file, "image_timeout_s:=5.0")
    node_log = rig.wait_for_node(proc)
    frame = camera_frames(1, 48, 64)[0]
    for i in range(3):
        assert rig.exchange("rgb8", 48, 64, 64 * 3, frame.tobytes(), 10 + i).data.tolist() == [0.0, 0.0]
    assert all(np.all(np.isfinite(c.data)) for c in rig.commands)
    rig.node.destroy_subscription(rig.action_sub)  # the controller goes: the node says so
    node_log.wait_line(lambda line: "/action: no subscriber left" in line, 15, "the warning that /action has none")
    processes.stop(proc)
    log = node_log.text()
    assert "is not a finite action of size 2; sent the safe action [0.0, 0.0]" in log, log


@pytest.fixture(scope="module")
def named_policy_file(tmp_path_factory) -> Path:
    """A policy whose metadata names its two actuators, cart then pole."""
    return make_policy(tmp_path_factory.mktemp("policy") / "named.pt", actuator_names=["cart", "pole"])


@pytest.mark.parametrize("params, message", [
    ((), "parameter 'policy' (the exported policy file) is required"),
    (("policy:=/nonexistent/policy.pt",), "/nonexistent/policy.pt: not a loadable exported policy"),
    (("policy:=p.pt", "image_timeout_s:=0.0"), "parameter 'image_timeout_s' must be positive, got 0.0"),
    (("policy:=p.pt", "image_timeout_s:=1"), "image_timeout_s"),  # an int where a double is declared
    (("policy:={named}", "command_joints:=[pole, motor]"),
     "command_joints ['pole', 'motor'] do not name the policy's actuators ['cart', 'pole']: cart missing; "
     "motor not among them"),
], ids=["no_policy", "missing_file", "zero_timeout", "wrong_type", "unknown_joint"])
def test_bad_start_up_parameters_end_the_node_with_one_clear_line(params, message, named_policy_file, processes,
                                                                  ros_env):
    args = ["--ros-args"] + [a for p in params for a in ("-p", p.format(named=named_policy_file))]
    proc = processes.executable("vibr_learner", "policy", args, env=ros_env)
    assert proc.wait(timeout=60) == 2
    assert message in proc.stdout.read()


def with_logs(failure: BaseException, processes, procs: dict, extra: str = "") -> AssertionError:
    """The failure with the last lines of each process's log (stopped first), and ``extra``."""
    logs = "".join(f"\n--- {name} log ---\n{(processes.stop(proc), proc.stdout.read())[1][-3000:]}"
                   for name, proc in procs.items())
    return AssertionError(f"{failure}{logs}{extra}")


def start_driven_episode(client, actions: list[ActionCommand], attempts: int = 3, seed: int = 3, **reset) -> int:
    """Resets the sim (``seed``, the ``reset`` of SimClient.reset) until the policy node answers the
    new episode's first step; returns the episode. The graph can show the node's subscriptions a
    moment before they match the sim's publishers, and a first step published then is lost to it
    (best effort)."""
    for _ in range(attempts):
        response, _ = client.reset(seed=seed, wait_first=False, **reset)
        assert response.success, response.message
        episode = response.episode_index
        try:
            wait_for(lambda e=episode: any((a.episode_index, a.step_index) == (e, 0) for a in list(actions)), 5,
                     f"the policy node to answer step 0 of episode {episode}")
            return episode
        except AssertionError:
            continue
    raise AssertionError(f"the policy node answered none of {attempts} first steps")


@pytest.mark.parametrize("views", [[0], [0, 1]], ids=["one_camera", "ensemble_of_two"])
def test_closed_loop_the_policy_node_alone_drives_the_simulator(views, tmp_path, processes, ros_env):
    """Deployment as evaluated: the sim in lockstep, advanced only by the policy node's actions,
    which serves camera_0 alone (or, ensembling, both cameras joined by stamp)."""
    from vibr_sim.client import SimClient

    policy_file = make_policy(tmp_path / "cartpole.pt", task="cartpole_swingup", action_low=[-1.0],
                              action_high=[1.0])
    sim = processes.executable("vibr_sim", "sim", ["--ros-args", "-p", "observers:=[C0, C2]",
                                                   "-p", "image_size:=48"], env=ros_env)
    topics = ", ".join(f"camera_{v}/image_raw" for v in views)
    # Long timeouts: a slow step on a loaded machine neither restarts the stack nor lets the watchdog add actions.
    policy = start_policy_node(processes, ros_env, policy_file, "gap_timeout_s:=30.0", "image_timeout_s:=30.0",
                               f"image_topics:=[{topics}]")
    client = SimClient(num_views=2, image_depth=200)  # keeps every step's images on a loaded machine
    try:
        actions: list[ActionCommand] = []
        client.node.create_subscription(ActionCommand, "/action", actions.append, 200)
        client.wait_ready(alive=lambda: sim.poll() is None)
        graph = client.node
        wait_for(lambda: (policy.poll() is None and graph.count_subscribers("/camera_0/image_raw") >= 2
                          and graph.count_subscribers("/step_info") >= 2 and graph.count_publishers("/action") >= 1),
                 30, "the policy node to join the simulator's topics")
        # The client subscribes to both cameras; the policy node only to those it serves.
        assert graph.count_subscribers("/camera_1/image_raw") == 1 + (1 in views)
        episode, steps = start_driven_episode(client, actions), 15
        # Nobody but the policy node answers steps, and in lockstep the simulator waits for each answer.
        wait_for(lambda: client.last_step_index(episode) >= steps, 60, f"the policy to drive the sim to step {steps}")
        wait_for(lambda: any((a.episode_index, a.step_index) == (episode, steps - 1) for a in list(actions)), 5,
                 f"this test to receive the answer to step {steps - 1}")
        answers = {k: [a for a in list(actions) if (a.episode_index, a.step_index) == (episode, k)]
                   for k in range(steps)}
        for k, answered in answers.items():
            assert len(answered) == 1, f"step {k}: {len(answered)} actions"

        # Each answer is the action the core computes from the served cameras. A fresh core fed
        # the frames of steps k-F+1..k holds the node's frame stack at step k, so every step whose
        # last F steps this test's client received (images are best-effort) is checked.
        policy_core = load_policy(policy_file, device="cpu")
        received = {s.info.step_index: s for s in list(client.steps) if s.info.episode_index == episode}
        verified = []
        for k in range(steps):
            window = range(max(0, k - policy_core.frame_stack + 1), k + 1)
            if not all(j in received for j in window):
                continue
            server = PolicyServer(policy_core)
            for j in window:
                step = received[j]
                frames = np.stack([server.frame(m.encoding, m.height, m.width, m.step, m.data)
                                   for m in (step.images[v] for v in views)])
                expected = server.act(Observation(step.stamp_ns, frames, StepMark(episode, j, bool(step.info.first))),
                                      now_s=0.01 * j)
            (answer,) = answers[k]
            assert answer.header.stamp == received[k].info.header.stamp
            assert expected.restarted == (k == 0)
            np.testing.assert_allclose(answer.data, expected.action, rtol=1e-5, atol=1e-6)
            verified.append(k)
        assert len(verified) >= 5, f"only steps {verified} could be checked (the client received {sorted(received)})"
    except (AssertionError, TimeoutError) as failure:
        raise with_logs(failure, processes, {"sim": sim, "policy": policy},
                        f"\n--- actions ---\n{[(a.episode_index, a.step_index) for a in actions]}") from failure
    finally:
        client.close()


def test_a_policy_node_started_after_a_waiting_lockstep_simulator_moves_it(tmp_path, processes, ros_env):
    """The README's and the compose file's order: the lockstep simulator first, its first step
    published to nobody and waiting for its action; the policy node a while later. The simulator
    publishes the waiting step again when the node's subscriptions match, the node answers it, and
    the episode advances within 5 s of the node's subscriptions appearing (the node's own start-up,
    importing torch, is not counted: on a loaded machine it alone can take longer)."""
    from vibr_sim.client import SimClient

    policy_file = make_policy(tmp_path / "cartpole.pt", task="cartpole_swingup", action_low=[-1.0],
                              action_high=[1.0])
    sim = processes.executable("vibr_sim", "sim", ["--ros-args", "-p", "observers:=[C0]", "-p", "image_size:=48",
                                                   "-p", "republish_period_s:=0.0"], env=ros_env)
    client = SimClient(num_views=1)  # watches step_info; never answers
    try:
        client.wait_ready(timeout=60, alive=lambda: sim.poll() is None)
        wait_for(lambda: client.last_step_index(0) == 0, 30, "the simulator's first step")
        time.sleep(2.0)  # the first step has waited for its action a while when the node joins
        assert client.last_step_index(0) == 0  # nobody answered: lockstep holds it
        policy = start_policy_node(processes, ros_env, policy_file, "gap_timeout_s:=30.0",
                                   "image_timeout_s:=30.0")
        wait_for(lambda: policy.poll() is None and client.node.count_subscribers("/step_info") >= 2, 60,
                 "the policy node's subscriptions")
        wait_for(lambda: client.last_step_index(0) >= 3, 5, "the episode to advance past step 3")
    except AssertionError as failure:
        raise with_logs(failure, processes, {"sim": sim, "policy": locals().get("policy", sim)}) from failure
    finally:
        client.close()


# --- the node as a managed (lifecycle) node, driven as an operator does ------------------------

from lifecycle_msgs.msg import Transition, TransitionEvent  # noqa: E402
from lifecycle_msgs.srv import ChangeState, GetState  # noqa: E402
from rcl_interfaces.srv import SetParameters  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402


class Operator:
    """A plain rclpy client of the node's standard services, as ``ros2 lifecycle set`` and
    ``ros2 param set`` are: ``<node>/change_state``, ``<node>/get_state``, ``<node>/set_parameters``,
    and its ``<node>/transition_event``. Calls go through ``call_service``: the queries are sent
    again when a response is dropped; a transition, which must not run twice, is not."""

    def __init__(self, ros_node, node: str = "/policy") -> None:
        self.change_state = ros_node.create_client(ChangeState, f"{node}/change_state")
        self.get_state = ros_node.create_client(GetState, f"{node}/get_state")
        self.set_parameters = ros_node.create_client(SetParameters, f"{node}/set_parameters")
        self.events: list[TransitionEvent] = []
        self.event_sub = ros_node.create_subscription(TransitionEvent, f"{node}/transition_event",
                                                      self.events.append, 20)

    def wait_ready(self, proc, log: LiveLog) -> None:
        """Until each service is matched and the node has answered the client made last (an empty
        set_parameters): a server matches a caller's response readers in the order they were
        announced, so after that answer no response of any of the three is dropped."""
        clients = (self.change_state, self.get_state, self.set_parameters)
        wait_for(lambda: all(c.service_is_ready() for c in clients), 60, "the node's lifecycle services", proc, log)
        # An event published before its subscription matched is lost (the first transition's).
        wait_for(lambda: self.event_sub.get_publisher_count() > 0, 60, "the node's transition_event", proc, log)
        self.call(self.set_parameters, SetParameters.Request())

    def call(self, client, request, timeout: float = 60.0, resend: bool = True):
        response = call_service(client, request, timeout, SERVICE_RESEND_AFTER_S if resend else math.inf)
        assert response is not None, f"no answer from {client.srv_name} within {timeout} s"
        return response

    def transition(self, label: str) -> bool:
        """Asks for the transition (configure, activate, deactivate, cleanup, shutdown); its success."""
        request = ChangeState.Request(transition=Transition(label=label))
        return self.call(self.change_state, request, resend=False).success

    def state(self) -> str:
        return self.call(self.get_state, GetState.Request()).current_state.label

    def set(self, name: str, value) -> None:
        request = SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()])
        (result,) = self.call(self.set_parameters, request).results
        assert result.successful, result.reason


@pytest.fixture
def operator(ros_node):
    return Operator(ros_node)


class Camera:
    """A camera streaming one frame at 30 Hz from a thread of its own (so that it goes on while
    the operator's calls wait), stamped on a regular grid as exposures are; ``sent`` maps each
    stamp to when it was published (monotonic s)."""

    RATE_HZ = 30.0

    def __init__(self, rig: Rig, frame: np.ndarray) -> None:
        self.rig, self.data, (self.height, self.width) = rig, frame.tobytes(), frame.shape[:2]
        self.sent: dict[int, float] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="camera", daemon=True)

    def _run(self) -> None:
        start, start_ns = time.monotonic(), time.time_ns()
        for i in itertools.count():
            if self._stop.wait(max(0.0, start + i / self.RATE_HZ - time.monotonic())):
                return
            stamp = start_ns + round(i * 1e9 / self.RATE_HZ)
            self.sent[stamp] = time.monotonic()
            self.rig.send("rgb8", self.height, self.width, self.width * 3, self.data, stamp)

    def __enter__(self) -> Camera:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(timeout=5)


def frames_while_inactive(rig: Rig) -> int:
    return int(rig.diagnosed().get("images_while_inactive", 0))


def test_without_autostart_commands_flow_only_while_active_and_deactivation_sends_one_safe_action(
        paced_policy_file, rig, operator, processes, ros_env):
    """Every transition from the operator's client, with the camera streaming throughout: nothing
    on the command topic unconfigured (no publisher) or configured (the frames arrive, none is
    acted on), actions at the trained 80 ms period once active, exactly one safe action at
    deactivate and none after it, then cleanup and shutdown; /diagnostics reports each state."""
    safe = [0.5, 0.25]
    proc = start_policy_node(processes, ros_env, paced_policy_file, "autostart:=false", f"safe_action:={safe}",
                             "image_timeout_s:=30.0", "gap_timeout_s:=30.0", "diagnostics_period_s:=0.2")
    log = LiveLog(proc)
    operator.wait_ready(proc, log)
    with Camera(rig, camera_frames(1, 48, 64)[0]) as camera:
        assert operator.state() == "unconfigured"
        assert rig.command_sub.get_publisher_count() == 0 and rig.action_sub.get_publisher_count() == 0
        assert operator.transition("configure") and operator.state() == "inactive"
        wait_for(lambda: frames_while_inactive(rig) >= 15, 30, "the inactive node to receive 15 frames", proc, log)
        assert rig.command_sub.get_publisher_count() == 1  # there, and silent
        assert rig.diagnosed()["lifecycle_state"] == "inactive" and not rig.commands and not rig.actions

        assert operator.transition("activate")
        wait_for(lambda: len(rig.actions) >= 25, 30, "25 actions once active", proc, log)
        wait_for(lambda: rig.diagnosed().get("lifecycle_state") == "active", 10, "diagnostics of the active node")
        acted = sorted(stamp_of(a) for a in list(rig.actions))
        assert set(acted) <= set(camera.sent)
        gaps = spacings_ms(acted)
        # At 30 Hz an 80 ms period takes frames 67 or 100 ms apart; a frame lost on the way
        # (best effort) moves one choice to the next frame.
        assert np.mean(np.abs(gaps - 80.0) <= 20.0 + 1e-3) >= 0.9, sorted(np.round(gaps, 1))
        assert np.median(gaps) <= 100.0 + 1e-3 and safe not in [c.data.tolist() for c in rig.commands]

        assert operator.transition("deactivate") and operator.state() == "inactive"
        ignored = frames_while_inactive(rig)
        wait_for(lambda: frames_while_inactive(rig) >= ignored + 15, 30, "15 more frames while inactive", proc, log)
        commands = [c.data.tolist() for c in list(rig.commands)]
        assert commands[-1] == safe and safe not in commands[:-1], commands[-3:]  # once, last

        assert operator.transition("cleanup") and operator.state() == "unconfigured"
        wait_for(lambda: rig.command_sub.get_publisher_count() == 0, 10, "the released command publisher")
        assert operator.transition("shutdown") and operator.state() == "finalized"
    assert len(rig.commands) == len(commands)
    transitions = [(e.start_state.label, e.goal_state.label) for e in operator.events]
    for start, goal in [("unconfigured", "configuring"), ("configuring", "inactive"), ("inactive", "activating"),
                        ("activating", "active"), ("active", "deactivating"), ("deactivating", "inactive"),
                        ("inactive", "cleaningup"), ("cleaningup", "unconfigured"),
                        ("unconfigured", "shuttingdown"), ("shuttingdown", "finalized")]:
        assert (start, goal) in transitions, transitions
    processes.stop(proc)
    text = log.text()
    assert "sent the safe action [0.5, 0.25] once" in text and "finalized (shut down from unconfigured)" in text


def test_a_bad_policy_file_fails_configure_with_its_message_and_the_node_stays_unconfigured(
        policy_file, tmp_path, rig, operator, processes, ros_env):
    broken = tmp_path / "broken.pt"
    broken.write_bytes(policy_file.read_bytes()[:1000])
    proc = start_policy_node(processes, ros_env, broken, "autostart:=false")
    log = LiveLog(proc)
    operator.wait_ready(proc, log)
    assert not operator.transition("configure")
    assert operator.state() == "unconfigured"
    log.wait_line(lambda line: f"configure failed: {broken}: not a loadable exported policy" in line, 10,
                  "the reason configure failed")
    assert rig.command_sub.get_publisher_count() == 0
    operator.set("policy", str(policy_file))  # what the operator does next: a good file, configure again
    assert operator.transition("configure") and operator.state() == "inactive"
    processes.stop(proc)


def test_command_joints_reorder_the_command_and_a_mismatch_fails_configure_naming_it(
        named_policy_file, rig, operator, processes, ros_env):
    proc = start_policy_node(processes, ros_env, named_policy_file, "autostart:=false",
                             "command_joints:=[pole, motor]", "image_timeout_s:=30.0")
    log = LiveLog(proc)
    operator.wait_ready(proc, log)
    assert not operator.transition("configure") and operator.state() == "unconfigured"
    log.wait_line(lambda line: "configure failed: command_joints ['pole', 'motor'] do not name the policy's "
                               "actuators ['cart', 'pole']: cart missing; motor not among them" in line, 10,
                  "the refusal of the joints")
    operator.set("command_joints", ["pole", "cart"])  # the controller's order
    assert operator.transition("configure") and operator.transition("activate")
    log.wait_line(lambda line: "actuators in the policy's action order: cart, pole; the command is reordered to "
                               "the controller's joints pole, cart" in line, 10, "the actuators at configure")
    wait_for(lambda: rig.command_sub.get_publisher_count() > 0 and "/forward_command_controller/commands: a "
             "subscriber matched" in log.text(), 30, "the command topic to match", proc, log)
    frame = camera_frames(1, 48, 64)[0]
    action = rig.exchange("rgb8", 48, 64, 64 * 3, frame.tobytes(), 1_700_000_000_000_000_000)
    wait_for(lambda: rig.commands, 10, "the command")
    assert rig.commands[0].data.tolist() == action.data.tolist()[::-1]  # pole, cart
    processes.stop(proc)


def test_a_policy_swapped_while_the_robot_waits_leaves_the_safe_action_between_and_acts_within_a_period(
        paced_policy_file, tmp_path, rig, operator, processes, ros_env):
    """The swap of docs/deployment.md with the camera streaming: deactivate, cleanup, set policy,
    configure, activate. The controller's last command before the new policy's first is the safe
    action (sent once); the new policy acts on a frame sent within one control period (80 ms) of
    its activation, and its actions are its own; a SIGINT to the active node ends with the safe
    action too."""
    second = make_policy(tmp_path / "second.pt", control_period_s=0.08, seed=1)
    frame = camera_frames(1, 48, 64)[0]
    # One frame throughout: every action of a policy is that of its fresh core on it.
    expected = {}
    for name, path in (("first", paced_policy_file), ("second", second)):
        server = PolicyServer(load_policy(path, device="cpu"))
        expected[name] = server.act(Observation(0, server.frame("rgb8", 48, 64, 64 * 3, frame.tobytes())[None]),
                                    0.0).action.tolist()
    assert not np.allclose(expected["first"], expected["second"], atol=1e-3)
    safe = [0.5, 0.25]

    def which(data: list[float]) -> str:
        return next((n for n, a in expected.items() if np.allclose(data, a, rtol=1e-5, atol=1e-6)),
                    "safe" if data == safe else f"unknown {data}")

    proc = start_policy_node(processes, ros_env, paced_policy_file, f"safe_action:={safe}",
                             "image_timeout_s:=30.0", "gap_timeout_s:=30.0")  # autostart: active at once
    log = rig.wait_for_node(proc)
    operator.wait_ready(proc, log)
    with Camera(rig, frame) as camera:
        wait_for(lambda: [which(d) for _, d in list(rig.heard)].count("first") >= 5, 30, "the first policy's actions")
        for label in ("deactivate", "cleanup"):
            assert operator.transition(label), label
        operator.set("policy", str(second))
        matched = log.text().count("/forward_command_controller/commands: a subscriber matched")
        assert operator.transition("configure")
        # The new publishers match the controller within milliseconds; a controller hears
        # nothing that is published before they do (the node logs when they have).
        wait_for(lambda: log.text().count("/forward_command_controller/commands: a subscriber matched") > matched,
                 30, "the new command publisher to match", proc, log)
        activating = time.monotonic()
        assert operator.transition("activate")
        activated = time.monotonic()
        wait_for(lambda: [which(d) for _, d in list(rig.heard)].count("second") >= 5, 30,
                 "the second policy's actions")
    heard = list(rig.heard)
    kinds = [which(d) for _, d in heard]
    first_second = kinds.index("second")
    assert kinds[:first_second] == ["first"] * (first_second - 1) + ["safe"], kinds  # one safe action between
    assert set(kinds[first_second:]) == {"second"}, kinds
    answered = min(stamp_of(a) for a in list(rig.actions) if which(a.data.tolist()) == "second")
    sent_after = camera.sent[answered] - activated
    print(f"swap: the second policy's first action answers a frame sent {sent_after * 1e3:.1f} ms after the "
          f"activation's answer (the request went {(activated - activating) * 1e3:.1f} ms before it), and was heard "
          f"{(heard[first_second][0] - activated) * 1e3:.1f} ms after it", file=sys.stderr)
    assert sent_after <= 0.08, sent_after
    assert processes.stop(proc) == 0  # SIGINT while active: the shutdown transition
    wait_for(lambda: rig.heard[-1][1] == safe, 10, "the safe action at shutdown")
    assert [which(d) for _, d in list(rig.heard)[len(heard):]] == ["second"] * (len(rig.heard) - len(heard) - 1) + [
        "safe"]
    assert "finalized (shut down from active): sent the safe action" in log.text()
