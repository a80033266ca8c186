"""Simulators on other hosts: ``sim`` nodes and ``train --attach`` in network namespaces of the
test's own (tests/netns.py), over real DDS with SUBNET discovery and UDP only. A host's link is
cut mid-run and restored: the learner loses that simulator within its step timeout, trains on
from the others (or waits, with none left), and takes it back at an episode start."""

from __future__ import annotations

import json
import re
import subprocess
import time
from pathlib import Path

import pytest

from tests.netns import HostNetwork, leftovers, unavailable
from tests.test_nodes_learner import COMMON, IMAGE, checkpoint_steps, wait_exit
from tests.waiting import wait_for

STEP_TIMEOUT_S = 2.0
WHY_NOT = unavailable()
pytestmark = pytest.mark.skipif(WHY_NOT is not None, reason=f"no stand-in hosts here: {WHY_NOT}")
LOG_LINE = re.compile(r"\[(\d+\.\d+)\] \[learner\]: (.*)")


@pytest.fixture
def network(request):
    """Stand-in hosts, removed at the end of the test whatever happens (the processes on them end first)."""
    made: list[HostNetwork] = []

    def make(hosts: list[str]) -> HostNetwork:
        made.append(HostNetwork(hosts))
        return made[-1]

    yield make
    for net in made:
        net.close()
    assert not leftovers()


def start_sim(processes, net: HostNetwork, ros_env, host: str, seed: int):
    return processes.executable("vibr_sim", "sim", ["--ros-args", "-r", f"__ns:=/{host}", "-p",
                                                    f"image_size:={IMAGE}", "-p", f"seed:={seed}"],
                                env=net.env(ros_env), prefix=net.command(host, []),
                                stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)


def start_train(processes, net: HostNetwork, ros_env, log: Path, args: list[str]):
    return processes.executable("vibr_learner", "train", [*COMMON, "--step-timeout-s", str(STEP_TIMEOUT_S), *args],
                                env=net.env(ros_env), prefix=net.command("learner", []),
                                stdout=open(log, "w"), stderr=subprocess.STDOUT)


def logged_at(log: Path, text: str) -> float | None:
    """The ROS time stamp (s) of the learner's first log line that holds ``text``."""
    for line in log.read_text().splitlines():
        match = LOG_LINE.search(line)
        if match and text in match.group(2):
            return float(match.group(1))
    return None


def rows(run: Path) -> list[tuple[int, int]]:
    """(step, environment) of each episode in train.csv."""
    path = run / "train.csv"
    lines = path.read_text().splitlines()[1:] if path.exists() else []
    return [(int(line.split(",")[0]), int(line.split(",")[3])) for line in lines]


def test_a_learner_trains_from_two_hosts_goes_on_when_one_drops_off_and_takes_it_back(processes, ros_env, tmp_path,
                                                                                       network):
    net = network(["learner", "sim0", "sim1"])
    for k in range(2):
        start_sim(processes, net, ros_env, f"sim{k}", 30 + k)
    run, log = tmp_path / "run", tmp_path / "train.log"
    proc = start_train(processes, net, ros_env, log, ["--attach", "sim0", "sim1", "--run-dir", str(run),
                                                      "--steps", "1500", "--initial-steps", "1500"])
    wait_for(lambda: {env for _, env in rows(run)} == {0, 1}, 180, "an episode from each host", proc, log)
    time.sleep(0.5)  # into the next episode: its steps stop coming
    cut_at = time.time()
    net.cut("sim1")
    wait_for(lambda: logged_at(log, "/sim1/ lost at step"), 30, "the loss of /sim1/", proc, log)
    assert logged_at(log, "/sim1/ lost at step") - cut_at < STEP_TIMEOUT_S + 1.0
    lost = max(step for step, _ in rows(run))
    wait_for(lambda: any(env == 0 and step > lost for step, env in rows(run)), 60, "an episode of /sim0/ alone",
             proc, log)
    net.restore("sim1")
    out = wait_exit(proc, log, 180)
    assert proc.returncode == 0, out
    summary = json.loads((run / "summary.json").read_text())
    assert summary["steps"] == 1500 and not summary["no_simulator_left"]
    envs = {e["name"]: e for e in summary["environments"]}
    [loss] = envs["/sim1/"]["losses"]
    assert loss["regained_at_step"] is not None and envs["/sim1/"]["lost_at_step"] is None, loss
    assert envs["/sim0/"]["losses"] == []
    assert any(env == 1 and step > loss["regained_at_step"] for step, env in rows(run)), "/sim1/ used again"
    assert "/sim1/ taken back at step" in out and "1 taken back after a loss" in out
    from vibr_learner.training.replay import MultiViewReplay
    from vibr_learner.training.run_dir import RunDir

    assert len(MultiViewReplay.load(RunDir(run).replay_path(1500))) == 1500  # nothing collected was lost


def test_a_lone_host_cut_for_30_s_finishes_its_run_and_one_cut_past_the_patience_resumes(processes, ros_env,
                                                                                          tmp_path, network):
    net = network(["learner", "sim0"])
    start_sim(processes, net, ros_env, "sim0", 40)
    run, log = tmp_path / "run", tmp_path / "train.log"
    steps = 600  # a cut after the first episode (125 steps) lands well inside the run, also on a loaded machine
    args = ["--attach", "sim0", "--steps", str(steps), "--initial-steps", str(steps)]
    proc = start_train(processes, net, ros_env, log, [*args, "--run-dir", str(run)])
    wait_for(lambda: rows(run), 180, "an episode", proc, log)
    time.sleep(0.5)  # mid-episode
    net.cut("sim0")
    wait_for(lambda: logged_at(log, "no simulator left: waiting up to 300 s"), 30, "the wait", proc, log)
    time.sleep(30)
    net.restore("sim0")
    out = wait_exit(proc, log, 120)
    assert proc.returncode == 0, out
    summary = json.loads((run / "summary.json").read_text())
    [loss] = summary["environments"][0]["losses"]
    assert summary["steps"] == steps and loss["lost_at_step"] < steps, (loss, out[-3000:])
    assert loss["regained_at_s"] is not None and loss["regained_at_s"] - loss["lost_at_s"] >= 30, (loss, out[-3000:])

    # Cut longer than the patience: the run ends as a stop does, and --resume continues it.
    run2, log2 = tmp_path / "run2", tmp_path / "train2.log"
    proc = start_train(processes, net, ros_env, log2, [*args, "--run-dir", str(run2), "--sim-patience-s", "3"])
    wait_for(lambda: rows(run2), 180, "an episode", proc, log2)
    net.cut("sim0")
    out = wait_exit(proc, log2, 60)
    assert proc.returncode == 1, out
    assert "no simulator came back within 3 s" in out and f"continue it with: train --resume {run2}" in out
    summary = json.loads((run2 / "summary.json").read_text())
    stopped_at = summary["steps"]
    assert summary["no_simulator_left"] and 125 <= stopped_at < steps
    assert checkpoint_steps(run2) == [stopped_at] and (run2 / "policy.pt").exists()
    net.restore("sim0")
    log3 = tmp_path / "train3.log"
    proc = start_train(processes, net, ros_env, log3, ["--resume", str(run2), "--attach", "sim0"])
    out = wait_exit(proc, log3, 180)
    assert proc.returncode == 0, out
    assert f"resumed from step {stopped_at}" in out
    assert json.loads((run2 / "summary.json").read_text())["steps"] == steps
