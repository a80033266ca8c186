"""Do two checkouts train the same agent on the same pictures? Fixed inputs through the agent's
update and through the simulator's World, saved by each checkout, then compared.

``probe`` builds VIBRSAC (K = 1, 64 px, 32 filters, heads of 1024, Adam 1e-3, τ 0.01, clip 100,
fp32, seed 0), runs five updates on seeded random batches of 64 and saves its initial and
updated parameters and its losses; then it steps cartpole_swingup's World (C0, 64 px, standard
rendering, episode seed 123) through 30 seeded random actions and saves the images, rewards and
joint positions. Run it once with each checkout's environment, then ``compare`` the two files.
It imports only the installed packages, and only names both checkouts have (hence its own
batches, not ``benchmarks/update_speed.py``'s), so an older checkout runs this file from here:

    git worktree add ../old 7cc22fa && ../old/ros_ws/setup
    (cd ../old && source ros_ws/env.bash && python "$OLDPWD/experiments/code_equivalence.py" probe /tmp/old.npz)
    (source ros_ws/env.bash && python -m experiments.code_equivalence probe /tmp/new.npz)
    python -m experiments.code_equivalence compare /tmp/old.npz /tmp/new.npz
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np

SETTINGS = dict(algo="vibr", beta=1.0, gamma=0.99, tau=0.01, target_encoder=False, init_temperature=0.1,
                hidden_dim=1024, feature_dim=50, num_filters=32, aug_pad=4, critic_grad_clip=100.0,
                precision="fp32", channels_last=True, seed=0)
METRICS = ("actor_loss", "alpha_loss", "critic_grad_norm", "critic_loss", "entropy", "q_mean", "target_mean")


def probe(out: str) -> None:
    import torch

    from vibr_learner.agent.config import AgentConfig
    from vibr_learner.agent.sac import VIBRSAC
    from vibr_sim.world import World

    torch.set_num_threads(1)
    names = {f.name for f in dataclasses.fields(AgentConfig)}
    # Older configs had one learning rate per optimizer.
    rates = {"lr": 1e-3} if "lr" in names else {"actor_lr": 1e-3, "critic_lr": 1e-3, "alpha_lr": 1e-3}
    config = AgentConfig(**{k: v for k, v in {**SETTINGS, **rates}.items() if k in names})
    agent = VIBRSAC(obs_shape=(9, 64, 64), action_dim=1, num_views=1, config=config, device="cpu")

    def parameters() -> np.ndarray:
        modules = (agent.encoder, agent.critic, agent.actor)
        return np.concatenate([p.detach().flatten().numpy() for m in modules for p in m.parameters()])

    result = {"init": parameters()}
    rng = np.random.default_rng(0)
    losses = []
    for _ in range(5):
        batch = {"obs": torch.from_numpy(rng.integers(0, 256, (64, 1, 9, 64, 64), dtype=np.uint8)),
                 "next_obs": torch.from_numpy(rng.integers(0, 256, (64, 1, 9, 64, 64), dtype=np.uint8)),
                 "action": torch.from_numpy(rng.uniform(-1, 1, (64, 1)).astype(np.float32)),
                 "reward": torch.from_numpy(rng.uniform(0, 8, 64).astype(np.float32)),
                 "discount": torch.ones(64)}
        metrics = agent.update(batch)
        losses.append([metrics[k] for k in METRICS])
    result["metrics"], result["after"] = np.array(losses), parameters()

    world = World("cartpole_swingup", ["C0"], image_size=64, quality="standard", seed=0)
    step = world.reset(seed=123)
    images, rewards, joints = [step.images[0]], [], [step.joint_positions]
    actions = np.random.default_rng(1)
    for _ in range(30):
        step = world.step(actions.uniform(-1, 1, 1))
        images.append(step.images[0])
        rewards.append(step.reward)
        joints.append(step.joint_positions)
    world.close()
    np.savez(out, images=np.stack(images), rewards=np.array(rewards), joints=np.stack(joints), **result)
    print(f"saved {out}")


def compare(first: str, second: str) -> None:
    a, b = np.load(first), np.load(second)
    for key in a.files:
        x, y = a[key].astype(np.float64), b[key].astype(np.float64)
        if x.shape != y.shape:
            print(f"{key}: shapes differ, {x.shape} against {y.shape}")
            continue
        diff = np.abs(x - y)
        line = f"{key} {x.shape}: max |difference| {diff.max():.6g}"
        if key == "images":
            changed = (diff.reshape(len(diff), -1, 3).max(axis=2) > 0).mean(axis=1)
            line += f", mean {diff.mean():.4g}; share of pixels that differ per frame: max {changed.max():.4f}"
        print(line)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    commands = parser.add_subparsers(dest="command", required=True)
    commands.add_parser("probe").add_argument("out")
    pair = commands.add_parser("compare")
    pair.add_argument("first")
    pair.add_argument("second")
    args = parser.parse_args()
    probe(args.out) if args.command == "probe" else compare(args.first, args.second)


if __name__ == "__main__":
    main()
