"""experiments.critic_health on a small real agent and replay: every transition's TD errors, and
network statistics that tell a dead critic from a live one."""

from __future__ import annotations

import json

import numpy as np
import torch

from experiments import critic_health
from vibr_learner.agent import VIBRSAC, AgentConfig
from vibr_learner.training.checkpoint import save_checkpoint
from vibr_learner.training.replay import MultiViewReplay

SIDE = 24


def small_run(tmp_path):
    rng = np.random.default_rng(0)
    replay = MultiViewReplay(capacity=64, num_views=2, frame_shape=(SIDE, SIDE, 3), action_dim=1)
    for step in range(30):  # two episodes: 30 steps, two of them first steps
        first = step in (0, 15)
        replay.add(rng.integers(0, 256, (2, SIDE, SIDE, 3), dtype=np.uint8), None if first else rng.uniform(-1, 1, 1),
                   float(rng.uniform()), 1.0, first)
    replay.save(tmp_path / "replay.npz")
    agent = VIBRSAC((9, SIDE, SIDE), 1, 2, AgentConfig(hidden_dim=16, feature_dim=8, num_filters=4), "cpu")
    save_checkpoint(tmp_path / "step.pt", {"agent": agent.state_dict()})
    return agent, MultiViewReplay.load(tmp_path / "replay.npz")


def test_td_errors_cover_every_transition_and_match_a_hand_computation(tmp_path):
    agent, replay = small_run(tmp_path)
    with torch.no_grad():  # a deterministic target: no entropy bonus, (almost) no policy noise
        agent.log_alpha.fill_(-50.0)
    agent.actor.log_std_min = agent.actor.log_std_max = -30.0
    td = critic_health.td_errors(agent, replay, chunk=8)
    assert td.shape == (len(replay), 2, 2, 2) == (28, 2, 2, 2)
    # Transition 5 of the replay (absolute index 6: index 0 is the first step), by hand.
    b = replay.batch(replay.transitions()[5:6])
    with torch.no_grad():
        next_conv = agent.encoder(b["next_obs"][0].float())
        next_action = torch.tanh(agent.actor(next_conv)[0])
        soft = agent.critic_target(next_conv, next_action).min(dim=0).values  # [K]
        target = b["reward"][0] + agent.config.gamma * b["discount"][0] * soft
        q = agent.critic(agent.encoder(b["obs"][0].float()), b["action"].expand(2, 1))  # [2 heads, K]
    expected = (q[:, :, None] - target[None, None, :]).abs().numpy()
    np.testing.assert_allclose(td[5], expected, rtol=1e-4, atol=1e-4)


def test_pair_weights_are_the_vibr_gradient_and_turn_negative_for_a_low_residual(tmp_path):
    agent, replay = small_run(tmp_path)
    replay.rng = np.random.default_rng(0)
    batch = replay.sample(16)
    agent.config.beta = 0.0  # ERM: every pair weighs 1/K^2
    residuals, weights = critic_health.pair_weights(agent, batch)
    assert residuals.shape == weights.shape == (2, 2)
    np.testing.assert_allclose(weights, 0.25, rtol=1e-6)
    agent.config.beta = 1.0  # dL/dL_kl = (1 + 2 beta (L_kl - mean L)) / K^2
    residuals, weights = critic_health.pair_weights(agent, batch)
    np.testing.assert_allclose(weights, (1 + 2 * (residuals - residuals.mean())) / 4, rtol=1e-5, atol=1e-6)
    agent.config.beta = 2.0 / (residuals.mean() - residuals.min())  # beyond 1 / (2 (mean - min L)): negative
    assert critic_health.pair_weights(agent, batch)[1].min() < 0


def test_main_prints_one_json_line_per_checkpoint(tmp_path, capsys):
    small_run(tmp_path)
    critic_health.main([str(tmp_path / "replay.npz"), str(tmp_path / "step.pt"), "--threads", "1"])
    line = json.loads(capsys.readouterr().out.strip())
    assert line["transitions"] == 28
    assert {"L00", "L01", "L10", "L11", "vibr_weight_min", "vibr_weight_max"} <= set(line)
    assert 0.0 <= line["q1_dead_layer1"] <= 1.0 and 0.0 <= line["q1_dead_layer2"] <= 1.0
    assert 0.0 <= line["td_p99"] <= line["td_max"] and line["conv_max"] >= line["conv_mean"] >= 0.0
