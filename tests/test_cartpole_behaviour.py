"""experiments.cartpole_behaviour: the pole statistics tell balancing from spinning, and a real
exported policy's episodes on real MuJoCo renders give them."""

from __future__ import annotations

import json

import numpy as np
import pytest

from experiments import cartpole_behaviour
from vibr_learner.agent import VIBRSAC, AgentConfig
from vibr_learner.training.export import export_policy


def test_a_balanced_pole_is_upright_and_does_not_turn():
    stats = cartpole_behaviour.pole_statistics(np.full(125, 0.05))
    assert stats == {"upright_share": 1.0, "turns": 0.0, "longest_upright": 125.0,
                     "mean_cos": pytest.approx(np.cos(0.05))}


def test_a_spinning_pole_turns_and_is_upright_only_briefly():
    hinge = np.linspace(np.pi, np.pi + 4 * 2 * np.pi, 125)  # four turns from hanging down
    stats = cartpole_behaviour.pole_statistics(hinge)
    assert stats["turns"] == pytest.approx(4.0)
    assert 0.1 < stats["upright_share"] < 0.2  # cos > 0.9 on about 14% of a turn
    assert stats["longest_upright"] < 5
    with pytest.raises(ValueError, match="non-empty 1-D"):
        cartpole_behaviour.pole_statistics(np.array([]))


def test_main_rolls_out_an_exported_policy(tmp_path, capsys):
    agent = VIBRSAC((9, 32, 32), 1, 1, AgentConfig(hidden_dim=32, feature_dim=8, num_filters=8), "cpu")
    export_policy(agent, tmp_path / "policy.pt", {"task": "cartpole_swingup", "action_low": [-1.0],
                                                  "action_high": [1.0], "observer": "C0", "step": 0})
    cartpole_behaviour.main([str(tmp_path / "policy.pt"), "--episodes", "1", "--quality", "fast"])
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[0].startswith("| episode | return |")
    data = json.loads(lines[-1])
    (episode,) = data["episodes"]
    assert 0.0 <= episode["return"] <= 1000.0 and 0.0 <= episode["upright_share"] <= 1.0
    assert episode["turns"] >= 0.0


def test_a_policy_of_another_task_is_refused(tmp_path):
    agent = VIBRSAC((9, 32, 32), 1, 1, AgentConfig(hidden_dim=32, feature_dim=8, num_filters=8), "cpu")
    export_policy(agent, tmp_path / "policy.pt", {"task": "walker_walk", "action_low": [-1.0],
                                                  "action_high": [1.0], "observer": "C0", "step": 0})
    with pytest.raises(ValueError, match="cartpole's pole"):
        cartpole_behaviour.behaviour(str(tmp_path / "policy.pt"))
