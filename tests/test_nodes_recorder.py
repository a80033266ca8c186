"""The recorder node over real DDS, beside a real vibr_sim node and a client that acts:
episodes recorded raw to MCAP read back with the pixels, actions and rewards that went over
the wire; SIGTERM finishes the open episode's file; at the simulator's full speed (K = 2)
whatever the recorder misses is counted; episodes recorded as JPEG train with
``train --dataset``."""

from __future__ import annotations

import ast
import re
import signal
import sys
import time

import numpy as np
import pytest
from mcap.reader import make_reader

import rclpy  # noqa: E402,F401 - a missing rclpy fails the DDS tier loudly, never skips it
from vibr_sim.client import SimClient  # noqa: E402

from tests.test_observations_images import psnr  # noqa: E402
from tests.waiting import LiveLog, wait_for  # noqa: E402
from vibr_learner.episodes import read_episodes  # noqa: E402

NS = ["-r", "__ns:=/sim0"]


def counts(log) -> list[dict]:
    """The recorder's periodic counts (stats_period_s) in ``log``, oldest first."""
    return [ast.literal_eval(m[1]) for line in list(log.lines)
            if (m := re.search(r"recorded (\{.*\}), rejected \d+", line))]


def latest(log) -> dict:
    """The recorder's newest counts in ``log``."""
    found = counts(log)
    return found[-1] if found else {"messages": 0, "steps": 0, "step_gaps": 0}


STATS_PERIOD_S = 0.2  # the recorder logs its counts this often: what the tests wait on


@pytest.fixture
def rig(ros_env, processes, tmp_path):
    """A sim node, a recorder and a client, all under /sim0; yields a starter."""
    made = []

    def start(*sim_params: str, recorder_params: tuple[str, ...] = ()):
        out = tmp_path / "episodes"
        sim = processes.executable("vibr_sim", "sim", [
            "--ros-args", *NS, "-p", "observers:=[C0, C2]", "-p", "seed:=3",
            *[a for p in sim_params for a in ("-p", p)]], env=ros_env)
        recorder = processes.executable("vibr_learner", "record", [
            "--ros-args", *NS, "-p", f"output:={out}", "-p", "cameras:=2", "-p", "seed:=3", "-p", "prefix:=test-",
            "-p", "chunk_size:=65536", "-p", "linger_s:=0.5", "-p", f"stats_period_s:={STATS_PERIOD_S}",
            *[a for p in recorder_params for a in ("-p", p)]], env=ros_env)
        log = LiveLog(recorder)
        client = SimClient("sim0", num_views=2, name="recorder_test_client")
        made.append(client)
        client.wait_ready(alive=lambda: sim.poll() is None)
        # The recorder must be subscribed to every topic before anything worth keeping is sent: it
        # has recorded the simulator's first step (all six messages; a waiting lockstep simulator
        # publishes it again every second) and our action publisher has matched it.
        wait_for(lambda: latest(log)["messages"] >= 6 and client.action_pub.get_subscription_count() >= 2, 60,
                 "the recorder to record the simulator's first step", recorder, log)
        return sim, recorder, client, out, log

    yield start
    for client in made:
        client.close()


def final_stats(log: str, files: int) -> dict:
    summary = re.search(rf"wrote {files} file\(s\); (\{{.*\}}); rejected 0", log)
    assert summary, log
    return ast.literal_eval(summary[1])


def drive(client, lengths: tuple[int, ...], log):
    """Drives episodes of ``lengths`` steps with random actions, each step only once the recorder
    has written the one before, and waits until it has written all of their messages; (steps
    received, actions sent), keyed by (episode, step).

    Paced so that what is checked is what the recorder writes, not whether a starved recorder
    keeps up (the next test bounds that): a message lost on the way (a best-effort image) comes
    again with the waiting step's periodic re-publish."""
    rng = np.random.default_rng(0)
    expected = latest(log)["messages"]
    sent: dict[tuple[int, int], np.ndarray] = {}
    received = {}

    def recorded(more: int) -> None:
        nonlocal expected
        expected += more
        wait_for(lambda: latest(log)["messages"] >= expected, 60,
                 f"the recorder to write {expected} messages", log.proc, log)

    for length in lengths:  # each reset ends the episode before
        response, step = client.reset(seed=int(rng.integers(1000)))
        assert response.success
        for t in range(length):
            received[(step.info.episode_index, t)] = step
            recorded(6 + (t > 0))  # two images, their camera_info, the joint state, step_info, the action before
            if t == length - 1:
                break
            action = rng.uniform(-1, 1, size=1)
            client.act(step, action)
            sent[(step.info.episode_index, t)] = action
            step = client.wait_step(step.info.episode_index, t + 1)
    return received, sent


def test_recorded_episodes_read_back_as_sent_and_sigterm_finishes_the_open_one(rig, processes):
    sim, recorder, client, out, live = rig()
    lengths = (12, 8)
    received, sent = drive(client, lengths, live)  # SIGTERM ends the second episode
    assert processes.stop(recorder, signal.SIGTERM) == 0
    log = live.text()
    assert not list(out.glob("*.part"))
    episodes = {e.episode_index: e for e in read_episodes(sorted(out.glob("*.mcap")))}
    acted = sorted({e for e, _ in received})
    assert set(acted) <= set(episodes), (acted, sorted(episodes))
    for index, length in zip(acted, lengths):
        episode = episodes[index]
        assert episode.namespace == "sim0" and episode.metadata["seed"] == "3"
        assert episode.metadata["task"] == "cartpole_swingup"
        assert [s.step_index for s in episode.steps] == list(range(length))
        for step in episode.steps:
            wire = received[(index, step.step_index)]
            for k in range(2):
                np.testing.assert_array_equal(step.images[k], wire.rgb(k))
            assert step.reward == wire.info.reward and step.first == wire.info.first
            np.testing.assert_array_equal(step.joint_positions, wire.joint_state.position)
        assert sorted(episode.actions) == list(range(length - 1))
        for t in range(length - 1):
            np.testing.assert_array_equal(episode.actions[t], sent[(index, t)])
        # Each camera's camera_info went into the file beside its images, one per step.
        with open(episode.path, "rb") as f:
            summary = make_reader(f).get_summary()
        counts = {c.topic: summary.statistics.channel_message_counts.get(c.id, 0) for c in summary.channels.values()}
        assert counts["/sim0/camera_0/camera_info"] == counts["/sim0/camera_1/camera_info"] == length
    stats = final_stats(log, len(episodes))
    assert stats["step_gaps"] == 0 and stats["late"] == 0
    # The simulator publishes a waiting step again for subscribers that match late (the client,
    # the recorder); the recorder keeps the first copy of each message (the read-back above) and
    # counts the others as repeated: at most 2 images, their camera_info, the joint state and
    # step_info per copy.
    assert processes.stop(sim) == 0
    copies = int(re.search(r"(\d+) steps re-published", sim.stdout.read()).group(1))
    assert stats["repeated"] <= 6 * copies


def test_a_recorder_stopped_while_episodes_go_on_counts_every_step_it_lost(rig, processes):
    """A recorder starved while a lockstep simulator and its client go on (here stopped with
    SIGSTOP for a whole drive of 12 + 8 steps): DDS brings back only the publisher's last few
    step_info and none of the images. Each step it knows of is recorded or counted as a gap,
    the first steps of the episode it missed included; nothing is lost silently."""
    sim, recorder, client, out, live = rig()
    rng = np.random.default_rng(0)
    recorder.send_signal(signal.SIGSTOP)
    try:
        for length in (12, 8):
            response, step = client.reset(seed=int(rng.integers(1000)))
            assert response.success
            for t in range(length - 1):
                client.act(step, rng.uniform(-1, 1, size=1))
                step = client.wait_step(step.info.episode_index, t + 1)
    finally:
        recorder.send_signal(signal.SIGCONT)
    published = 1 + 12 + 8  # the waiting first step it recorded before, then both episodes
    wait_for(lambda: latest(live)["steps"] + latest(live)["step_gaps"] >= published, 60,
             f"the recorder to account for all {published} steps", recorder, live)
    assert processes.stop(recorder, signal.SIGTERM) == 0
    files = sorted(out.glob("*.mcap"))
    stats = final_stats(live.text(), len(files))
    assert stats["steps"] + stats["step_gaps"] == published and stats["step_gaps"] > 0, stats
    # The steps read back are the complete ones; each that lacks a part is counted as missing it.
    incomplete = stats["steps"] - sum(len(e.steps) for e in read_episodes(files))
    assert 0 <= incomplete <= sum(n for topic, n in stats["missing"].items() if topic != "action"), stats
    print(f"stopped through the drive, the recorder counted {stats}")


@pytest.mark.parametrize("rate_hz, least", [(50.0, 0.95), (0.0, 0.6)], ids=["50_hz", "full_speed"])
def test_recorder_keeps_up_with_the_simulator_and_counts_what_it_misses(rig, processes, rate_hz, least):
    """The loss bounds this 2-core machine, shared with other jobs, holds (K = 2, 84 px, 300 steps):
    beside a simulator at 50 Hz (which reaches 35-44 steps/s at load ~11) the recorder writes at
    least 95% of the steps it knows of complete (measured: 100% in 3 of 3 runs); beside one
    running as fast as it goes (70-105 steps/s), which outpaces this Python recorder, at least
    60% (measured: 69-93% at load 10-12, 86-100% at load 5), so a recorder that drops every
    other image (50.0%) fails. Whatever it misses is counted, never lost silently."""
    sim, recorder, client, out, live = rig("mode:=realtime", f"rate_hz:={rate_hz}")
    start, started = client.produced(), time.monotonic()
    wait_for(lambda: client.produced() - start >= 300, 120, "300 steps of the simulator")
    assert processes.stop(sim, signal.SIGINT) == 0
    rate = (client.produced() - start) / (time.monotonic() - started)

    def drained() -> bool:  # three counts in a row with nothing new: its queues are empty
        found = counts(live)
        return len(found) >= 3 and found[-1]["messages"] == found[-2]["messages"] == found[-3]["messages"]

    wait_for(drained, 30, "the recorder to write what it received", recorder, live)
    assert processes.stop(recorder, signal.SIGINT) == 0
    log = live.text()
    files = sorted(out.glob("*.mcap"))
    stats = final_stats(log, len(files))
    complete = sum(len(e.steps) for e in read_episodes(files))
    # Nobody acts in realtime mode, so "action" is missing from every step; that is no loss.
    parts_missing = sum(n for topic, n in stats["missing"].items() if topic != "action")  # >= steps missing any
    known = stats["steps"] + stats["step_gaps"]  # every step the recorder saw, or saw it missed
    print(f"sim at {rate_hz:g} Hz published ~{rate:.0f} steps/s; recorder: {stats['steps']} step_info, {complete} "
          f"complete steps of {known} ({complete / known:.1%}) in {len(files)} files, counted missing "
          f"{stats['missing']}, gaps {stats['step_gaps']} (machine shared)", file=sys.stderr)
    assert stats["steps"] > 0 and complete > 0
    # Nothing vanishes silently: every step_info received is a complete step or counted.
    assert complete + parts_missing >= stats["steps"] - 1
    assert complete >= least * known


def test_bad_parameter_is_a_clear_error(ros_env, processes, tmp_path):
    proc = processes.executable("vibr_learner", "record", [
        "--ros-args", "-p", f"output:={tmp_path}", "-p", "cameras:=0"], env=ros_env)
    assert proc.wait(timeout=60) == 2
    assert "parameter 'cameras' must be at least 1" in proc.stdout.read()


def test_episodes_recorded_as_jpeg_train_with_train_dataset(rig, processes, ros_env, tmp_path):
    """Real robots' recordings often hold only compressed camera streams: recorded so, they train."""
    sim, recorder, client, out, live = rig(recorder_params=("compression:=jpeg", "jpeg_quality:=90"))
    received, sent = drive(client, (30, 30), live)
    assert processes.stop(recorder, signal.SIGINT) == 0
    log = live.text()
    assert "camera images saved as JPEG (quality 90) on /sim0/camera_0/image_raw/compressed" in log, log
    files = sorted(out.glob("*.mcap"))
    episodes = read_episodes(files)
    assert sum(len(e.steps) for e in episodes) >= 55
    checked = 0
    for episode in episodes:  # JPEG pixels, within its error of what went over the wire
        for step in episode.steps:
            wire = received.get((episode.episode_index, step.step_index))
            if wire is not None:
                assert all(psnr(step.images[k], wire.rgb(k)) >= 30.0 for k in range(2))
                checked += 1
    assert checked >= 55
    processes.stop(sim)
    run = tmp_path / "run"
    train = processes.executable("vibr_learner", "train", [
        "--dataset", *map(str, files), "--task", "cartpole_swingup", "--run-dir", str(run), "--steps", "5",
        "--initial-steps", "5",
        "--image-size", "48", "--batch-size", "16", "--eval-every", "0", "--final-eval-domains", "--eval-domains", "C0",
        "--eval-episodes", "1", "--checkpoint-every", "0", "--no-progress", "--device", "cpu"], env=ros_env)
    out_text, _ = train.communicate(timeout=240)
    assert train.returncode == 0, out_text[-3000:]
    transitions = int(re.search(r"replay filled with (\d+) transitions", out_text)[1])
    assert transitions >= 50, out_text[-3000:]
    assert "done: 5 steps" in out_text and (run / "policy.pt").exists()
