"""The recorder node over real DDS: a real World's steps published by a second process,
recorded raw to MCAP per episode, read back identical; SIGTERM finishes the open file."""

from __future__ import annotations

import ast
import re
import signal
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from vibr_learner.episodes import read_episodes

PEER = Path(__file__).parent / "ros_peers" / "world_publisher.py"


def wait_for(predicate, timeout: float, what: str, proc=None) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"process ended (rc {proc.returncode}) while waiting for {what}:\n"
                                 f"{proc.stdout.read()}")
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")
        time.sleep(0.05)


def start_pair(processes, ros_env, out: Path, truth: Path, episodes: int, steps: int, *extra: str):
    ns = ["--ros-args", "-r", "__ns:=/sim0"]
    recorder = processes.executable("vibr_learner", "record", [
        *ns, "-p", f"output:={out}", "-p", "cameras:=2", "-p", "seed:=3", "-p", "prefix:=test-",
        "-p", "chunk_size:=65536"], env=ros_env)
    peer = processes.python([str(PEER), str(truth), str(episodes), str(steps), *extra, *ns], env=ros_env)
    output = []
    for line in peer.stdout:  # the peer prints only "done ..." unless it fails
        output.append(line)
        if line.startswith("done"):
            return recorder, peer, line
    raise AssertionError(f"publisher failed (rc {peer.wait()}):\n{''.join(output)}")


def compare(episodes, truth, steps_per_episode: int) -> int:
    """Every recorded step equals what was published; returns the number of steps recorded."""
    published = {(int(e), int(s)): i for i, (e, s) in enumerate(zip(truth["episode"], truth["step"]))}
    recorded = 0
    for episode in episodes:
        assert episode.namespace == "sim0" and episode.metadata["task"] == "cartpole_swingup"
        assert episode.metadata["seed"] == "3" and episode.metadata["num_views"] == "2"
        for step in episode.steps:
            i = published[(episode.episode_index, step.step_index)]
            np.testing.assert_array_equal(np.stack(step.images), truth["pixels"][i])
            assert step.reward == truth["rewards"][i] and step.stamp_ns == truth["stamps"][i]
            if step.step_index < steps_per_episode - 1:
                np.testing.assert_array_equal(episode.actions[step.step_index], truth["actions"][i])
            recorded += 1
    return recorded


def test_recorder_writes_each_episode_as_published(ros_env, processes, tmp_path):
    out, truth_path = tmp_path / "episodes", tmp_path / "truth.npz"
    recorder, peer, line = start_pair(processes, ros_env, out, truth_path, episodes=2, steps=30)
    # Each episode's file is finished when its last step arrives, before the recorder stops.
    wait_for(lambda: len(list(out.glob("*.mcap"))) == 2, 30, "two finished episode files", recorder)
    assert processes.stop(recorder, signal.SIGINT) == 0
    log = recorder.stdout.read()
    truth = np.load(truth_path)
    files = sorted(out.glob("*.mcap"))
    assert [f.name for f in files] == ["test-sim0-episode_000000.mcap", "test-sim0-episode_000001.mcap"]
    assert not list(out.glob("*.part"))
    episodes = read_episodes(files)
    recorded = compare(episodes, truth, 30)
    summary = re.search(r"wrote 2 file\(s\); (\{.*\}); rejected 0", log)
    assert summary, f"{log}\nfiles: {sorted(p.name for p in out.iterdir())}"
    stats = ast.literal_eval(summary[1])
    # Whatever did not arrive is counted; on this loopback nearly everything arrives.
    published = len(truth["step"])
    print(f"recorded {recorded}/{published} steps published in {float(truth['elapsed']):.2f} s; {stats}",
          file=sys.stderr)
    assert stats["episodes"] == 2 and recorded >= published // 2
    if recorded < published:  # the machine was too busy for the recorder: the shortfall is counted
        assert stats["missing"] or stats["step_gaps"] or stats["late"]
    else:
        assert all(e.complete for e in episodes) and len(episodes) == 2


def test_sigterm_finishes_the_open_episode_file(ros_env, processes, tmp_path):
    out, truth_path = tmp_path / "episodes", tmp_path / "truth.npz"
    recorder, peer, _ = start_pair(processes, ros_env, out, truth_path, 1, 20, "open")
    wait_for(lambda: len(list(out.glob("*.mcap.part"))) == 1, 30, "the open episode file", recorder)
    time.sleep(1.0)  # let the last messages arrive
    assert processes.stop(recorder, signal.SIGTERM) == 0
    assert not list(out.glob("*.part"))
    [episode] = read_episodes(sorted(out.glob("*.mcap")))
    assert compare([episode], np.load(truth_path), 20) >= 18
    assert episode.steps[0].first and not episode.steps[-1].last


def test_bad_parameter_is_a_clear_error(ros_env, processes, tmp_path):
    proc = processes.executable("vibr_learner", "record", [
        "--ros-args", "-p", f"output:={tmp_path}", "-p", "cameras:=0"], env=ros_env)
    assert proc.wait(timeout=60) == 2
    assert "parameter 'cameras' must be at least 1" in proc.stdout.read()
