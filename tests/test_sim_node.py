"""The sim node over real DDS: a client in this process, the node in its own process."""

from __future__ import annotations

import re
import select
import time
from pathlib import Path

import numpy as np
import pytest

import rclpy  # noqa: F401 - a missing rclpy fails the DDS tier loudly, never skips it
from vibr_sim.client import SimClient

from tests.plugin_rig import write_plugin
from tests.waiting import LiveLog, wait_for

PEERS = Path(__file__).resolve().parent / "ros_peers"


def _start(processes, ros_env, *params: str, namespace: str = ""):
    args = ["--ros-args"]
    for p in params:
        args += ["-p", p]
    if namespace:
        args += ["-r", f"__ns:=/{namespace}"]
    return processes.executable("vibr_sim", "sim", args, env=ros_env)


def _most_received_episode(client: SimClient) -> list:
    """The complete steps of the episode of which this subscriber got the most (best-effort
    images drop on a loaded machine, or when the node runs free)."""
    by_episode: dict[int, list] = {}
    for step in list(client.steps):
        by_episode.setdefault(step.info.episode_index, []).append(step)
    return max(by_episode.values(), key=len, default=[])


def _rate_by_stamps(steps: list) -> float:
    """Steps per second by the node's own step indices and stamps: dropped steps and the
    test's timing do not enter."""
    return (steps[-1].info.step_index - steps[0].info.step_index) / ((steps[-1].stamp_ns - steps[0].stamp_ns) / 1e9)


@pytest.fixture
def client_factory(ros_env):
    clients = []

    def make(namespace: str = "", num_views: int = 2) -> SimClient:
        clients.append(SimClient(namespace, num_views, name=f"client_{len(clients)}"))
        return clients[-1]
    yield make
    for c in clients:
        c.close()


def test_lockstep_steps_reach_another_process_with_one_stamp(processes, ros_env, client_factory) -> None:
    proc = _start(processes, ros_env, "observers:=[C0, C2]", "image_size:=32", "wait_warning_period_s:=1.0",
                  "republish_period_s:=0.0")  # every step below is counted: no periodic copies
    log = LiveLog(proc)
    client = client_factory()
    client.wait_ready(alive=lambda: proc.poll() is None)
    response, first = client.reset(seed=7)
    assert response.success and list(response.observer_names) == ["C0-train-cam0-seed1", "C2-train-cam0-seed2"]
    # The response describes the simulator: what a learner needs without its task registry.
    assert (response.task, response.action_repeat, response.control_timestep) == ("cartpole_swingup", 8, 0.01)
    assert (list(response.action_low), list(response.action_high)) == ([-1.0], [1.0])
    assert first.info.first and first.info.step_index == 0 and first.info.episode_index == response.episode_index
    assert first.info.task == "cartpole_swingup" and first.info.action_repeat == 8
    assert list(first.info.observer_names) == list(response.observer_names)
    assert first.arrival_order[-1] == "info"  # step_info is published last
    for k in range(2):
        msg = first.images[k]
        assert (msg.encoding, msg.height, msg.width, msg.step) == ("rgb8", 32, 32, 96)
        assert msg.header.frame_id == f"camera_{k}"
        assert msg.header.stamp == first.info.header.stamp == first.joint_state.header.stamp
    assert list(first.joint_state.name) == ["slider", "hinge_1"]
    assert np.abs(first.rgb(0).astype(int) - first.rgb(1).astype(int)).mean() > 5  # C0 vs C2

    # Lockstep: nothing moves until the action of the current step arrives. (Copies of a waiting
    # step, for a subscriber that matched late, may come: count distinct stamps.)
    def stamps() -> int:
        return len({s.stamp_ns for s in client.steps})

    before, since = stamps(), len(log.lines)
    # The node says it has waited a second for the action of this step (it checks every 0.25 s).
    log.wait_line(lambda line: f"for the action of episode {first.info.episode_index} step 0" in line, 30,
                  "the node's warning that it waits for the first action", since)
    assert stamps() == before
    step = first
    for i in range(1, 6):
        client.act(step, [0.5])
        step = client.wait_step(response.episode_index, i)
        assert not step.info.first and step.info.header.stamp != first.info.header.stamp
        assert all(step.images[k].header.stamp == step.info.header.stamp for k in range(2))

    # Bad actions are refused and the step keeps waiting; stale ones are ignored; out of
    # bounds is clipped.
    client.act(step, [0.1, 0.2])
    client.act(step, [float("nan")])
    client.act(step, [float("inf")])
    client.act(step, [0.3], step_index=step.info.step_index - 2)
    # The action of the step before (its sender lacks the current step) gets the current step
    # again, under its own stamp, and does not step. The node takes actions in order, so by the
    # time that copy comes it has handled (and not stepped on) every action above.
    copies = sum(s.stamp_ns == step.stamp_ns for s in client.steps)
    client.act(step, [0.3], step_index=step.info.step_index - 1)
    wait_for(lambda: sum(s.stamp_ns == step.stamp_ns for s in client.steps) > copies, 20,
               "the current step again")
    again = client.steps[-1]
    assert stamps() == before + 5 and again is not step
    assert again.info.header.stamp == step.info.header.stamp and again.info.step_index == step.info.step_index
    assert again.rgb(0).tobytes() == step.rgb(0).tobytes()
    client.act(step, [25.0])
    nxt = client.wait_step(response.episode_index, step.info.step_index + 1)
    assert nxt.info.reward >= 0.0

    # reset can change the domains; a bad request is refused with the valid choices.
    refused, none = client.reset(domains=["C1", "C9"])
    assert not refused.success and "valid domains: C0, C1, C2, C3, C4" in refused.message and none is None
    changed, first2 = client.reset(domains=["C3", "C4"], split="eval")
    assert changed.success and changed.episode_index == response.episode_index + 1
    assert list(first2.info.observer_names) == ["C3-eval-cam0-seed1", "C4-eval-cam0-seed2"]

    assert processes.stop(proc) == 0
    log = log.text()
    assert log.count("refused an action") == 2, log  # once per kind: length, nonfinite
    assert "waiting" in log and "for the action of episode" in log  # the long wait was logged
    assert re.search(r"\d+ steps re-published \(1 for a repeated action, \d+ for a new subscriber, 0 while "
                     r"waiting\); refused actions 1 wrong length, 2 NaN/inf", log), log  # reported at shutdown


def _wait_line(proc, pattern: str, timeout: float) -> tuple[re.Match, float]:
    """The first line of ``proc``'s output that matches ``pattern``, and when it came."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if not select.select([proc.stdout], [], [], max(deadline - time.monotonic(), 0))[0]:
            break
        line = proc.stdout.readline()
        if not line:
            break
        match = re.search(pattern, line)
        if match:
            return match, time.monotonic()
    pytest.fail(f"no line matching {pattern!r} within {timeout} s")


def test_a_plug_in_rigs_views_each_publish_their_camera_info_with_the_images_stamp_and_frame(
        processes, ros_env, client_factory, tmp_path) -> None:
    """A plug-in task's two named cameras: each camera_<k>/image_raw has its camera_<k>/camera_info
    beside it, same stamp and frame_id, the pinhole of the camera's fovy, sensor-data QoS."""
    from rclpy.qos import ReliabilityPolicy

    from vibr_interface import camera_info_topic, full_topic

    plugin = write_plugin(tmp_path)
    proc = _start(processes, ros_env, f"task:={plugin}:make", "observers:=[C0, C2]", "cameras:=[front_left, top]",
                  "image_size:=40", "frame_id_prefix:=rig/")
    client = client_factory()
    client.wait_ready(alive=lambda: proc.poll() is None)
    response, first = client.reset(seed=2)
    assert list(response.observer_names) == ["C0-train-camfront_left-seed1", "C2-train-camtop-seed2"]
    assert (response.task, response.action_repeat) == (f"{plugin}:make", 2)
    client.act(first, [0.5])
    second = client.wait_step(response.episode_index, 1)
    for step in (first, second):  # best effort: a lost one comes again with the waiting step's copies
        wait_for(lambda s=step: len(client.camera_infos.get(s.stamp_ns, {})) == 2, 20,
                 f"camera_info of both views at step {step.info.step_index}", proc)
        for k, fovy in enumerate((50.0, 70.0)):
            info, image = client.camera_infos[step.stamp_ns][k], step.images[k]
            assert info.header.frame_id == image.header.frame_id == f"rig/{k}"
            assert (info.header.stamp.sec, info.header.stamp.nanosec) == (image.header.stamp.sec,
                                                                         image.header.stamp.nanosec)
            focal = 20.0 / np.tan(np.radians(fovy) / 2)
            assert (info.width, info.height, info.distortion_model) == (40, 40, "plumb_bob")
            np.testing.assert_allclose(info.k, [focal, 0, 19.5, 0, focal, 19.5, 0, 0, 1])
            np.testing.assert_allclose(info.p, [focal, 0, 19.5, 0, 0, focal, 19.5, 0, 0, 0, 1, 0])
    for k in range(2):
        [publisher] = client.node.get_publishers_info_by_topic(full_topic("", camera_info_topic(k)))
        assert publisher.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT


@pytest.mark.parametrize("period", ["0.0", "1.0"], ids=["on-match-only", "default"])
def test_a_client_that_joins_a_waiting_lockstep_simulator_late_moves_it(processes, ros_env, period) -> None:
    sim = _start(processes, ros_env, "observers:=[C0]", "image_size:=16", f"republish_period_s:={period}",
                 namespace="sim0")
    _wait_line(sim, r"cartpole_swingup with 1 views", 60)  # up: its first step went out to nobody
    time.sleep(2.0)  # the first step has waited a while when the client joins (a set-up, not a wait)
    client = processes.python([str(PEERS / "late_answerer.py"), "/sim0", "1"], env=ros_env)
    _, started = _wait_line(client, r"^up$", 60)  # its node exists (Python and rclpy start slowly when loaded)
    first, _ = _wait_line(client, r"answered (\d+) (\d+)", 20)
    assert first.groups() == ("0", "0")  # the step published before the client existed
    _, moved_at = _wait_line(client, r"answered 0 5", 20)  # the episode advances
    assert moved_at - started < 5.0, f"the episode advanced {moved_at - started:.1f} s after the client's node was up"


def test_a_waiting_step_goes_out_again_under_its_stamp_at_the_set_period(processes, ros_env, client_factory) -> None:
    proc = _start(processes, ros_env, "observers:=[C0]", "image_size:=16", "republish_period_s:=0.4")
    client = client_factory(num_views=1)
    client.wait_ready(alive=lambda: proc.poll() is None)
    response, first = client.reset(seed=4)
    def copies():
        return [s for s in client.steps if s.info.episode_index == response.episode_index]
    wait_for(lambda: len(copies()) >= 4, 20, "the first step and three copies")
    copies = copies()
    assert len(copies) >= 4, len(copies)
    assert {(s.stamp_ns, s.info.step_index) for s in copies} == {(first.stamp_ns, 0)}  # nothing moved
    assert all(c.rgb(0).tobytes() == first.rgb(0).tobytes() for c in copies)
    client.act(first, [0.0])
    assert client.wait_step(response.episode_index, 1).stamp_ns != first.stamp_ns
    assert processes.stop(proc) == 0
    log = proc.stdout.read()
    # Every copy the client saw was counted by the node (some may answer a late subscription
    # match rather than the period), and the period fired more than once.
    total = int(re.search(r"(\d+) steps re-published", log).group(1))
    waiting = int(re.search(r"(\d+) while waiting", log).group(1))
    assert total >= len(copies) - 1 and waiting >= 2, log


def test_episode_end_starts_the_next_episode_by_itself(processes, ros_env, client_factory) -> None:
    proc = _start(processes, ros_env, "observers:=[C0]", "image_size:=8")
    client = client_factory(num_views=1)
    client.wait_ready(alive=lambda: proc.poll() is None)
    response, step = client.reset(seed=1)
    episode = response.episode_index
    while not step.info.last:
        client.act(step, [1.0])
        step = client.wait_step(episode, step.info.step_index + 1)
    assert step.info.step_index == 125 and step.info.discount == 1.0
    nxt = client.wait_step(episode + 1, 0)
    assert nxt.info.first and nxt.info.reward == 0.0


def test_a_reset_that_asks_for_the_learners_image_size_gets_its_pixels(processes, ros_env, client_factory) -> None:
    """A simulator started at its 84 px (a launch file, a container) renders at 64 px from the
    reset of a learner that trains at 64 px: the pixels of a world made at 64 px, as the
    learner's own simulators render."""
    from vibr_sim.node import observer_specs
    from vibr_sim.world import World

    proc = _start(processes, ros_env, "observers:=[C0, C2]")
    client = client_factory()
    client.wait_ready(alive=lambda: proc.poll() is None)
    _, first = client.reset(seed=5, image_size=64)
    with World("cartpole_swingup", observer_specs(["C0", "C2"], "train", ["0"]), image_size=64) as world:
        expected = world.reset(seed=5).images
    assert [first.rgb(k).shape for k in range(2)] == [(64, 64, 3)] * 2
    assert all(np.array_equal(first.rgb(k), expected[k]) for k in range(2))
    wait_for(lambda: len(client.camera_infos.get(first.stamp_ns, {})) == 2, 10, "the step's camera_info")
    info = client.camera_infos[first.stamp_ns]
    assert [(info[k].width, info[k].height) for k in range(2)] == [(64, 64)] * 2
    _, again = client.reset(seed=5)  # 0 keeps the size
    assert again.rgb(0).shape == (64, 64, 3)
    assert LiveLog(proc).wait_line(lambda line: "rendering 64 x 64 px from episode" in line, 10, "the size's log line")


def test_two_instances_side_by_side_under_namespaces(processes, ros_env, client_factory) -> None:
    sims = {ns: _start(processes, ros_env, f"observers:=[C{i}]", "image_size:=16", f"task:={task}", namespace=ns)
            for i, (ns, task) in enumerate([("sim0", "reacher_easy"), ("sim1", "finger_spin")])}
    clients = {ns: client_factory(ns, num_views=1) for ns in sims}
    for ns, c in clients.items():
        c.wait_ready(alive=lambda p=sims[ns]: p.poll() is None)
    firsts = {ns: c.reset(seed=3)[1] for ns, c in clients.items()}
    assert list(firsts["sim0"].info.observer_names) == ["C0-train-cam0-seed1"]
    assert list(firsts["sim1"].info.observer_names) == ["C1-train-cam0-seed1"]
    assert firsts["sim0"].info.task == "reacher_easy" and firsts["sim1"].info.task == "finger_spin"
    for ns, c in clients.items():
        c.act(firsts[ns], [0.2, -0.2])
        assert c.wait_step(firsts[ns].info.episode_index, 1).info.task == firsts[ns].info.task


def test_realtime_mode_runs_at_its_rate_and_holds_the_action(processes, ros_env, client_factory) -> None:
    proc = _start(processes, ros_env, "observers:=[C0]", "image_size:=16", "mode:=realtime", "rate_hz:=20.0")
    client = client_factory(num_views=1)
    client.wait_ready(alive=lambda: proc.poll() is None)
    start = client.produced()

    def indices() -> int:
        steps = _most_received_episode(client)
        return steps[-1].info.step_index - steps[0].info.step_index if steps else 0

    wait_for(lambda: client.produced() - start >= 40 and indices() >= 10, 60, "40 steps, 10 of them complete")
    rate = _rate_by_stamps(_most_received_episode(client))
    assert 10.0 <= rate <= 22.0, rate  # never faster than 20 Hz; a loaded machine may slow it
    last = client.steps[-1]
    client.act(last, [1.0])
    held = client.produced()
    wait_for(lambda: client.produced() - held >= 20, 30, "20 steps after the action")
    # Held for those 20 steps (1.6 s of simulated time), the push drives the cart far to the right.
    assert client.steps[-1].joint_state.position[0] - last.joint_state.position[0] > 0.5


def test_bad_start_parameters_stop_the_node_with_the_choices(processes, ros_env, tmp_path) -> None:
    cases = {
        "task:=cartpole_bogus": "valid tasks: cartpole_swingup",
        f"task:={write_plugin(tmp_path)}:no_cameras": "its model has no cameras",
        "observers:=[C0, C7]": "valid domains: C0, C1, C2, C3, C4",
        "cameras:=[3]": "valid cameras: 0 (fixed), 1 (lookatcart)",
        f"background_dir:={tmp_path / 'nope'}": "does not exist",
        "mode:=turbo": "valid modes: lockstep, realtime",
        "quality:=ultra": "valid qualities: fast, standard",
        "wait_warning_period_s:=0.0": "wait_warning_period_s must be > 0",
        "image_size:=big": "expecting type 'INTEGER'",
    }
    procs = {param: _start(processes, ros_env, param) for param in cases}
    for param, expected in cases.items():
        proc = procs[param]
        out, _ = proc.communicate(timeout=60)
        assert proc.returncode == 2, (param, out)
        assert expected in out, (param, out)


def test_free_running_realtime_still_answers_reset(processes, ros_env, client_factory) -> None:
    proc = _start(processes, ros_env, "observers:=[C0]", "image_size:=16", "mode:=realtime", "rate_hz:=0.0")
    client = client_factory(num_views=1)
    client.wait_ready(alive=lambda: proc.poll() is None)
    start = client.produced()
    wait_for(lambda: client.produced() - start >= 100, 60, "100 steps")
    # As fast as it goes (batches of ~10 ms; ~300/s when idle), by the node's own step indices
    # and stamps: far above any rate it would be held to (the task's 12.5 Hz).
    steps = _most_received_episode(client)
    assert len(steps) >= 2, len(steps)
    rate = _rate_by_stamps(steps)
    assert rate > 25.0, rate
    # Running free, the node outpaces this Python subscriber, which drops best-effort images:
    # check the new episode through step_info.
    response, _ = client.reset(seed=2, wait_first=False)
    assert response.success
    # At ~300 steps/s an episode lasts 0.4 s, and step_info keeps the last 10 samples: a starved
    # subscriber may see none of the new episode, but steps of an episode after it mean it ran.
    episode = response.episode_index
    wait_for(lambda: client.last_step_index(episode) >= 5 or client.last_step_index(episode + 1) >= 0, 20,
             "step 5 of the new episode, or the one after it")
    code = processes.stop(proc)
    log = proc.stdout.read()
    assert code == 0 and "stats: " in log, log


def test_waiting_for_a_simulator_that_is_not_there_names_what_is_missing(client_factory) -> None:
    """The wait the learner and the client share: a wrong namespace or domain reads as such."""
    client = client_factory("nowhere", num_views=2)
    with pytest.raises(RuntimeError, match="exited while starting"):
        client.wait_ready(timeout=5.0, alive=lambda: False)
    started = time.monotonic()
    with pytest.raises(RuntimeError) as err:
        client.wait_ready(timeout=1.0)
    assert time.monotonic() - started < 10.0
    message = str(err.value)
    assert message.startswith("no simulator found under /nowhere/ within 1 s; missing: ")
    for missing in ["/nowhere/camera_0/image_raw", "/nowhere/camera_1/image_raw", "/nowhere/joint_states",
                    "/nowhere/step_info", "/nowhere/reset (service)", "/nowhere/action (no subscriber)"]:
        assert missing in message
    assert "ROS_DOMAIN_ID" in message
