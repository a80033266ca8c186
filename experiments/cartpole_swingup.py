"""The learning run of issue 5: ``vibr`` and ``drq`` on cartpole_swingup from pixels, K = 2
observers (C0 + C2, train split), 100k env steps (12 500 agent steps at action repeat 8), each
then evaluated on C0-C4 (eval split, single camera) with the ``evaluate`` CLI.

Training goes through the product: the installed ``train`` executable, its own ``sim`` node and
DDS (LOCALHOST, a private ROS_DOMAIN_ID). The job is resumable: run it again (after a crash, a
reboot or ``kill``) and every finished run is skipped, every started one continues from its last
checkpoint (``train --resume``). On this 2-core CPU the runs go one after the other, each on both
cores (23 000 bf16 updates at batch 128, about 2.3 hours each); on CUDA, minutes. Writes the evaluation under ``docs/results/cartpole_swingup/``, the curves as
PNGs there, and its table into ``docs/results.md``.

    source ros_ws/env.bash
    nohup python -m experiments.cartpole_swingup > runs/cartpole_swingup.log 2>&1 &   # background job
    python -m experiments.cartpole_swingup --smoke                                    # a minutes-long check
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import random
import shutil
import statistics
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from experiments.results_doc import REPO, update_section

TRAIN = REPO / "ros_ws" / "install" / "vibr_learner" / "lib" / "vibr_learner" / "train"
EVALUATE = REPO / "ros_ws" / "install" / "vibr_learner" / "lib" / "vibr_learner" / "evaluate"
ACTION_REPEAT = 8  # cartpole (paper, appendix F)
SECTION = "cartpole_swingup"


def budget(args: argparse.Namespace) -> dict[str, object]:
    """``train`` parameters of every run; the paper's hyperparameters with a 100k-frame budget."""
    steps = args.frames // ACTION_REPEAT
    return {"task": "cartpole_swingup", "observers": ["C0", "C2"], "steps": steps,
            "initial_steps": args.initial_steps, "updates_per_step": args.updates_per_step, "batch_size": args.batch_size,
            "replay_capacity": 100_000, "eval_every": args.eval_every, "eval_episodes": args.eval_episodes,
            "eval_domains": ["C0", "C2"], "checkpoint_every": args.checkpoint_every, "precision": args.precision,
            "threads": args.threads, "lr": args.lr, "n_step": args.n_step, "hidden_dim": args.hidden_dim,
            "critic_grad_clip": args.critic_grad_clip, "tau": args.tau, "beta": args.beta,
            "target_encoder": args.target_encoder, "quality": args.quality,
            "device": "auto", "preset": "paper", "progress": False}


def flags(values: dict[str, object]) -> list[str]:
    out: list[str] = []
    for key, value in values.items():
        flag = "--" + key.replace("_", "-")
        if isinstance(value, bool):
            out.append(flag if value else "--no-" + key.replace("_", "-"))
        elif isinstance(value, list):
            out += [flag, *map(str, value)]
        else:
            out += [flag, str(value)]
    return out


def finished(run_dir: Path, steps: int) -> bool:
    summary = run_dir / "summary.json"
    if not summary.exists():
        return False
    data = json.loads(summary.read_text())
    return int(data.get("steps", 0)) >= steps and not data.get("stopped", False)


def ros_env(domain_id: int) -> dict[str, str]:
    """LOCALHOST discovery and a private domain for the run (the user's own setting wins)."""
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    if not any(env.get(v) for v in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_STATIC_PEERS", "ROS_LOCALHOST_ONLY")):
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.setdefault("ROS_DOMAIN_ID", str(domain_id))
    return env


def train(run_dir: Path, values: dict[str, object], algo: str, seed: int, domain_id: int) -> None:
    """Trains one run to its budget: fresh, resumed, or skipped when already done."""
    if finished(run_dir, int(values["steps"])):
        print(f"[{algo} seed {seed}] already finished: {run_dir}", flush=True)
        return
    if (run_dir / "checkpoints").is_dir() and any((run_dir / "checkpoints").glob("step_*.pt")):
        cmd = [str(TRAIN), "--resume", str(run_dir), "--steps", str(values["steps"]), "--progress"]
        print(f"[{algo} seed {seed}] resuming {run_dir}", flush=True)
    else:
        if run_dir.exists():
            shutil.rmtree(run_dir)  # started but never checkpointed: nothing to keep
        cmd = [str(TRAIN), *flags({**values, "algo": algo, "seed": seed}), "--run-dir", str(run_dir), "--progress"]
        print(f"[{algo} seed {seed}] training into {run_dir}", flush=True)
    started = time.monotonic()
    code = subprocess.call(cmd, env=ros_env(domain_id))
    if code != 0:
        raise SystemExit(f"[{algo} seed {seed}] train exited with {code}; run this script again to resume")
    if not finished(run_dir, int(values["steps"])):  # stopped by SIGINT/SIGTERM: checkpointed, not done
        raise SystemExit(f"[{algo} seed {seed}] train was stopped before its last step; run this script again to resume")
    print(f"[{algo} seed {seed}] done in {(time.monotonic() - started) / 3600:.2f} h", flush=True)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--algos", nargs="+", default=["vibr", "drq"])
    parser.add_argument("--seeds", nargs="+", type=int, default=[0])
    parser.add_argument("--frames", type=int, default=100_000, help="env steps (frames) per run")
    parser.add_argument("--initial-steps", type=int, default=1000, help="random agent steps first")
    parser.add_argument("--batch-size", type=int, default=128,
                        help="the paper's; DrQ reproduces its paper at 512 (the seventh run: 256 at 1 update per step)")
    parser.add_argument("--updates-per-step", type=float, default=2.0,
                        help="updates per agent step: 2 at batch 128 bootstraps twice as often as 1 at 256 (the "
                             "critic's Q rises at the target EMA's pace, docs/results.md), for ~1.25x its time here")
    parser.add_argument("--hidden-dim", type=int, default=1024, help="hidden units of the heads (DrQ's; the paper's 512)")
    parser.add_argument("--critic-grad-clip", type=float, default=100.0,
                        help="max global norm of the critic's gradient (about its median at 60k frames; "
                             "without it round 3's vibr collapsed at 61k frames, docs/results.md)")
    parser.add_argument("--target-encoder", action=argparse.BooleanOptionalAction, default=False,
                        help="target critic on an EMA copy of the conv stack, as DrQ (the paper: the online stack; "
                             "no better in the fifth and sixth runs, docs/results.md)")
    parser.add_argument("--tau", type=float, default=0.01,
                        help="EMA rate of the target critic (DrQ's and DrQ-v2's; the paper's 5e-3)")
    parser.add_argument("--beta", type=float, default=0.1,
                        help="VIBR's variance weight (the paper's 1 for cartpole gives the clean view's residual a "
                             "negative weight at this reward scale; 0.1 is its ball_in_cup value; docs/results.md)")
    parser.add_argument("--quality", default="standard", choices=("fast", "standard"),
                        help="rendering of training and evaluation: standard is DMC's (multisampled, shadows; "
                             "2-5x more pixel change per small pole angle than fast, +40 ms per step here)")
    parser.add_argument("--precision", default="bf16", choices=("fp32", "bf16"),
                        help="bf16 autocast: ~4x faster updates on this CPU, losses within 1%% of fp32 (docs/agent.md)")
    parser.add_argument("--threads", type=int, default=2, help="torch threads per run")
    parser.add_argument("--jobs", type=int, default=1,
                        help="runs trained at once (1 on a 2-core CPU: each run gets both cores and the first "
                             "one's results come in half the time)")
    parser.add_argument("--lr", type=float, default=1e-3,
                        help="Adam learning rate (DrQ's and RAD's for 100k frames; the paper's 3e-4 targets 500k)")
    parser.add_argument("--n-step", type=int, default=1,
                        help="steps of the bootstrapped return (the paper's 1; 3-step was no better on K=1, docs/results.md)")
    parser.add_argument("--eval-every", type=int, default=1250, help="agent steps between evaluations (10k frames)")
    parser.add_argument("--eval-episodes", type=int, default=5)
    parser.add_argument("--checkpoint-every", type=int, default=500)
    parser.add_argument("--final-episodes", type=int, default=10, help="episodes per domain in the C0-C4 evaluation")
    parser.add_argument("--runs", type=Path, default=REPO / "runs" / "experiments" / SECTION)
    parser.add_argument("--out", type=Path, default=REPO / "docs" / "results" / SECTION)
    parser.add_argument("--smoke", action="store_true",
                        help="a tiny budget into runs/experiments/cartpole_swingup-smoke; docs untouched")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.smoke:
        args.frames, args.initial_steps, args.batch_size = 200 * ACTION_REPEAT, 150, 16
        args.eval_every, args.eval_episodes, args.checkpoint_every, args.final_episodes = 100, 1, 100, 1
        args.runs = args.runs.with_name(SECTION + "-smoke")
        args.out = args.runs / "evaluation"
    values = budget(args)
    runs = [(args.runs / f"{algo}-seed{seed}", algo, seed) for seed in args.seeds for algo in args.algos]
    run_dirs = [run_dir for run_dir, _, _ in runs]
    first_domain = random.randint(101, 200)
    stopped = threading.Event()  # a run stopped or failed: the queued ones must not start

    def train_unless_stopped(*job_args) -> None:
        if stopped.is_set():
            return
        try:
            train(*job_args)
        except BaseException:
            stopped.set()
            raise

    with ThreadPoolExecutor(max_workers=args.jobs) as pool:  # each run is its own train process
        jobs = [pool.submit(train_unless_stopped, run_dir, values, algo, seed, first_domain + i)
                for i, (run_dir, algo, seed) in enumerate(runs)]
        for job in jobs:
            job.result()
    earlier = args.out / "episodes.json"
    done = evaluated(earlier, run_dirs, args.final_episodes, args.quality)
    pending = [run_dir for run_dir in run_dirs if run_dir not in done]
    if not pending:
        print(f"evaluation already done: {args.out}", flush=True)
    else:
        # Run directories and the merged file relative to the repository, so that the committed
        # episodes.json names them the same way on every checkout.
        sources = [os.path.relpath(run_dir, REPO) for run_dir in pending]
        cmd = [str(EVALUATE), *sources, "--episodes", str(args.final_episodes), "--quality", args.quality,
               "--out", str(args.out)] + (["--merge", os.path.relpath(earlier, REPO)] if done else [])
        print("evaluating: " + " ".join(cmd), flush=True)
        if subprocess.call(cmd, env=ros_env(first_domain), cwd=REPO) != 0:
            raise SystemExit("evaluate failed; run this script again (training is done and kept)")
    if not args.smoke:
        write_results(args, values, run_dirs)
    return 0


def evaluated(episodes_json: Path, run_dirs: list[Path], episodes: int, quality: str) -> set[Path]:
    """The runs that ``episodes_json`` holds at their final step with these settings: evaluating
    the others and merging these (``evaluate --merge``) spares their episodes, and their
    checkpoints need not exist any more. Empty when it holds a run that is not one of these."""
    if not episodes_json.exists():
        return set()
    data = json.loads(episodes_json.read_text(encoding="utf-8"))
    if (data["settings"]["episodes"], data["settings"]["quality"]) != (episodes, quality):
        return set()
    done = {(REPO / run["source"]).resolve(): run["step"] for run in data["runs"]}  # relative or absolute
    finals = {run_dir.resolve(): json.loads((run_dir / "summary.json").read_text())["steps"] for run_dir in run_dirs}
    if not set(done) <= set(finals):
        return set()
    return {run_dir for run_dir in run_dirs if done.get(run_dir.resolve()) == finals[run_dir.resolve()]}


def write_results(args: argparse.Namespace, values: dict[str, object], run_dirs: list[Path]) -> None:
    """The table and curves of the evaluation, and the command that made them, into docs/results.md."""
    table = (args.out / "summary.md").read_text(encoding="utf-8")
    out = args.out.relative_to(REPO / "docs")
    finals = []
    for run_dir in run_dirs:
        summary = json.loads((run_dir / "summary.json").read_text())
        finals.append(f"| {summary['algo']} | {run_dir.name} | {summary['steps']} | {summary['frames']} | "
                      f"{summary['updates']} | " + ", ".join(f"{d} {v:.1f}" for d, v in summary["eval"].items())
                      + f" | {summary['failed_episodes']} | {summary['wall_s'] / 3600:.2f} |")
    returns = mean_returns(args.out / "episodes.json")
    for run_dir in run_dirs:  # each run's learning curve and logs beside the evaluation
        for name in ("curve.png", "train.csv", "eval.csv", "summary.json"):
            shutil.copyfile(run_dir / name, args.out / f"{run_dir.name}-{name}")
    curves = "\n".join(f"![{d.name}]({out}/{d.name}-curve.png)" for d in run_dirs)
    evaluation = json.loads((args.out / "summary.json").read_text(encoding="utf-8"))
    body = f"""## cartpole_swingup from pixels: vibr vs drq (issue 5)

Command: `source ros_ws/env.bash && python -m experiments.cartpole_swingup` (resumable background job;
{', '.join(args.algos)} x seeds {' '.join(map(str, args.seeds))}). Training: `train` over ROS with its own
`sim` node, K=2 observers C0 + C2 (train split), {values['steps']} agent steps = {args.frames} frames
(action repeat {ACTION_REPEAT}), {values['initial_steps']} random steps, then {values['updates_per_step']:g} update(s) per step, batch
{values['batch_size']}, hidden {values['hidden_dim']}, critic gradient norm clipped at {values['critic_grad_clip']:g}, {'EMA target encoder' if values['target_encoder'] else 'online encoder in the target'}, target EMA rate {values['tau']:g}, VIBR beta {values['beta']:g}, {values['quality']} rendering, Adam lr {values['lr']:g}, {values['n_step']}-step returns, {values['precision']} (convs and trunk linears; heads fp32), {values['threads']} torch thread(s), {args.jobs} run(s) at
once; other hyperparameters as in the paper's appendix F.
Evaluation: `evaluate` on C0-C4 (eval split, camera 0 only, {args.quality} rendering), {args.final_episodes} episodes per domain.
Machine: {platform.machine()} {os.cpu_count()} CPUs ({platform.node()}), shared; {evaluation_time(evaluation['settings'])}.

Last in-training evaluation (mean return, view 0, eval split):

| algo | run | agent steps | frames | updates | eval return | failed episodes | wall h (last segment) |
|---|---|---|---|---|---|---|---|
{chr(10).join(finals)}

Mean return per domain of the final policies, mean ± standard deviation over the episodes
(`{out}/episodes.json`):

{returns}

Curriculum evaluation (`{out}/summary.md`):

{table}

![curriculum]({out}/curriculum.png)
![sample efficiency]({out}/sample_efficiency.png)

Training curves (returns of the training episodes and of the in-training evaluations; each run's
`train.csv`, `eval.csv` and `summary.json` are copied beside them):

{curves}
"""
    update_section(SECTION, body)
    print(f"wrote docs/results.md section {SECTION!r} and {args.out}", flush=True)


def evaluation_time(settings: dict) -> str:
    """How long the evaluation took, and of which runs, when some were merged from an earlier one."""
    merged = settings.get("merged")
    text = f"the evaluation took {settings['wall_s'] / 60:.1f} min"
    if merged:
        names = ", ".join(Path(source).name for source in merged["runs"])
        text += f" ({names} merged from an earlier evaluation of {merged['settings']['wall_s'] / 60:.1f} min)"
    return text


def mean_returns(episodes_json: Path) -> str:
    """A markdown table: one row per evaluated run, the mean ± std of its returns per domain."""
    runs = json.loads(episodes_json.read_text(encoding="utf-8"))["runs"]
    domains = list(runs[0]["returns"])
    rows = ["| algo | run | " + " | ".join(domains) + " |", "|---|---|" + "---|" * len(domains)]
    for run in runs:
        cells = [f"{statistics.fmean(r):.1f} ± {statistics.pstdev(r):.1f}" for r in run["returns"].values()]
        rows.append(f"| {run['algo']} | {Path(run['source']).name} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


if __name__ == "__main__":
    sys.exit(main())
