"""The policy that ships with the repository: the exported ``policy.pt`` of the default ``train``'s
seed-0 run, with its result files (docs/deployment.md). It says what it was trained for, and the
policy node serves it over DDS as well as ``train``'s own evaluation scored it."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from vibr_learner.training.export import load_policy
from vibr_learner.training.loop import EVAL_SEED_BASE
from vibr_learner.training.presets import DEFAULT_TASK

from vibr_msgs.msg import ActionCommand, StepInfo

from tests.test_nodes_policy import start_driven_episode, start_policy_node, with_logs
from tests.waiting import wait_for

REPO = Path(__file__).resolve().parents[1]
SHIPPED = REPO / "docs" / "results" / "default_train" / f"{DEFAULT_TASK}-vibr-seed0"
MAX_BYTES = 10 * 1024 * 1024


def run_config() -> dict:
    return yaml.safe_load((SHIPPED / "config.yaml").read_text())


def logged_final_returns(domain: str) -> list[float]:
    """The returns ``train``'s final evaluation logged for ``domain``, by episode."""
    with open(SHIPPED / "eval.csv") as f:
        rows = list(csv.DictReader(f))
    last = max(int(r["step"]) for r in rows)
    return [float(r["return"]) for r in rows if int(r["step"]) == last and r["domain"] == domain]


def test_the_shipped_policy_is_the_default_runs_and_says_what_it_was_trained_for():
    from vibr_sim.world import World

    path = SHIPPED / "policy.pt"
    assert path.stat().st_size < MAX_BYTES
    policy = load_policy(path, device="cpu")
    config, summary = run_config(), json.loads((SHIPPED / "summary.json").read_text())
    meta = policy.metadata
    assert meta["task"] == config["task"] == DEFAULT_TASK and meta["algo"] == config["agent"]["algo"] == "vibr"
    assert config["seed"] == 0 and config["preset"] == "cpu" and meta["step"] == summary["steps"]
    assert meta["observer"].startswith(f"{config['observers'][0]}-train-cam0")  # trained on view 0 of C0
    assert (meta["image_size"], meta["frame_stack"]) == (config["image_size"], config["frame_stack"])
    world = World(DEFAULT_TASK, ["C0"], image_size=meta["image_size"], seed=0)
    try:
        assert policy.control_period_s == pytest.approx(world.control_period_s)  # 2 x 0.02 s for finger_spin
        assert policy.actuator_names == world.actuator_names == ["proximal", "distal"]
        assert (meta["action_low"], meta["action_high"]) == (list(world.action_low), list(world.action_high))
    finally:
        world.close()
    # What its final evaluation scored is what the repository says it scores, and train's last
    # line said: the minutes, the curriculum and the random policy's return.
    assert set(summary["eval"]) == {"C0", "C1", "C2", "C3", "C4"}
    assert summary["eval"]["C0"] == pytest.approx(np.mean(logged_final_returns("C0")))
    last = (SHIPPED / "train_last_line.txt").read_text().strip()
    curriculum = ", ".join(f"{d} {v:.1f}" for d, v in summary["eval"].items())
    assert f"in {summary['wall_s'] / 60:.1f} min" in last and \
        f"final eval return {curriculum} (random policy {summary['random_return']:.1f})" in last, last


def test_the_policy_node_drives_the_simulator_with_the_shipped_policy_over_dds(processes, ros_env):
    """A whole C0 episode of the eval split in lockstep, advanced only by the policy node: its
    return is that of ``train``'s own evaluation of the same episode, far above the random policy's."""
    from vibr_sim.client import SimClient

    config, summary = run_config(), json.loads((SHIPPED / "summary.json").read_text())
    sim = processes.executable("vibr_sim", "sim", [
        "--ros-args", "-p", f"task:={config['task']}", "-p", "observers:=[C0]", "-p", "mode:=lockstep",
        "-p", f"image_size:={config['image_size']}", "-p", f"quality:={config['quality']}"], env=ros_env)
    policy = start_policy_node(processes, ros_env, SHIPPED / "policy.pt", "gap_timeout_s:=30.0",
                               "image_timeout_s:=30.0")
    client = SimClient(num_views=1)
    infos: list[StepInfo] = []
    actions: list[ActionCommand] = []
    try:
        client.node.create_subscription(StepInfo, "/step_info", infos.append, 1000)
        client.node.create_subscription(ActionCommand, "/action", actions.append, 1000)
        client.wait_ready(alive=lambda: sim.poll() is None)
        wait_for(lambda: policy.poll() is None and client.node.count_subscribers("/step_info") >= 2, 30,
                 "the policy node to join the simulator's topics")
        episode = start_driven_episode(client, actions, seed=EVAL_SEED_BASE, domains=["C0"], split="eval")
        wait_for(lambda: any(i.episode_index == episode and i.last for i in list(infos)), 240,
                 "the policy node to drive a whole episode")
        # A step the simulator publishes again (its waiting step, for a new subscriber) counts once.
        steps = {i.step_index: i for i in list(infos) if i.episode_index == episode}
        assert sorted(steps) == list(range(1000 // 2 + 1))  # finger_spin: 1000 control steps, action repeat 2
        achieved = sum(i.reward for i in steps.values())
    except (AssertionError, TimeoutError) as failure:
        raise with_logs(failure, processes, {"sim": sim, "policy": policy}) from failure
    finally:
        client.close()
    logged = logged_final_returns("C0")[0]
    random = summary["random_return"]
    assert achieved > 20 * max(random, 1.0), (achieved, random)
    assert abs(achieved - logged) <= 0.25 * logged, (achieved, logged)
