"""Exported TorchScript policy: metadata, task units, view ensembling, no training code."""

import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from vibr_learner.agent import VIBRSAC, AgentConfig
from vibr_learner.training.export import export_policy, load_policy

OBS = (9, 32, 32)
META = {"task": "walker_walk", "action_low": [-1.0, -2.0], "action_high": [1.0, 4.0],
        "observer": "C2", "step": 1000}


@pytest.fixture
def agent() -> VIBRSAC:
    return VIBRSAC(OBS, 2, 2, AgentConfig(hidden_dim=32, feature_dim=8, num_filters=8), "cpu")


def to_task_units(unit: np.ndarray) -> np.ndarray:
    low, high = np.array(META["action_low"]), np.array(META["action_high"])
    return low + (unit + 1) / 2 * (high - low)


def test_single_view_policy_matches_the_agent(tmp_path, agent):
    meta = export_policy(agent, tmp_path / "policy.pt", META)
    policy = load_policy(tmp_path / "policy.pt", "cpu")
    assert policy.metadata == meta
    assert (policy.frame_stack, policy.image_size, meta["algo"], meta["observer"]) == (3, 32, "vibr", "C2")
    stacks = np.random.default_rng(0).integers(0, 256, (1, *OBS), dtype=np.uint8)
    expected = to_task_units(agent.act(stacks, explore=False))
    assert np.allclose(policy.act(stacks), expected, atol=1e-5)


def test_several_views_are_ensembled_like_the_learner(tmp_path, agent):
    export_policy(agent, tmp_path / "policy.pt", META)
    policy = load_policy(tmp_path / "policy.pt", "cpu")
    stacks = np.random.default_rng(1).integers(0, 256, (3, *OBS), dtype=np.uint8)
    with torch.no_grad():
        conv = agent.encoder(torch.from_numpy(stacks))
        candidates = agent.actor.mean_action(conv)
        features = agent.critic.trunk(conv)
        score = [np.mean([agent.critic.heads(features[v:v + 1], candidates[c:c + 1]).min().item()
                          for v in range(3)]) for c in range(3)]
    best = candidates[int(np.argmax(score))].numpy()
    assert np.allclose(policy.act(stacks), to_task_units(best), atol=1e-5)


def test_loading_needs_no_training_code(tmp_path, agent):
    export_policy(agent, tmp_path / "policy.pt", META)
    script = f"""
import sys, importlib.abc
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path, target=None):
        if name.startswith("vibr_learner.agent"):
            raise ImportError("training code imported: " + name)
sys.meta_path.insert(0, Block())
import numpy as np
from vibr_learner.training.export import load_policy
policy = load_policy({str(tmp_path / 'policy.pt')!r})
print(policy.act(np.zeros((2, 9, 32, 32), np.uint8)).tolist())
"""
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert len(json.loads(out.stdout.strip().splitlines()[-1])) == 2


def test_the_control_period_travels_with_the_policy(tmp_path, agent):
    export_policy(agent, tmp_path / "policy.pt", {**META, "control_period_s": 0.05})
    assert load_policy(tmp_path / "policy.pt", "cpu").control_period_s == 0.05
    export_policy(agent, tmp_path / "old.pt", META)  # as policies exported before it was recorded
    assert load_policy(tmp_path / "old.pt", "cpu").control_period_s is None
    for bad in (0.0, -0.08, "0.08", float("nan")):
        with pytest.raises(ValueError, match="control_period_s must be a positive number of seconds"):
            export_policy(agent, tmp_path / "bad.pt", {**META, "control_period_s": bad})


def test_the_actuator_names_travel_with_the_policy_in_the_action_order(tmp_path, agent):
    export_policy(agent, tmp_path / "policy.pt", {**META, "actuator_names": ("right_hip", "left_hip")})
    policy = load_policy(tmp_path / "policy.pt", "cpu")
    assert policy.actuator_names == policy.metadata["actuator_names"] == ["right_hip", "left_hip"]
    export_policy(agent, tmp_path / "old.pt", META)  # as policies exported before they were recorded
    assert load_policy(tmp_path / "old.pt", "cpu").actuator_names is None
    for bad in (["right_hip"], ["hip", "hip"], ["right_hip", ""], "right_hip left_hip", ["right_hip", 3]):
        with pytest.raises(ValueError, match="actuator_names must be 2 distinct non-empty names"):
            export_policy(agent, tmp_path / "bad.pt", {**META, "actuator_names": bad})


def test_bad_metadata_input_and_files_are_clear_errors(tmp_path, agent):
    with pytest.raises(ValueError, match="lacks"):
        export_policy(agent, tmp_path / "policy.pt", {"task": "walker_walk"})
    with pytest.raises(ValueError, match="frame_stack"):
        export_policy(agent, tmp_path / "policy.pt", {**META, "frame_stack": 4})
    export_policy(agent, tmp_path / "policy.pt", META)
    policy = load_policy(tmp_path / "policy.pt", "cpu")
    with pytest.raises(ValueError, match="stacks must be"):
        policy.act(np.zeros((1, 9, 16, 16), np.uint8))
    broken = tmp_path / "broken.pt"
    broken.write_bytes((tmp_path / "policy.pt").read_bytes()[:1000])
    with pytest.raises(ValueError, match="broken.pt"):
        load_policy(broken)
