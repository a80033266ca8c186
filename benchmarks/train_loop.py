"""Steps per second of the training loop over ROS against the same loop in one process.

Both runs use the same ``vibr_learner.training.loop.Trainer`` and the same settings. In-process, the
Trainer steps a ``vibr_sim.world.World`` directly. Over ROS, the installed ``train`` executable
starts its own ``sim`` node and steps it in lockstep through DDS (images, joint state and step
info out, an action back, every step), on a private ROS_DOMAIN_ID with LOCALHOST discovery.
Each figure is the Trainer's own ``steps_per_s`` (the loop: episodes, acting, updates; not the
start-up, nor the final checkpoint and export).

Regimes, each run alternately in-process and over ROS, ``--repeats`` times (the best run of
each kind counts, as the machine may be shared):

- ``train``: the README's main command (the ``cpu`` preset, the CPU scale: its updates per step,
  batch, image size and agent) over a shorter budget, a third of its steps random first; its
  figures are the JSON keys ``ros_steps_per_s`` and ``inprocess_steps_per_s``;
- ``paper``: the paper's update ratio and batch (1 update per step, batch 128; bf16 to keep it
  short), where the simulator's step runs while the learner updates (DrQ's act-update-step order);
- ``light``: 1 update per 10 steps, half the steps random: little learner work to hide the
  round trip behind;
- ``collect``: random actions only, no agent, no updates: nothing hides the cost of ROS, the worst
  case for it;
- ``sims``: ``collect`` over ROS with 1, 2 and 4 own simulators (``train --sims N``: every
  simulator runs its own episodes and all are stepped at once), 1000 steps per simulator; the
  JSON keys ``collect_steps_per_s_1sim``, ``collect_steps_per_s_2sims``, ``collect_steps_per_s_4sims``.

Prints a table and, last, one JSON line.

    ros_ws/.venv/bin/python benchmarks/train_loop.py [--regimes train paper light collect sims] [--repeats 2]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from vibr_interface.dds import free_domain_id
from vibr_learner.training.config import PRESETS, from_mapping
from vibr_learner.training.run_dir import RunDir
from vibr_learner.training.loop import Trainer  # before the World renders (docs/training.md on triton)

REPO = Path(__file__).resolve().parents[1]
TRAIN = REPO / "ros_ws" / "install" / "vibr_learner" / "lib" / "vibr_learner" / "train"


# steps, initial random steps, updates per step after them, batch, precision of each regime.
REGIMES: dict[str, dict[str, object]] = {
    "train": {"steps": 600, "initial_steps": 200, "updates_per_step": PRESETS["cpu"]["updates_per_step"],
              "batch_size": PRESETS["cpu"]["batch_size"], "agent.precision": "fp32"},
    "paper": {"steps": 100, "initial_steps": 40, "updates_per_step": PRESETS["paper"]["updates_per_step"],
              "batch_size": PRESETS["paper"]["batch_size"], "agent.precision": "bf16"},
    "light": {"steps": 500, "initial_steps": 250, "updates_per_step": 0.1, "batch_size": 32, "agent.precision": "fp32"},
    "collect": {"steps": 500, "initial_steps": 500, "updates_per_step": 0.0, "batch_size": 32,
                "agent.precision": "fp32"},
}
SIMS = (1, 2, 4)  # own simulators of the sims regime
SIM_STEPS = 1000  # its steps per simulator


def settings(args: argparse.Namespace, regime: str) -> dict:
    """The TrainConfig fields both runs of a regime share."""
    values = REGIMES[regime]
    return {"task": args.task, "observers": ["C0", "C2"], **values,
            "replay_capacity": max(int(values["steps"]), 1000), "eval_every": 0, "eval_episodes": 1,
            "eval_domains": [], "final_eval_domains": [], "checkpoint_every": 0,
            "image_size": args.image_size or PRESETS["cpu"]["image_size"],
            "seed": args.seed,
            "device": "cpu", "preset": "cpu", "time_limit_s": 0.0, "progress": False}


def run_inprocess(values: dict, out: Path) -> dict:
    from vibr_sim.world import World

    config = from_mapping(values).resolve(cuda_available=False)
    with World(config.task, config.observers, image_size=config.image_size, seed=config.seed) as world:
        return Trainer(config, [world], RunDir(out), log=lambda m: None).train()


def train_flags(values: dict) -> list[str]:
    """``train``'s flags for TrainConfig ``values``."""
    flags = []
    for key, value in values.items():
        flag = "--" + key.replace("_", "-")
        if isinstance(value, bool):
            flags.append(flag if value else "--no-" + key.replace("_", "-"))
        elif isinstance(value, list):
            flags += [flag, *map(str, value)]
        else:
            flags += [flag, str(value)]
    return flags


def run_ros(values: dict, out: Path) -> dict:
    flags = train_flags(values)
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               ROS_DOMAIN_ID=str(free_domain_id()), MUJOCO_GL="egl")
    env.pop("ROS_STATIC_PEERS", None)
    proc = subprocess.run([str(TRAIN), *flags, "--run-dir", str(out)], env=env, capture_output=True, text=True,
                          timeout=1800)
    if proc.returncode != 0:
        raise RuntimeError(f"train exited with {proc.returncode}:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}")
    return json.loads((out / "summary.json").read_text())


def sim_cpu_ms(run: Path) -> float:
    """The own simulators' process CPU time per step of theirs, from the stats line each logs at shutdown."""
    values = [float(m.group(1)) for log in sorted(run.glob("sim*.log"))
              for m in re.finditer(r"CPU time: process ([0-9.]+) ms/step", log.read_text())]
    return sum(values) / max(len(values), 1)


def run_sims(args: argparse.Namespace, tmp: Path) -> dict[int, dict]:
    """The collect regime over ROS with 1, 2 and 4 own simulators, alternately; the best run of each."""
    best: dict[int, dict] = {}
    for i in range(args.repeats):
        for sims in SIMS:
            values = {**settings(args, "collect"), "steps": SIM_STEPS * sims, "initial_steps": SIM_STEPS * sims,
                      "sims": sims}
            started = time.monotonic()
            summary = run_ros(values, tmp / f"sims{sims}-{i}")
            summary["total_s"] = time.monotonic() - started
            summary["sim_cpu_ms"] = sim_cpu_ms(tmp / f"sims{sims}-{i}")
            print(f"  collect with {sims} simulator(s) run {i}: {summary['steps_per_s']:.1f} steps/s", file=sys.stderr,
                  flush=True)
            if summary["steps_per_s"] > best.get(sims, {"steps_per_s": -1})["steps_per_s"]:
                best[sims] = summary
    return best


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="cartpole_swingup")
    parser.add_argument("--image-size", type=int, default=0, help="image side (0: the cpu preset's)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--repeats", type=int, default=2, help="alternating runs of each kind; the best counts")
    parser.add_argument("--regimes", nargs="+", default=[*REGIMES, "sims"], choices=[*REGIMES, "sims"])
    args = parser.parse_args(argv)
    best: dict[tuple[str, str], dict] = {}
    by_sims: dict[int, dict] = {}
    regimes = [r for r in args.regimes if r != "sims"]
    with tempfile.TemporaryDirectory(prefix="train_loop_") as tmp:
        if "sims" in args.regimes:
            by_sims = run_sims(args, Path(tmp))
        for regime in regimes:
            values = settings(args, regime)
            for i in range(args.repeats):
                for kind, run in (("in-process", run_inprocess), ("ros", run_ros)):
                    started = time.monotonic()
                    summary = run(values, Path(tmp) / f"{regime}-{kind}-{i}")
                    summary["total_s"] = time.monotonic() - started
                    print(f"  {regime} {kind} run {i}: {summary['steps_per_s']:.1f} steps/s", file=sys.stderr,
                          flush=True)
                    if summary["steps_per_s"] > best.get((regime, kind), {"steps_per_s": -1})["steps_per_s"]:
                        best[(regime, kind)] = summary
    if regimes:
        print(f"{'regime':<9}{'loop':<12}{'steps/s':>10}{'updates/s':>11}{'steps':>7}{'updates':>9}{'loop s':>8}"
              f"{'total s':>9}{'ROS/in-process':>16}")
    result: dict[str, object] = {}
    for regime in regimes:
        local, ros = best[(regime, "in-process")], best[(regime, "ros")]
        ratio = ros["steps_per_s"] / local["steps_per_s"]
        for kind, s in (("in-process", local), ("ros", ros)):
            print(f"{regime:<9}{kind:<12}{s['steps_per_s']:>10.1f}{s['updates_per_s']:>11.2f}{s['steps']:>7}"
                  f"{s['updates']:>9}{s['loop_s']:>8.1f}{s['total_s']:>9.1f}"
                  + (f"{ratio:>16.3f}" if kind == "ros" else ""))
        prefix = "" if regime == "train" else regime + "_"
        result.update({f"{prefix}ros_steps_per_s": ros["steps_per_s"],
                       f"{prefix}inprocess_steps_per_s": local["steps_per_s"], f"{prefix}ratio": round(ratio, 4)})
    if by_sims:
        # CPU per step: the learner's over its loop, and a simulator's per step it computed; `cores`
        # is the CPU the run got (of this machine's 2), at its steps/s.
        print(f"{'simulators':<12}{'steps/s':>10}{'steps':>7}{'loop s':>8}{'total s':>9}{'x 1 simulator':>15}"
              f"{'learner ms':>12}{'sim ms':>8}{'cores':>7}")
        for sims, s in by_sims.items():
            speedup = s["steps_per_s"] / by_sims[1]["steps_per_s"]
            learner_ms = 1e3 * s["loop_cpu_s"] / s["steps"]
            cores = (learner_ms + s["sim_cpu_ms"]) * s["steps_per_s"] / 1e3
            print(f"{sims:<12}{s['steps_per_s']:>10.1f}{s['steps']:>7}{s['loop_s']:>8.1f}{s['total_s']:>9.1f}"
                  f"{speedup:>15.2f}{learner_ms:>12.2f}{s['sim_cpu_ms']:>8.2f}{cores:>7.2f}")
            key = f"{sims}sim" + ("s" if sims > 1 else "")
            result[f"collect_steps_per_s_{key}"] = s["steps_per_s"]
            result[f"collect_cpu_ms_per_step_{key}"] = {"learner": round(learner_ms, 3),
                                                        "simulator": round(s["sim_cpu_ms"], 3)}
        result["collect_sims_speedup"] = {str(n): round(s["steps_per_s"] / by_sims[1]["steps_per_s"], 3)
                                          for n, s in by_sims.items()}
        print("the bar: 2 simulators >= 1.5 x the steps/s of 1")
        result["load_average"] = list(os.getloadavg())
    print(f"the bar: ROS / in-process >= 0.95 (train); machine: {os.cpu_count()} CPUs, load average "
          f"{os.getloadavg()[0]:.1f}, shared, so figures are noisy")
    result["settings"] = {regime: {k: v for k, v in settings(args, regime).items() if k in (
        "steps", "initial_steps", "updates_per_step", "batch_size", "precision")} for regime in regimes}
    if by_sims:
        result["settings"]["sims"] = {"simulators": list(SIMS), "steps_per_simulator": SIM_STEPS,
                                      "quality": "fast", "actions": "random"}
    result["settings"].update(task=args.task, observers=["C0", "C2"],
                              image_size=args.image_size or PRESETS["cpu"]["image_size"])
    result["repeats"] = args.repeats
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
