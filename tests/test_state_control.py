"""experiments.state_control: the agent's own update trains from a real dm_control state."""

from __future__ import annotations

import math

from experiments import state_control
from vibr_learner.agent import sac
from vibr_learner.agent.config import AgentConfig


def test_the_state_agent_uses_the_state_encoder_and_leaves_the_agent_module_as_it_was():
    agent = state_control.state_agent(5, 1, AgentConfig(hidden_dim=16, feature_dim=8))
    assert isinstance(agent.encoder, state_control.StateEncoder) and agent.encoder.repr_dim == 5
    assert sac.Encoder is not state_control.StateEncoder


def test_a_short_run_updates_and_evaluates_on_the_real_task():
    config = AgentConfig(hidden_dim=32, feature_dim=8, lr=1e-3)
    curve = state_control.train_from_state("cartpole_swingup", frames=800, initial_steps=50, batch_size=16,
                                           eval_every_frames=400, eval_episodes=1, config=config)
    assert [row["frames"] for row in curve] == [400, 800]
    assert all(0.0 <= row["return"] <= 1000.0 for row in curve)
    assert math.isfinite(curve[-1]["q_mean"]) and curve[-1]["q_mean"] != 0.0  # the critic was trained


def test_the_cpu_preset_settings_are_the_agents_but_the_filters():
    settings = state_control.cpu_agent_settings()
    assert "num_filters" not in settings and settings["lr"] == 1e-3
    AgentConfig(**settings)  # all are AgentConfig fields
