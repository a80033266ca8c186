"""Health of a checkpointed critic on its replay: what docs/results.md quotes for round 3's collapse.

For one or more checkpoints, on a batch from a replay snapshot: the scale of the conv features,
the share of ReLU units of Q head 1 that are dead (never positive on the batch), how much
min-Q varies over the action range, and the K x K view-pair residuals L(k, l) with the weight
VIBR's loss gives each (its gradient: negative where the variance term pushes that pair's error
up rather than down); then, over every transition of the replay, the TD errors
|Q(o^k, a) - y^l| of all view pairs (k, l), to tell a bad transition from a critic gone wrong.

    source ros_ws/env.bash
    python -m experiments.critic_health RUN/checkpoints/replay_000008000.npz RUN/checkpoints/step_*.pt
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch

from vibr_learner.agent.objectives import pairwise_residuals, vibr_loss
from vibr_learner.agent.sac import VIBRSAC
from vibr_learner.training.checkpoint import load_checkpoint
from vibr_learner.training.replay import MultiViewReplay


@torch.no_grad()
def network_health(agent: VIBRSAC, batch: dict[str, torch.Tensor]) -> dict[str, float]:
    critic = agent.critic
    num_views = batch["obs"].shape[1]
    conv = agent.encode(batch["obs"].flatten(0, 1)).float()
    features = agent.features(critic.trunk, conv)
    x = torch.cat([features, batch["action"].repeat_interleave(num_views, 0)], dim=-1)
    hidden1 = torch.relu(critic.q1[0](x))
    hidden2 = torch.relu(critic.q1[2](hidden1))
    actions = torch.linspace(-1.0, 1.0, 11)[:, None, None].expand(11, len(features), agent.action_dim)
    q = torch.stack([critic.heads(features, a).min(dim=0).values for a in actions])  # [11, N]
    return {"conv_mean": conv.mean().item(), "conv_max": conv.max().item(),
            "q1_dead_layer1": ((hidden1 > 0).sum(0) == 0).float().mean().item(),
            "q1_dead_layer2": ((hidden2 > 0).sum(0) == 0).float().mean().item(),
            "q_range_over_actions": (q.max(0).values - q.min(0).values).mean().item()}


@torch.no_grad()
def q_and_target(agent: VIBRSAC, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
    """Both heads' Q(o^k, a) [2, N, K] and the soft targets y^l [N, K] of a batch, unaugmented."""
    n, k = batch["obs"].shape[:2]
    target = agent.soft_target(batch["next_obs"].flatten(0, 1), batch["reward"], batch["discount"],
                               agent.log_alpha.exp())
    q = agent.q_values(agent.critic, agent.encode(batch["obs"].flatten(0, 1)), batch["action"].repeat_interleave(k, 0))
    return q.view(2, n, k), target


def pair_weights(agent: VIBRSAC, batch: dict[str, torch.Tensor]) -> tuple[np.ndarray, np.ndarray]:
    """L(k, l) of Q head 1 on the batch (no augmentation), [K, K], and dloss/dL(k, l) of the
    VIBR loss at the agent's beta: 1/K^2 for plain ERM, below 0 where the variance term wins."""
    q, target = q_and_target(agent, batch)
    residuals = pairwise_residuals(q[0].t(), target.t()).requires_grad_(True)  # [K, K]
    vibr_loss(residuals, agent.config.beta).backward()
    return residuals.detach().numpy(), residuals.grad.numpy()


@torch.no_grad()
def td_errors(agent: VIBRSAC, replay: MultiViewReplay, chunk: int = 256) -> np.ndarray:
    """|Q_h(o^k, a) - y^l| of every transition of the replay, [N, 2, K, K] (no augmentation)."""
    index = replay.transitions()
    out = []
    for part in np.array_split(index, max(1, len(index) // chunk)):
        q, target = q_and_target(agent, replay.batch(part))
        q = q.permute(1, 0, 2)  # [N, 2, K]
        out.append((q[:, :, :, None] - target[:, None, None, :]).abs().numpy())
    return np.concatenate(out)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("replay", help="a replay snapshot (replay_*.npz of a run's checkpoints)")
    parser.add_argument("checkpoints", nargs="+", help="checkpoints (step_*.pt) to inspect")
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    replay = MultiViewReplay.load(args.replay)
    for path in args.checkpoints:
        agent = VIBRSAC.from_state_dict(load_checkpoint(path)["agent"], device="cpu")
        replay.rng = np.random.default_rng(0)
        batch = replay.sample(256)
        health = network_health(agent, batch)
        residuals, weights = pair_weights(agent, batch)
        views = range(len(residuals))
        health.update({f"L{k}{j}": float(residuals[k, j]) for k in views for j in views})
        health.update(vibr_weight_min=float(weights.min()), vibr_weight_max=float(weights.max()))
        worst = td_errors(agent, replay).reshape(-1, 2 * agent.num_views ** 2).max(axis=1)
        health.update(td_p99=float(np.percentile(worst, 99)), td_max=float(worst.max()), transitions=len(worst))
        print(json.dumps({"checkpoint": path, **{k: round(v, 4) for k, v in health.items()}}), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
