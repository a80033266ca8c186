"""What a cartpole_swingup policy does with the pole: balance it, or spin it round and round.

A return near 200-250 (of 1000) is what a policy earns by swinging the pole over the top again
and again: it passes through upright every turn but never slows down there. The pilot's runs sit
on that plateau (docs/results.md, "A CPU scale for cartpole_swingup"; docs/results/cpu_pilot/notes.md);
this tells the two apart from the pole's angle along evaluation episodes (eval split, the
policy's own camera, as `evaluate`): the share of steps upright (cos of the pole angle > 0.9),
full turns of the pole, and the longest upright stretch, per episode.

    source ros_ws/env.bash
    MUJOCO_GL=egl python -m experiments.cartpole_behaviour RUN_DIR_OR_POLICY [--domain C0] [--episodes 3]
"""

from __future__ import annotations

import argparse
import json
from typing import Any

import numpy as np

UPRIGHT_COS = 0.9  # within about 26 degrees of upright


def pole_statistics(hinge: np.ndarray) -> dict[str, float]:
    """Pole angles (rad, one per agent step, unwrapped: dm_control's hinge is not wrapped) ->
    share of steps upright, full turns from first to last step, longest upright stretch (steps)
    and mean cos of the angle."""
    hinge = np.asarray(hinge, dtype=np.float64)
    if hinge.ndim != 1 or hinge.size == 0:
        raise ValueError(f"hinge must be a non-empty 1-D array of angles, got shape {hinge.shape}")
    upright = np.cos(hinge) > UPRIGHT_COS
    longest, run = 0, 0
    for up in upright:
        run = run + 1 if up else 0
        longest = max(longest, run)
    return {"upright_share": float(upright.mean()), "turns": float(abs(hinge[-1] - hinge[0]) / (2 * np.pi)),
            "longest_upright": float(longest), "mean_cos": float(np.cos(hinge).mean())}


def behaviour(source: str, domain: str = "C0", episodes: int = 3, seed: int = 0,
              quality: str = "standard") -> list[dict[str, Any]]:
    """Return and pole statistics of ``episodes`` episodes of the policy of ``source`` (a run
    directory or an exported policy) on ``domain``; episode i has seed ``seed + i``, as in
    `evaluate`."""
    from vibr_learner.evaluation.cli import policy_camera, policy_path
    from vibr_learner.training.export import load_policy
    from vibr_learner.training.rollout import run_episode
    from vibr_sim.observers import ObserverSpec
    from vibr_sim.world import World

    policy = load_policy(policy_path(source), "cpu")
    task = str(policy.metadata["task"])
    if not task.startswith("cartpole"):
        raise ValueError(f"{source}: a policy for {task!r}; this measures cartpole's pole")
    observer = ObserverSpec(domain=domain, split="eval", camera=policy_camera(policy.metadata), seed=seed)
    rows = []
    with World(task, [observer], image_size=policy.image_size, quality=quality, seed=seed) as world:
        hinge_index = world.joint_names.index("hinge_1")
        for i in range(episodes):
            angles: list[float] = []

            def record(step: Any, action: Any, angles: list[float] = angles) -> None:
                angles.append(float(step.joint_positions[hinge_index]))

            episode = run_episode(world, policy.act, policy.frame_stack, views=[0],
                                  reset_kwargs={"seed": seed + i}, on_step=record)
            rows.append({"episode": i, "return": episode.return_, **pole_statistics(np.array(angles))})
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("source", help="a run directory (its policy.pt) or an exported policy file")
    parser.add_argument("--domain", default="C0", help="distraction domain of the eval split (default C0)")
    parser.add_argument("--episodes", type=int, default=3, help="episodes (seeds seed .. seed+episodes-1)")
    parser.add_argument("--seed", type=int, default=0, help="first episode's seed (as evaluate's)")
    parser.add_argument("--quality", default="standard", choices=("fast", "standard"), help="rendering quality")
    args = parser.parse_args(argv)
    rows = behaviour(args.source, args.domain, args.episodes, args.seed, args.quality)
    print("| episode | return | upright share | turns | longest upright (steps) |")
    print("|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['episode']} | {r['return']:.1f} | {r['upright_share']:.2f} | {r['turns']:.1f} | "
              f"{r['longest_upright']:.0f} |")
    print(json.dumps({"source": args.source, "domain": args.domain, "quality": args.quality, "episodes": rows}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
