"""The mechanism behind a generalization gap: how differently a trained agent judges one state
seen through observers of different domains.

A view-invariant critic gives the same Q to a state whatever the observer; VIBR's cross-view
residuals ask for that, DrQ's per-view residuals do not. So along the agent's own trajectories
(acting from the C0 view), every step renders the same state for one eval-split observer of each
domain, and compares each domain's view with the C0 view: the relative Q disagreement
``|Q(o^Ci, a) - Q(o^C0, a)| / mean |Q(o^C0, a)|`` at the C0 policy's action a, and the action
disagreement ``||pi(o^Ci) - pi(o^C0)||`` of the deterministic policies (plain Python, no ROS).
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from vibr_learner.agent import VIBRSAC
from vibr_learner.training.checkpoint import load_checkpoint
from vibr_learner.observations.frames import FrameStack
from vibr_learner.training.run_dir import RunDir

REFERENCE = "C0"


def agent_from_run(run_dir: str | Path) -> VIBRSAC:
    """The agent of a run directory's last checkpoint, on the CPU."""
    run = RunDir(run_dir)
    steps = run.checkpoint_steps()
    if not steps:
        raise ValueError(f"{run_dir} has no checkpoint to read the critic from")
    state = load_checkpoint(run.checkpoint_path(steps[-1]))
    return VIBRSAC.from_state_dict(state["agent"], device="cpu")


def view_disagreement(agent: VIBRSAC, task: str, domains: Sequence[str], episodes: int, seed: int,
                      quality: str, frame_stack: int, image_size: int = 84, camera: int | str = 0
                      ) -> dict[str, dict[str, float]]:
    """``{domain: {"q": relative Q disagreement, "action": action disagreement}}`` for every
    domain but C0, over ``episodes`` episodes (seeds ``seed + i``) of the agent acting from C0."""
    from vibr_sim.observers import ObserverSpec
    from vibr_sim.world import World

    if REFERENCE not in domains:
        raise ValueError(f"view disagreement compares with {REFERENCE}; got domains {list(domains)}")
    order = [REFERENCE] + [d for d in domains if d != REFERENCE]
    observers = [ObserverSpec(domain=d, split="eval", camera=camera, seed=seed + k) for k, d in enumerate(order)]
    q_rows: list[np.ndarray] = []
    action_rows: list[np.ndarray] = []
    stack = FrameStack(frame_stack)
    with World(task, observers, image_size=image_size, quality=quality, seed=seed) as world, torch.no_grad():
        for episode in range(episodes):
            step = world.reset(seed=seed + episode)
            stacks = stack.reset(np.stack(step.images))
            while True:
                actions, q = agent.inspect_views(stacks)
                q_rows.append(q)
                action_rows.append(actions)
                step = world.step(actions[0])
                if step.last:
                    break
                stacks = stack.push(np.stack(step.images))
    q_all, actions_all = np.stack(q_rows), np.stack(action_rows)  # [T, V], [T, V, A]
    scale = max(float(np.abs(q_all[:, 0]).mean()), 1e-8)
    return {d: {"q": float(np.abs(q_all[:, k] - q_all[:, 0]).mean() / scale),
                "action": float(np.linalg.norm(actions_all[:, k] - actions_all[:, 0], axis=-1).mean())}
            for k, d in enumerate(order) if k}


def plot_view_disagreement(per_algo: dict[str, list[dict[str, dict[str, float]]]], path: str | Path,
                           title: str = "") -> Path:
    """Two panels (Q, action): per domain, one bar per algo at the mean over its runs, whiskers
    from the lowest to the highest run."""
    from vibr_learner.evaluation.scores import pyplot, save_figure

    plt = pyplot()
    domains = list(next(iter(per_algo.values()))[0])
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8), layout="constrained")
    width = 0.8 / max(len(per_algo), 1)
    for ax, metric, label, name in zip(axes, ("q", "action"), ("relative |Q(Ci) - Q(C0)|", "||pi(Ci) - pi(C0)||"),
                                       ("critic", "policy")):
        for j, (algo, runs) in enumerate(per_algo.items()):
            values = np.array([[run[d][metric] for d in domains] for run in runs])  # [runs, domains]
            x = np.arange(len(domains)) + (j - (len(per_algo) - 1) / 2) * width
            mean = values.mean(axis=0)
            ax.bar(x, mean, width, label=f"{algo} ({len(runs)} runs)")
            # clipped at 0: the mean of equal runs can round a hair past their min or max
            spread = [np.maximum(mean - values.min(axis=0), 0.0), np.maximum(values.max(axis=0) - mean, 0.0)]
            ax.errorbar(x, mean, yerr=spread, fmt="none",
                        ecolor="black", capsize=2, linewidth=0.8)
        ax.set_xticks(np.arange(len(domains)), domains)
        ax.set_ylabel(label)
        ax.set_title(f"{name}: change from the C0 view", fontsize=10)
    axes[0].legend(fontsize=8)
    if title:
        fig.suptitle(title)
    return save_figure(fig, path)
