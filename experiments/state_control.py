"""The agent's SAC update on a task's state instead of its pixels: is it the RL core or the
perception that holds a pixel run on a plateau?

The pilot's pixel runs of cartpole_swingup sit near C0 200-250 (the pole spinning:
`experiments.cartpole_behaviour`). This trains the same VIBRSAC update (`update_views`: its critic, actor,
temperature and target phases, networks, initialisation and hyperparameters) from the
physics state (dm_control's observation vector) through an encoder that only scales each
state entry, at the task's action repeat, with the pixel runs' budget: uniform random actions
for the first steps, then ``updates_per_step`` updates per agent step from a replay of every
transition. If the state run balances the pole within the pixel runs' frames, the core and its
settings are not what holds them back.

    source ros_ws/env.bash
    python -m experiments.state_control [--frames 30000] [--seed 0]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch
from torch import nn

from vibr_learner.agent import sac
from vibr_learner.agent.config import AgentConfig
from vibr_learner.training.presets import CPU_SCALE, PRESETS


class StateEncoder(nn.Module):
    """The conv stack's stand-in: state entries [N, S, 1, 1] -> [N, S], each times a learnt
    scale (so that the critic's loss has a parameter before the trunk, as with pixels)."""

    def __init__(self, obs_shape: tuple[int, int, int], num_filters: int = 0) -> None:
        super().__init__()
        self.repr_dim = obs_shape[0]
        self.scale = nn.Parameter(torch.ones(obs_shape[0]))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return obs.flatten(1) * self.scale


def state_agent(state_dim: int, action_dim: int, config: AgentConfig) -> sac.VIBRSAC:
    """A one-view VIBRSAC whose conv stack is a `StateEncoder`."""
    original = sac.Encoder
    sac.Encoder = StateEncoder  # the agent builds its encoder by this name
    try:
        return sac.VIBRSAC((state_dim, 1, 1), action_dim, 1, config, "cpu")
    finally:
        sac.Encoder = original


def flat_state(time_step) -> np.ndarray:
    return np.concatenate([np.ravel(v) for v in time_step.observation.values()]).astype(np.float32)


def train_from_state(task: str = "cartpole_swingup", frames: int = 30_000, seed: int = 0, initial_steps: int = 1000,
                     updates_per_step: int = 2, batch_size: int = 64, eval_every_frames: int = 10_000,
                     eval_episodes: int = 5, config: AgentConfig | None = None) -> list[dict[str, float]]:
    """Trains from the state and returns the learning curve: one row per evaluation (frames,
    mean deterministic return over ``eval_episodes``, the critic's mean Q, the temperature)."""
    from vibr_sim.tasks import load_task

    loaded, evaluation = load_task(task), load_task(task)
    env, eval_env, repeat = loaded.environment, evaluation.environment, loaded.settings.action_repeat
    env.task.random.seed(seed)
    eval_env.task.random.seed(seed + 10_000)
    action_dim = int(env.action_spec().shape[0])
    state_dim = int(flat_state(env.reset()).shape[0])
    agent = state_agent(state_dim, action_dim, config or AgentConfig(seed=seed))
    rng = np.random.default_rng(seed)
    steps = frames // repeat
    obs = np.zeros((steps, state_dim), np.float32)
    next_obs, actions = np.zeros_like(obs), np.zeros((steps, action_dim), np.float32)
    rewards = np.zeros(steps, np.float32)

    def encode(states: np.ndarray) -> torch.Tensor:
        return agent.encode(torch.as_tensor(states).view(-1, state_dim, 1, 1))

    def step(environment, action: np.ndarray):
        total = 0.0
        for _ in range(repeat):
            time_step = environment.step(action)
            total += time_step.reward or 0.0
            if time_step.last():
                break
        return time_step, total

    def evaluate() -> float:
        returns = []
        for _ in range(eval_episodes):
            time_step, total = eval_env.reset(), 0.0
            while not time_step.last():
                with torch.no_grad():
                    mu, _ = agent.actor.distribution(agent.features(agent.actor.trunk, encode(flat_state(time_step))))
                time_step, reward = step(eval_env, np.tanh(mu.numpy()[0]))
                total += reward
            returns.append(total)
        return float(np.mean(returns))

    curve, metrics, start = [], {}, time.perf_counter()
    state = flat_state(env.reset())
    for i in range(steps):
        if i < initial_steps:
            action = rng.uniform(-1.0, 1.0, action_dim).astype(np.float32)
        else:
            with torch.no_grad():
                action = agent.sample(encode(state))[0].numpy()[0]
        time_step, reward = step(env, action)
        obs[i], actions[i], rewards[i] = state, action, reward
        next_obs[i] = state = flat_state(time_step)
        if time_step.last():
            state = flat_state(env.reset())
        if i + 1 >= initial_steps:
            for _ in range(updates_per_step):
                index = rng.integers(0, i + 1, batch_size)
                views = sac.Views(obs=torch.as_tensor(obs[index]).view(-1, state_dim, 1, 1),
                                  next_obs=torch.as_tensor(next_obs[index]).view(-1, state_dim, 1, 1),
                                  action=torch.as_tensor(actions[index]), reward=torch.as_tensor(rewards[index]),
                                  discount=torch.ones(batch_size), batch_size=batch_size, num_views=1,
                                  alpha=agent.log_alpha.detach().exp(), batch={})
                metrics = agent.update_views(views)
        done_frames = (i + 1) * repeat
        if done_frames % eval_every_frames < repeat:
            row = {"frames": done_frames, "return": evaluate(), "q_mean": metrics.get("q_mean", 0.0),
                   "alpha": float(agent.log_alpha.detach().exp()), "wall_s": time.perf_counter() - start}
            curve.append(row)
            print(f"frames {row['frames']:7d}  return {row['return']:6.1f}  Q {row['q_mean']:6.1f}  "
                  f"alpha {row['alpha']:.3f}  {row['wall_s']:5.0f} s", flush=True)
    return curve


def cpu_agent_settings() -> dict[str, object]:
    """The cpu preset's agent settings (`vibr_learner.training.presets.CPU_SCALE`) but the conv filters."""
    return {key.removeprefix("agent."): value for key, value in CPU_SCALE.items()
            if key.startswith("agent.") and key != "agent.num_filters"}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="cartpole_swingup")
    parser.add_argument("--frames", type=int, default=30_000, help="environment frames (agent steps x action repeat)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    config = AgentConfig(seed=args.seed, **cpu_agent_settings())
    preset = PRESETS["cpu"]
    curve = train_from_state(args.task, args.frames, args.seed, initial_steps=preset["initial_steps"],
                             updates_per_step=int(preset["updates_per_step"]), batch_size=preset["batch_size"],
                             config=config)
    print(json.dumps({"task": args.task, "seed": args.seed, "frames": args.frames, "agent": config.to_dict(),
                      "curve": curve}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
