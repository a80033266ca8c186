"""The policy node's ROS-free core (vibr_learner.serving) on real exported policies.

Every accepted encoding, with and without row padding, gives the action of the equivalent
rgb8 image; the frame stack restarts on a new episode or after a gap; a non-finite output
becomes the safe action; views are joined by stamp; frames are paced to the control period;
the watchdog, the command order, the latency statistics, the parameters and what the node
reports. The node itself, over real DDS: tests/test_nodes_policy.py.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from tests.test_observations_images import encode, grey
from vibr_learner.agent.config import AgentConfig
from vibr_learner.agent.sac import VIBRSAC
from vibr_learner.training.export import export_policy, load_policy
from vibr_learner.serving import reports
from vibr_learner.serving.latency import LatencyStats
from vibr_learner.serving.parameters import PolicyParameters, control_period
from vibr_learner.serving.server import (CommandOrder, ControlPacer, Observation, ObservationJoiner, PolicyServer,
                                         StepMark, Watchdog)

IMAGE_SIZE = 32
ACTION_LOW, ACTION_HIGH = [-2.0, 0.0], [2.0, 1.0]


def make_policy(path: Path, nan: bool = False, task: str = "test_task", action_low=ACTION_LOW,
                action_high=ACTION_HIGH, control_period_s: float | None = None,
                actuator_names: list[str] | None = None, seed: int = 0) -> Path:
    """A freshly initialised, small VIBR-SAC agent exported as a deployable policy; with
    ``nan`` its actor's output bias is NaN, so every action it computes is NaN. Without
    ``control_period_s`` (``actuator_names``) it is like a policy exported before the period
    (the names) was recorded. Its weights are those of ``seed``."""
    config = AgentConfig(hidden_dim=32, feature_dim=16, num_filters=8, seed=seed)
    agent = VIBRSAC((9, IMAGE_SIZE, IMAGE_SIZE), action_dim=len(action_low), num_views=2, config=config,
                    device="cpu")
    if nan:
        agent.actor.policy[-1].bias.data[0] = math.nan
    export_policy(agent, path, {"task": task, "action_low": action_low, "action_high": action_high,
                                "observer": "C0-train-cam0-seed0", "step": 0,
                                **({"control_period_s": control_period_s} if control_period_s else {}),
                                **({"actuator_names": actuator_names} if actuator_names else {})})
    return path


def camera_frames(count: int, height: int = 48, width: int = 64, seed: int = 3) -> list[np.ndarray]:
    """Smooth random pictures (a real camera's frames are not white noise)."""
    rng = np.random.default_rng(seed)
    coarse = rng.integers(0, 256, (count, height // 8, width // 8, 3), dtype=np.uint8)
    return [np.ascontiguousarray(np.kron(c, np.ones((8, 8, 1), np.uint8))) for c in coarse]


def serve(server: PolicyServer, images: list[tuple[str, int, bytes]], height: int, width: int):
    """Actions of ``server`` for consecutive camera images (encoding, step, data), 30 ms apart."""
    actions = []
    for i, (encoding, step, data) in enumerate(images):
        frame = server.frame(encoding, height, width, step, data)
        actions.append(server.act(Observation(i, frame[None]), now_s=0.03 * i).action)
    return np.stack(actions)


# --- the core ----------------------------------------------------------------------------------


@pytest.mark.parametrize("padding", [0, 13])
@pytest.mark.parametrize("encoding", ["rgb8", "bgr8", "rgba8", "bgra8", "mono8"])
def test_each_encoding_gives_the_action_of_the_equivalent_rgb8_image(policy_file, encoding, padding):
    policy = load_policy(policy_file, device="cpu")
    frames = camera_frames(4)
    if encoding == "mono8":
        frames = [grey(f) for f in frames]
    reference = serve(PolicyServer(policy), [("rgb8", 64 * 3, f.tobytes()) for f in frames], 48, 64)
    actions = serve(PolicyServer(policy), [(encoding, *encode(f, encoding, padding)) for f in frames], 48, 64)
    np.testing.assert_array_equal(actions, reference)
    assert not np.array_equal(reference[0], reference[-1])  # the frames do matter to the policy
    assert np.all(np.isfinite(actions)) and actions.shape == (4, 2)
    assert np.all(actions >= ACTION_LOW) and np.all(actions <= ACTION_HIGH)


def test_the_action_is_the_policy_on_the_cropped_resized_frame_stack(policy_file):
    policy = load_policy(policy_file, device="cpu")
    server = PolicyServer(policy)
    big = camera_frames(2, 480, 640)
    got = serve(server, [("rgb8", 640 * 3, f.tobytes()) for f in big], 480, 640)
    fitted = [f[:, 80:560] for f in big]  # the centred 480x480 window
    import cv2

    small = [cv2.resize(f, (IMAGE_SIZE, IMAGE_SIZE), interpolation=cv2.INTER_AREA) for f in fitted]
    first = np.concatenate([small[0].transpose(2, 0, 1)] * 3)[None]
    second = np.concatenate([small[0].transpose(2, 0, 1)] * 2 + [small[1].transpose(2, 0, 1)])[None]
    np.testing.assert_array_equal(got[0], policy.act(first).astype(np.float64))
    np.testing.assert_array_equal(got[1], policy.act(second).astype(np.float64))


def test_frame_stack_restarts_on_first_new_episode_and_after_a_gap(policy_file):
    policy = load_policy(policy_file, device="cpu")
    server = PolicyServer(policy, gap_timeout_s=0.5)
    frames = [server.frame("rgb8", 48, 64, 64 * 3, f.tobytes())[None] for f in camera_frames(6)]

    def act(i: int, now: float, mark: StepMark | None = None):
        return server.act(Observation(i, frames[i], mark), now)

    assert act(0, 0.0).restarted                   # the first observation
    steady = act(1, 0.1)
    assert not steady.restarted and (steady.episode_index, steady.step_index) == (0, 1)
    gap = act(2, 0.7)                              # 0.6 s > gap_timeout_s
    assert gap.restarted and (gap.episode_index, gap.step_index) == (1, 0)
    # A restarted stack holds the new frame only: the action of a fresh server on that frame.
    np.testing.assert_array_equal(gap.action, PolicyServer(policy).act(Observation(2, frames[2]), 0.0).action)
    assert act(3, 0.8, StepMark(5, 7, first=False)).restarted  # another episode
    marked = act(4, 0.9, StepMark(5, 8, first=False))
    assert not marked.restarted and (marked.episode_index, marked.step_index) == (5, 8)
    assert act(5, 1.0, StepMark(5, 0, first=True)).restarted
    assert server.restarts == 4


def test_nonfinite_output_becomes_the_safe_action(nan_policy_file):
    server = PolicyServer(load_policy(nan_policy_file, device="cpu"), safe_action=[0.5, 0.25])
    frame = server.frame("rgb8", 48, 64, 64 * 3, camera_frames(1)[0].tobytes())
    decision = server.act(Observation(0, frame[None]), 0.0)
    assert decision.safe and decision.error and "nan" in decision.error
    np.testing.assert_array_equal(decision.action, [0.5, 0.25])
    assert server.nonfinite == 1


def test_a_failing_policy_call_becomes_the_safe_action(policy_file):
    server = PolicyServer(load_policy(policy_file, device="cpu"), safe_action=[0.5, 0.25])
    wrong_size = np.zeros((1, 16, 16, 3), np.uint8)  # not fitted to the policy's 32x32: act raises
    decision = server.act(Observation(0, wrong_size), 0.0)
    assert decision.safe and "the policy failed" in decision.error
    np.testing.assert_array_equal(decision.action, [0.5, 0.25])
    assert (server.failures, server.nonfinite) == (1, 0)


def test_safe_action_defaults_to_zeros_within_the_bounds_and_is_checked(policy_file):
    policy = load_policy(policy_file, device="cpu")
    np.testing.assert_array_equal(PolicyServer(policy).safe_action, [0.0, 0.0])
    with pytest.raises(ValueError, match="has 1 entries; the policy's action has 2"):
        PolicyServer(policy, safe_action=[0.0])
    with pytest.raises(ValueError, match="outside the action bounds"):
        PolicyServer(policy, safe_action=[0.0, 2.0])
    with pytest.raises(ValueError, match="not finite"):
        PolicyServer(policy, safe_action=[math.nan, 0.0])


def test_two_views_are_joined_by_stamp_and_ensembled(policy_file):
    policy = load_policy(policy_file, device="cpu")
    server = PolicyServer(policy)
    joiner = ObservationJoiner(num_views=2)
    a, b = (server.frame("rgb8", 48, 64, 64 * 3, f.tobytes()) for f in camera_frames(2))
    assert joiner.add_frame(0, 100, a, need_step=False) is None
    assert joiner.add_frame(0, 200, b, need_step=False) is None      # the next stamp starts
    obs = joiner.add_frame(1, 200, a, need_step=False)
    assert obs.stamp_ns == 200 and obs.step is None
    np.testing.assert_array_equal(obs.frames, np.stack([b, a]))
    assert joiner.dropped == 1                                       # stamp 100 can no longer be used
    assert joiner.add_frame(1, 100, a, need_step=False) is None and joiner.late == 1
    stacks = np.concatenate([np.stack([b, a]).transpose(0, 3, 1, 2)] * 3, axis=1)
    np.testing.assert_array_equal(server.act(obs, 0.0).action, policy.act(stacks).astype(np.float64))


def test_a_frame_waits_for_its_step_mark_when_a_simulator_publishes_one():
    joiner = ObservationJoiner(num_views=1, max_pending=2)
    frame = np.zeros((4, 4, 3), np.uint8)
    assert joiner.add_frame(0, 1, frame, need_step=True) is None
    obs = joiner.add_step(1, StepMark(3, 0, first=True))
    assert obs.step == StepMark(3, 0, True)
    # The step mark may come first, too.
    assert joiner.add_step(2, StepMark(3, 1, False)) is None
    assert joiner.add_frame(0, 2, frame, need_step=True).step.step_index == 1
    # Without a simulator every frame is an observation by itself.
    assert joiner.add_frame(0, 3, frame, need_step=False).step is None
    # A step mark whose image never comes is dropped once more than max_pending are open.
    for stamp in (10, 11, 12):
        joiner.add_step(stamp, StepMark(3, stamp, False))
    assert joiner.dropped == 1


def camera_stamps(rate_hz: float, seconds: float, start_ns: int = 1_700_000_000_000_000_000) -> list[int]:
    """A camera's stamps: exposures at its rate, to the nanosecond."""
    return [start_ns + round(i * 1e9 / rate_hz) for i in range(int(seconds * rate_hz))]


def spacings_ms(stamps: list[int]) -> np.ndarray:
    return np.diff(np.asarray(stamps, dtype=np.int64)) / 1e6


@pytest.mark.parametrize("rate_hz", [30.0, 100.0, 12.5, 24.0])
def test_a_camera_at_or_above_the_control_rate_is_acted_on_once_per_period(rate_hz):
    pacer = ControlPacer(0.08)
    stamps = camera_stamps(rate_hz, 20.0)
    taken = [s for s in stamps if pacer.take(s)]
    rate = (len(taken) - 1) / ((taken[-1] - taken[0]) / 1e9)
    assert rate == pytest.approx(12.5, abs=0.2)
    # Frames are the two whole numbers of frame intervals around the period apart, 80 ms on
    # average: at 30 Hz 67 and 100 ms, at 100 Hz exactly 80 ms.
    gaps = spacings_ms(taken)
    interval = 1000.0 / rate_hz
    bracket = {math.floor(80.0 / interval + 1e-9), math.ceil(80.0 / interval - 1e-9)}
    assert set(np.round(gaps / interval).astype(int)) <= bracket, sorted(set(np.round(gaps, 1)))
    assert np.all(np.abs(gaps / interval - np.round(gaps / interval)) < 1e-3)
    assert np.mean(gaps) == pytest.approx(80.0, abs=0.5)
    if rate_hz in (30.0, 100.0):
        assert np.all(np.abs(gaps - 80.0) <= 20.0 + 1e-3)
    assert not pacer.camera_slower and pacer.skipped == len(stamps) - len(taken)


def test_a_camera_slower_than_the_control_period_has_every_frame_acted_on():
    pacer = ControlPacer(0.08)
    stamps = camera_stamps(10.0, 5.0)
    assert all(pacer.take(s) for s in stamps)
    assert pacer.camera_slower and pacer.frame_interval_s == pytest.approx(0.1)


def test_the_pacer_starts_again_after_a_gap_and_when_stamps_go_back():
    pacer = ControlPacer(0.08)
    stamps = camera_stamps(30.0, 1.0)
    taken = [s for s in stamps if pacer.take(s)]
    later = [s + 2_000_000_000 for s in stamps]  # two seconds without frames
    after = [s for s in later if pacer.take(s)]
    assert after[0] == later[0]  # the first frame after the gap is acted on
    assert np.all(np.abs(spacings_ms(after) - 80.0) <= 20.0 + 1e-3)
    assert pacer.take(stamps[0])  # the clock went back (a replayed recording): a new grid
    assert len(taken) > 10


def test_paced_frame_stacks_hold_the_frames_one_period_apart(policy_file):
    """The stack the policy sees holds the frames acted on (not every frame the camera sent),
    so its velocities are those of training; a simulator's steps are never skipped."""
    policy = load_policy(policy_file, device="cpu")
    paced = PolicyServer(policy, control_period_s=0.08)
    frames = [paced.frame("rgb8", 48, 64, 64 * 3, f.tobytes())[None] for f in camera_frames(12)]
    stamps = camera_stamps(30.0, 0.4)
    decisions = [paced.offer(Observation(s, frames[i]), now_s=(s - stamps[0]) / 1e9) for i, s in enumerate(stamps)]
    acted = [i for i, d in enumerate(decisions) if d is not None]
    assert acted == [0, 2, 5, 7, 10]  # 0, 67, 167, 233, 333 ms: nearest the 80 ms grid
    reference = PolicyServer(policy)  # acts on everything it is given: only the acted frames
    for i in acted:
        expected = reference.act(Observation(stamps[i], frames[i]), now_s=(stamps[i] - stamps[0]) / 1e9)
        np.testing.assert_array_equal(decisions[i].action, expected.action)
        assert not decisions[i].restarted or i == 0
    marked = [paced.offer(Observation(stamps[-1] + k, frames[k], StepMark(0, k, k == 0)), 1.0 + k * 1e-3)
              for k in range(5)]  # steps of a simulator 1 ns apart: each is one control period of its time
    assert all(d is not None for d in marked)
    with pytest.raises(ValueError, match="must exceed the control period"):
        PolicyServer(policy, gap_timeout_s=0.05, control_period_s=0.08)


def test_after_a_restart_the_next_frame_is_acted_on_with_a_fresh_frame_stack(policy_file):
    """What an activation does: the frames from before it are not the robot's present, so the next
    one starts the stack (the action of a fresh server) and is acted on even where the old grid
    would have skipped it."""
    policy = load_policy(policy_file, device="cpu")
    paced = PolicyServer(policy, control_period_s=0.08)
    frames = [paced.frame("rgb8", 48, 64, 64 * 3, f.tobytes())[None] for f in camera_frames(3)]
    stamps = camera_stamps(30.0, 0.1)
    assert paced.offer(Observation(stamps[0], frames[0]), now_s=0.0) is not None
    assert paced.offer(Observation(stamps[1], frames[1]), now_s=0.033) is None  # 33 ms: before the grid's next
    paced.restart()
    after = paced.offer(Observation(stamps[1] + 7_000_000, frames[2]), now_s=0.04)  # 40 ms: the old grid skips it
    assert after is not None and after.restarted
    np.testing.assert_array_equal(after.action, PolicyServer(policy).act(Observation(0, frames[2]), 0.0).action)
    assert paced.answer_again(stamps[0], now_s=1.0) is None  # nothing from before is answered again


def test_the_command_lists_the_policys_action_in_the_controllers_joint_order():
    action = np.array([0.1, 0.2, 0.3])
    order = CommandOrder(["shoulder", "elbow", "wrist"], ["wrist", "shoulder", "elbow"])
    np.testing.assert_array_equal(order.command(action), [0.3, 0.1, 0.2])
    for same in (CommandOrder(["shoulder", "elbow", "wrist"], ["shoulder", "elbow", "wrist"]),
                 CommandOrder(["shoulder", "elbow", "wrist"], []), CommandOrder(None, [])):
        assert same.command(action) is action  # the policy's order, untouched


@pytest.mark.parametrize("actuators, joints, message", [
    (["shoulder", "elbow"], ["shoulder", "wrist"], r"elbow missing; wrist not among them"),
    (["shoulder", "elbow"], ["shoulder"], r"\['shoulder', 'elbow'\]: elbow missing$"),
    (["shoulder", "elbow"], ["shoulder", "elbow", "elbow"], r"elbow named more than once"),
    (None, ["shoulder"], r"the policy file names no actuators"),
], ids=["another_joint", "one_missing", "repeated", "policy_without_names"])
def test_command_joints_that_do_not_name_the_policys_actuators_are_refused(actuators, joints, message):
    with pytest.raises(ValueError, match=message):
        CommandOrder(actuators, joints)


def test_a_repeated_step_is_answered_again_with_the_same_action(policy_file):
    server = PolicyServer(load_policy(policy_file, device="cpu"))
    frame = server.frame("rgb8", 48, 64, 64 * 3, camera_frames(1)[0].tobytes())[None]
    first = server.act(Observation(100, frame, StepMark(2, 5, False)), now_s=10.0)
    assert server.answer_again(100, now_s=10.05) is None  # a copy on its way with the answer: no echo
    assert server.answer_again(99, now_s=10.5) is None    # not the step answered last
    again = server.answer_again(100, now_s=10.5)
    assert again is first and (again.episode_index, again.step_index) == (2, 5)
    assert server.answer_again(100, now_s=10.55) is None and server.answer_again(100, now_s=10.7) is first


def watch(watchdog: Watchdog, period_s: float, phase_s: float, until_s: float,
          images: list[float]) -> tuple[list[float], list[float]]:
    """Runs ``watchdog`` as the node does, checked every ``period_s`` from ``phase_s`` and told of
    an image at each of ``images``; returns the check times that sent the safe action and the
    image times that ended a silence."""
    checks = [phase_s + k * period_s for k in range(int((until_s - phase_s) / period_s) + 1)]
    events = sorted([(t, "image") for t in images] + [(t, "check") for t in checks])
    safe, resumed = [], []
    for t, kind in events:
        if kind == "image":
            if watchdog.image(t):
                resumed.append(t)
        elif watchdog.check(t) is not None:
            assert watchdog.silent
            safe.append(t)
    return safe, resumed


@pytest.mark.parametrize("phase_s", [0.0, 0.013, 0.049])
def test_the_watchdog_sends_the_safe_action_each_period_of_a_silence_and_stops_when_images_return(phase_s):
    """Before the first image (silence counts from the start), and after the camera stops: the
    first safe action within the timeout plus one period, then one at every period, none once an
    image comes again (which ends the silence once), none while images come."""
    timeout, period = 0.3, 0.05
    camera = [1.0 + i / 30 for i in range(30)] + [3.0 + i / 30 for i in range(15)]  # silent 0-1 s and ~2-3 s
    watchdog = Watchdog(timeout, now_s=0.0)
    safe, resumed = watch(watchdog, period, phase_s, 3.6, camera)
    last = camera[29]
    before, after = [t for t in safe if t <= 1.0], [t for t in safe if last < t <= 3.0]
    assert before and after, safe
    assert timeout < before[0] <= timeout + period and timeout < after[0] - last <= timeout + period
    for silence in (before, after):  # one safe action at every check while silent
        assert len(silence) >= 10
        np.testing.assert_allclose(np.diff(silence), period)
    assert before[-1] > 1.0 - period and after[-1] > 3.0 - period  # until the image comes
    assert len(safe) == len(before) + len(after)  # none while the camera sends, nor after it resumes
    assert resumed == [1.0, 3.0] and not watchdog.silent
    with pytest.raises(ValueError, match="must be positive"):
        Watchdog(0.0, now_s=0.0)


def test_latency_stats_report_percentiles_of_the_window():
    stats = LatencyStats(window=100)
    assert math.isnan(stats.summary().p50_ms)
    for ms in range(1, 201):
        stats.add(ms / 1000)
    s = stats.summary()
    assert (s.count, s.total, s.max_ms) == (100, 200, 200.0)
    assert s.p50_ms == pytest.approx(150.5) and s.p99_ms == pytest.approx(199.01)


# --- what the node says: parameters and reports --------------------------------------------------


def test_the_control_period_is_the_trained_one_unless_asked_and_a_difference_is_said():
    assert control_period(0.08, 0.0) == (0.08, None)
    assert control_period(0.08, 0.08) == (0.08, None)
    period, warning = control_period(None, 0.0)
    assert period is None and warning.startswith("the policy file records no control period")
    period, warning = control_period(0.08, 0.1)
    assert period == 0.1 and "frames 1.25x as far apart as in training" in warning
    assert control_period(None, 0.05) == (0.05, None)
    with pytest.raises(ValueError, match="'control_period_s' must be 0"):
        control_period(0.08, -1.0)


def test_policy_parameters_name_the_first_bad_one():
    PolicyParameters(policy="p.pt").validate()
    for bad, message in [({}, "'policy'"), ({"policy": "p.pt", "image_timeout_s": 0.0}, "image_timeout_s"),
                         ({"policy": "p.pt", "image_topics": []}, "image_topics"),
                         ({"policy": "p.pt", "image_transport": "theora"}, "image_transport")]:
        with pytest.raises(ValueError, match=message):
            PolicyParameters(**bad).validate()


def test_the_pace_report_speaks_once_at_each_change_of_the_cameras_pace():
    pacer, report = ControlPacer(0.08), reports.PaceReport()
    said = []
    for stamp in [*camera_stamps(5.0, 1.0), *camera_stamps(30.0, 1.0, start_ns=camera_stamps(5.0, 1.1)[-1])]:
        pacer.take(stamp)
        said.append(report.check(pacer))
    levels = [s[0] for s in said if s is not None]
    assert levels == [reports.WARN, "info"], said
    assert report.check(None) is None


def test_diagnostics_say_inactive_silent_failing_or_serving_in_that_order():
    assert reports.diagnostic_status("inactive", False, True, True)[0] == reports.OK
    assert reports.diagnostic_status("active", True, True, True)[0] == reports.WARN
    assert reports.diagnostic_status("active", True, False, True)[0] == reports.ERROR
    assert reports.diagnostic_status("active", True, False, False) == (reports.OK, "serving")
    assert reports.pace_values(None) == {"control_period_ms": "every frame"}
    assert reports.pace_values(ControlPacer(0.08))["camera_interval_ms"] == "unknown"
