"""One camera against a rig of three, and a rig that loses a camera, in the simulator.

What VIBR trains for is what lets a policy node go on when one camera of a rig fails: the
same policy on any view of the task. For an exported policy and each domain (default C2-C4,
eval split) this runs episodes in a world of three observers of that domain, each with its own
distractions (observer seeds ``seed``, ``seed+1``, ``seed+2``), through the policy node's own
core (``serving.server.PolicyServer``: per-camera frame stacks, the ensemble), as

- ``one camera``: view 0 alone, as a single-camera deployment;
- ``three cameras``: the ensemble of all three;
- ``three, one lost``: the ensemble, with camera 1 gone for the second half of each episode
  (as the node goes on when a camera fails: the others' stacks go on, the ensemble shrinks).

Episode i has seed ``seed + i`` in every mode, so the modes meet the same episodes. Prints a
table of mean returns with 95% bootstrap intervals, one of the paired differences between modes,
and one JSON line; ``--out`` writes them (``--report --out DIR`` rebuilds the tables from its JSON).

    source ros_ws/env.bash
    MUJOCO_GL=egl python -m experiments.camera_dropout runs/<run>/policy.pt --episodes 10 \
        --out docs/results/camera_dropout/<task>
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from tqdm import tqdm

from experiments.results_doc import REPO

HALF_EPISODE_CONTROL_STEPS = 500  # a DCS episode is 1000 control steps (dm_control's time limit)
MODES = {"one camera": ((0,), (0,)), "three cameras": ((0, 1, 2), (0, 1, 2)),
         "three, one lost": ((0, 1, 2), (0, 2))}  # the views in the first and in the second half


def run_mode(world, server, first: tuple[int, ...], second: tuple[int, ...], seed: int) -> float:
    """One episode's return with the views ``first`` for its first half, ``second`` after."""
    from vibr_learner.serving.server import Observation

    period = float(world.control_period_s)
    half = HALF_EPISODE_CONTROL_STEPS // int(world.action_repeat)
    step = world.reset(seed=seed)
    server.restart()
    total, t = 0.0, 0
    while not step.last:
        views = first if t < half else second
        frames = np.stack([step.images[v] for v in views])
        decision = server.act(Observation(stamp_ns=round(t * period * 1e9), frames=frames, views=views), t * period)
        step = world.step(decision.action)
        total += float(step.reward)
        t += 1
    return total


def bootstrap(values: list[float], reps: int = 2000, seed: int = 0) -> tuple[float, float, float]:
    rng = np.random.default_rng(seed)
    data = np.asarray(values)
    means = rng.choice(data, size=(reps, data.size)).mean(axis=1)
    return float(data.mean()), float(np.percentile(means, 2.5)), float(np.percentile(means, 97.5))


def main(argv: list[str] | None = None) -> int:
    from vibr_learner.serving.server import PolicyServer
    from vibr_learner.training.export import load_policy
    from vibr_sim.observers import ObserverSpec
    from vibr_sim.world import World

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("policy", type=Path, nargs="?", help="an exported policy.pt (or its run directory)")
    parser.add_argument("--domains", nargs="+", default=["C2", "C3", "C4"])
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--quality", default="standard", choices=("fast", "standard"))
    parser.add_argument("--out", type=Path, default=None, help="folder for camera_dropout.json and .md")
    parser.add_argument("--report", action="store_true",
                        help="only rebuild the tables of --out's camera_dropout.json (no episodes)")
    args = parser.parse_args(argv)
    if args.report:
        if args.out is None:
            parser.error("--report needs --out, the folder of camera_dropout.json")
        write(json.loads((args.out / "camera_dropout.json").read_text()), args.out)
        return 0
    path = args.policy / "policy.pt" if args.policy.is_dir() else args.policy
    policy = load_policy(path, device="cpu")
    task = str(policy.metadata["task"])
    returns: dict[str, dict[str, list[float]]] = {d: {m: [] for m in MODES} for d in args.domains}
    with tqdm(total=len(args.domains) * len(MODES) * args.episodes, unit="episode") as bar:
        for domain in args.domains:
            observers = [ObserverSpec(domain=domain, split="eval", camera=0, seed=args.seed + k) for k in range(3)]
            with World(task, observers, image_size=policy.image_size, quality=args.quality, seed=args.seed) as world:
                for mode, (first, second) in MODES.items():
                    server = PolicyServer(policy, gap_timeout_s=1e9)  # simulated time: no gaps
                    for i in range(args.episodes):
                        returns[domain][mode].append(run_mode(world, server, first, second, args.seed + i))
                        bar.update(1)
    result = {"task": task, "policy": shown(path), "episodes": args.episodes, "seed": args.seed,
              "quality": args.quality, "returns": returns}
    write(result, args.out)
    return 0


PAIRS = (("three cameras", "one camera"), ("three, one lost", "three cameras"))


def tables(result: dict) -> str:
    """Each mode's mean return, and the paired differences between modes: the modes meet the same
    episodes (episode i has the same seed in each), so a difference is bootstrapped over episodes."""
    returns, domains = result["returns"], list(result["returns"])
    lines = [f"{result['task']}, {result['policy']}: mean return over {result['episodes']} episodes (95% bootstrap "
             f"interval), eval split, three observers of each domain (seeds {result['seed']}-{result['seed'] + 2}), "
             f"quality {result['quality']}", "",
             "| domain | " + " | ".join(MODES) + " |", "|---" * (len(MODES) + 1) + "|"]
    for domain in domains:
        cells = [bootstrap(returns[domain][m]) for m in MODES]
        lines.append(f"| {domain} | " + " | ".join(f"{m:.1f} [{lo:.1f}, {hi:.1f}]" for m, lo, hi in cells) + " |")
    lines += ["", "Paired differences (the same episodes; 95% bootstrap interval over them):", "",
              "| domain | " + " | ".join(f"{a} - {b}" for a, b in PAIRS) + " |", "|---" * (len(PAIRS) + 1) + "|"]
    for domain in domains:
        cells = [bootstrap(list(np.subtract(returns[domain][a], returns[domain][b]))) for a, b in PAIRS]
        lines.append(f"| {domain} | " + " | ".join(f"{m:+.1f} [{lo:+.1f}, {hi:+.1f}]" for m, lo, hi in cells) + " |")
    return "\n".join(lines)


def shown(path: Path) -> str:
    """The policy's path as the results name it: relative to the repository where it is inside."""
    try:
        return str(path.resolve().relative_to(REPO))
    except ValueError:
        return str(path)


def write(result: dict, out: Path | None) -> None:
    table = tables(result)
    print(table)
    print(json.dumps(result))
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        (out / "camera_dropout.json").write_text(json.dumps(result, indent=1))
        (out / "camera_dropout.md").write_text(table + "\n")


if __name__ == "__main__":
    raise SystemExit(main())
