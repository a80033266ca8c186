"""The paper's comparison as one grid: tasks x algos x seeds, each run ``train`` over ROS (its
own ``sim`` node, DDS on LOCALHOST, a private ROS_DOMAIN_ID), then every task's runs evaluated
on C0-C4 (eval split, camera 0) with ``evaluate``, the view-disagreement mechanism measured on
each run's critic, and the results written into ``docs/results.md``.

Settings are the paper's table of appendix F (``PAPER``), with the deviations the budget forces
listed in ``deviations()`` and in the results section. The grid is resumable as a whole: run it
again after a crash, a reboot or ``kill`` and every finished run is skipped, every started one
continues from its last checkpoint (``train --resume``), every evaluated one is merged.

    source ros_ws/env.bash
    nohup python -m experiments.paper_grid > runs/paper_grid.log 2>&1 &     # background job
    python -m experiments.paper_grid --status                               # where each run is
    python -m experiments.paper_grid --print-commands > grid.txt            # one line per run
    python -m experiments.paper_grid --jobs 8 --device cuda                 # on a GPU machine
    python -m experiments.paper_grid --frames 500000                        # the paper's budget
    python -m experiments.paper_grid --smoke                                # a minutes-long check

``--print-commands`` writes each run's config file and prints one self-contained shell line per
run (a Slurm array runs line ``$SLURM_ARRAY_TASK_ID``); afterwards this script, run again on the
machine holding ``runs/``, skips the finished runs and evaluates.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import platform
import shlex
import shutil
import statistics
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import yaml
from tqdm import tqdm

from experiments.results_doc import REPO, update_section
from vibr_interface import task_label
from vibr_params import nest

TRAIN = REPO / "ros_ws" / "install" / "vibr_learner" / "lib" / "vibr_learner" / "train"
EVALUATE = REPO / "ros_ws" / "install" / "vibr_learner" / "lib" / "vibr_learner" / "evaluate"
SECTION = "paper_grid"
DOMAINS = ("C0", "C1", "C2", "C3", "C4")

# The paper's table of appendix F, as train parameters (dotted: agent.lr is agent: {lr: ...} of
# the config file; beta -1: the task's value from the table). The agent's equal train's defaults.
PAPER = {"batch_size": 128, "replay_capacity": 100_000, "agent.lr": 3e-4, "agent.tau": 5e-3,
         "agent.hidden_dim": 512, "frame_stack": 3, "updates_per_step": 1.0, "initial_steps": 25_000, "n_step": 1,
         "agent.beta": -1.0, "agent.critic_grad_clip": 0.0, "agent.target_encoder": False,
         "observers": ["C0", "C2"], "split": "train", "agent.precision": "fp32", "quality": "standard"}


# --smoke: the whole pipeline in minutes on a CPU (nothing it learns means anything).
SMOKE = {"batch_size": 16, "updates_per_step": 0.25, "agent.hidden_dim": 64, "replay_capacity": 10_000}


@dataclass(frozen=True)
class Run:
    task: str
    algo: str
    seed: int
    path: Path

    @property
    def name(self) -> str:
        return f"{self.task}/{self.algo}-seed{self.seed}"


@functools.cache
def action_repeat(task: str) -> int:
    """The task's action repeat: a DCS or suite task's from its table, a plug-in's from its factory."""
    from vibr_sim.tasks import task_settings

    return task_settings(task).action_repeat


def initial_steps(steps: int) -> int:
    """The paper's 25k random steps, unless they would be more than half of the run's steps;
    then 1000 (at most a tenth), DrQ's choice for 100k-frame budgets."""
    return PAPER["initial_steps"] if PAPER["initial_steps"] <= steps // 2 else min(1000, steps // 10)


def train_values(args: argparse.Namespace, task: str) -> dict[str, object]:
    """``train`` parameters of every run of ``task`` (algo and seed come per run)."""
    steps = args.frames // action_repeat(task)
    eval_every = max(1, args.eval_frames // action_repeat(task))
    values = {**PAPER, "task": task, "steps": steps, "initial_steps": initial_steps(steps),
              "eval_every": eval_every, "eval_episodes": args.eval_episodes, "eval_domains": ["C0", "C2"],
              "checkpoint_every": max(1, min(eval_every, 1000)), "threads": args.threads, "device": args.device,
              "preset": "paper", "progress": args.jobs == 1, "time_limit_s": 0.0}
    return {**values, **SMOKE} if args.smoke else values


def deviations(args: argparse.Namespace, task: str) -> list[tuple[str, str, str, str]]:
    """(setting, paper, ours, why) for every setting where this grid departs from the paper."""
    values = train_values(args, task)
    rows = []
    if args.frames != 500_000:
        rows.append(("budget", "500k steps", f"{args.frames // 1000}k frames ({values['steps']} agent steps)",
                     "the grid's budget on this machine; --frames 500000 is the paper's"))
    if values["initial_steps"] != PAPER["initial_steps"]:
        rows.append(("random steps first", f"{PAPER['initial_steps']}", f"{values['initial_steps']}",
                     f"25k would be {PAPER['initial_steps'] / int(values['steps']):.0%} of the "
                     f"{values['steps']} agent steps; 1000 is DrQ's for 100k frames"))
    rows.append(("final evaluation", "21 episodes per domain", f"{args.final_episodes} episodes per domain",
                 "time; 10 episodes x 4 seeds per domain"))
    rows.append(("evaluation during training", "every 50k steps", f"every {args.eval_frames:,} frames on "
                 f"C0 and C2 ({args.eval_episodes} episodes)", "learning curves within the shorter budget"))
    if args.device != "cuda":
        rows.append(("hardware", "GPU", f"{args.device}: {cpu_model()}", "no GPU in this task; the code is the same"))
    return rows


def cpu_model() -> str:
    """The CPU's model name (Linux), else the machine type."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return f"{line.split(':', 1)[1].strip()}, {os.cpu_count()} cores"
    except OSError:
        pass
    return platform.machine()


def grid(args: argparse.Namespace) -> list[Run]:
    return [Run(task, algo, seed, args.runs / task_label(task) / f"{algo}-seed{seed}")
            for task in args.tasks for seed in args.seeds for algo in args.algos]


def finished(run_dir: Path, steps: int) -> bool:
    summary = run_dir / "summary.json"
    if not summary.exists():
        return False
    data = json.loads(summary.read_text())
    return int(data.get("steps", 0)) >= steps and not data.get("stopped", False)


def progress(run_dir: Path) -> int:
    """Agent steps of the run's last checkpoint (0 before the first)."""
    steps = [int(p.stem.split("_")[1]) for p in (run_dir / "checkpoints").glob("step_*.pt")]
    return max(steps, default=0)


def ros_env(domain_id: int) -> dict[str, str]:
    """LOCALHOST discovery and a private domain for the run (the user's own setting wins)."""
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    if not any(env.get(v) for v in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_STATIC_PEERS", "ROS_LOCALHOST_ONLY")):
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.setdefault("ROS_DOMAIN_ID", str(domain_id))
    return env


def train_command(run: Run, values: dict[str, object]) -> list[str]:
    """The ``train`` command that starts or continues ``run``; writes its config file first."""
    if progress(run.path):
        return [str(TRAIN), "--resume", str(run.path), "--steps", str(values["steps"])]
    if run.path.exists():
        shutil.rmtree(run.path)  # started but never checkpointed: nothing to keep
    config = run.path.parent / f"{run.path.name}.yaml"
    config.parent.mkdir(parents=True, exist_ok=True)
    config.write_text(yaml.safe_dump(nest({**values, "agent.algo": run.algo, "seed": run.seed}), sort_keys=False))
    return [str(TRAIN), "--config", str(config), "--run-dir", str(run.path)]


def train(run: Run, values: dict[str, object], domain_id: int, log: Path | None) -> float:
    """Trains one run to its budget (fresh, resumed, or skipped when done); seconds it took."""
    if finished(run.path, int(values["steps"])):
        return 0.0
    cmd = train_command(run, values)
    started = time.monotonic()
    if log is None:
        code = subprocess.call(cmd, env=ros_env(domain_id))
    else:
        log.parent.mkdir(parents=True, exist_ok=True)
        with open(log, "a") as out:
            code = subprocess.call(cmd, env=ros_env(domain_id), stdout=out, stderr=subprocess.STDOUT)
    if code != 0:
        raise SystemExit(f"[{run.name}] train exited with {code}; run the grid again to resume")
    if not finished(run.path, int(values["steps"])):  # SIGINT/SIGTERM: checkpointed, not done
        raise SystemExit(f"[{run.name}] train was stopped before its last step; run the grid again to resume")
    return time.monotonic() - started


def evaluated(episodes_json: Path, run_dirs: list[Path], episodes: int, quality: str) -> set[Path]:
    """The runs that ``episodes_json`` holds at their final step with these settings: evaluating
    the others and merging these (``evaluate --merge``) spares their episodes. Empty when it
    holds a run that is not one of these."""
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


def evaluate(args: argparse.Namespace, task: str, runs: list[Run], domain_id: int) -> Path:
    """``evaluate`` of the task's runs on C0-C4 into ``<out>/<task>``, merging those done before."""
    out = args.out / task_label(task)
    earlier = out / "episodes.json"
    run_dirs = [run.path for run in runs]
    done = evaluated(earlier, run_dirs, args.final_episodes, PAPER["quality"])
    pending = [d for d in run_dirs if d not in done]
    if pending:
        # Paths relative to the repository, so the committed episodes.json reads the same anywhere.
        cmd = [str(EVALUATE), *(os.path.relpath(d, REPO) for d in pending), "--episodes", str(args.final_episodes),
               "--quality", PAPER["quality"], "--domains", *DOMAINS, "--out", str(out)]
        cmd += ["--merge", os.path.relpath(earlier, REPO)] if done else []
        print("evaluating: " + shlex.join(cmd), flush=True)
        if subprocess.call(cmd, env=ros_env(domain_id), cwd=REPO) != 0:
            raise SystemExit("evaluate failed; run the grid again (training is done and kept)")
    return out


def mechanism(args: argparse.Namespace, task: str, runs: list[Run], out: Path) -> dict[str, list[dict]]:
    """The view disagreement of every run's last critic (cached in ``views.json`` per run and
    step), and its figure; ``{algo: [per-run result]}``."""
    from vibr_learner.view_disagreement import agent_from_run, plot_view_disagreement, view_disagreement

    cache_path = out / "views.json"
    cache = json.loads(cache_path.read_text()) if cache_path.exists() else {}
    per_algo: dict[str, list[dict]] = {}
    for run in tqdm(runs, desc="view disagreement", unit="run"):
        key = f"{run.path.name}@{progress(run.path)}"
        if key not in cache:
            agent = agent_from_run(run.path)
            cache[key] = view_disagreement(agent, task, DOMAINS, args.view_episodes, seed=10_000,
                                           quality=PAPER["quality"], frame_stack=int(PAPER["frame_stack"]))
            cache_path.write_text(json.dumps(cache, indent=1))
        per_algo.setdefault(run.algo, []).append(cache[key])
    plot_view_disagreement(per_algo, out / "view_disagreement.png", title=f"{task}: what changes with the observer")
    return per_algo


def mechanism_table(per_algo: dict[str, list[dict]]) -> str:
    domains = list(next(iter(per_algo.values()))[0])
    rows = ["| algo | runs | " + " | ".join(f"Q {d}" for d in domains) + " | "
            + " | ".join(f"action {d}" for d in domains)
            + " |", "|---|---|" + "---|" * (2 * len(domains))]
    for algo, runs in per_algo.items():
        cells = [f"{statistics.fmean(r[d][m] for r in runs):.3f}" for m in ("q", "action") for d in domains]
        rows.append(f"| {algo} | {len(runs)} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


def write_results(args: argparse.Namespace, task: str, runs: list[Run], out: Path, per_algo: dict) -> None:
    """The task's tables, verdicts, figures and the command that made them, into docs/results.md."""
    from vibr_learner import evaluation as ev

    summary = json.loads((out / "summary.json").read_text())
    estimates = {algo: {metric: {d: ev.Estimate(**{k: float("nan") if v is None else v for k, v in e.items()})
                                 for d, e in by_domain.items()} for metric, by_domain in s.items()}
                 for algo, s in summary["summary"].items()}
    verdicts = [ev.separation(estimates, "vibr", metric, ev.AGGREGATE) for metric in ("iqm", "gap")
                if "vibr" in estimates and ev.AGGREGATE in estimates["vibr"][metric]]
    rel = out.relative_to(REPO / "docs")
    values = train_values(args, task)
    table = "\n".join(f"| {s} | {p} | {o} | {w} |" for s, p, o, w in deviations(args, task))
    for run in runs:  # each run's learning curve and logs beside the evaluation
        for name in ("curve.png", "eval.csv", "summary.json"):
            shutil.copyfile(run.path / name, out / f"{run.algo}-seed{run.seed}-{name}")
    counts = ", ".join(f"{a}: {n}" for a, n in summary["runs_per_algo"].items())
    body = f"""## {task}: vibr, erm and drq over seeds (the paper's comparison)

Command: `source ros_ws/env.bash && python -m experiments.paper_grid --tasks {task} --algos {' '.join(args.algos)}
--seeds {' '.join(map(str, args.seeds))} --frames {args.frames}` (resumable; runs per algo: {counts}).
Machine: {cpu_model()} ({platform.node()}), shared; {args.jobs} run(s) at once,
{args.threads or 'default'} torch thread(s) each, device {args.device}.
Training: `train` over ROS with its own `sim` node, K = 2 observers C0 + C2 (train split),
{values['steps']} agent steps, batch {values['batch_size']}, {values['updates_per_step']:g} update per step,
the paper's table F otherwise (Adam 3e-4, tau 5e-3, hidden 512, beta the task's, {values['quality']} rendering).
Evaluation: `evaluate` on C0-C4, eval split, camera 0, {args.final_episodes} episodes per domain; IQM of
normalized return with 95% stratified bootstrap intervals over runs, gaps by a paired bootstrap.

Where this grid departs from the paper:

| setting | paper | here | why |
|---|---|---|---|
{table}

{(out / 'summary.md').read_text(encoding='utf-8')}

**Do the intervals separate vibr from the baselines over C1-C4?** {' '.join(verdicts) or 'vibr not in the grid.'}

![curriculum]({rel}/curriculum.png)
![sample efficiency]({rel}/sample_efficiency.png)

Mechanism: how much the critic's Q (relative to its C0 value, at the C0 policy's action) and the
policy's action change when the same states are seen by an eval observer of Ci instead of C0,
along {args.view_episodes} episode(s) of each run's policy (mean over runs; whiskers: lowest and
highest run; `{rel}/views.json`):

{mechanism_table(per_algo)}

![view disagreement]({rel}/view_disagreement.png)

Per-run curves and logs: `{rel}/<algo>-seed<seed>-{{curve.png,eval.csv,summary.json}}`.
"""
    update_section(f"{SECTION}:{task}", body)
    print(f"wrote docs/results.md section {SECTION}:{task} and {out}", flush=True)


def status(args: argparse.Namespace) -> int:
    for run in grid(args):
        steps = int(train_values(args, run.task)["steps"])
        state = "done" if finished(run.path, steps) else f"{progress(run.path)}/{steps} steps"
        print(f"{run.name:40s} {state}")
    return 0


def print_commands(args: argparse.Namespace) -> int:
    """One shell line per unfinished run, each on a domain id of its own."""
    for i, run in enumerate(grid(args)):
        values = train_values(args, run.task)
        if finished(run.path, int(values["steps"])):
            continue
        cmd = train_command(run, {**values, "progress": False})
        print(f"cd {shlex.quote(str(REPO))} && ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_DOMAIN_ID={101 + i % 100} "
              f"MUJOCO_GL=egl {shlex.join(cmd)}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--tasks", nargs="+", default=["cartpole_swingup"])
    parser.add_argument("--algos", nargs="+", default=["vibr", "erm", "drq"])
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3])
    parser.add_argument("--frames", type=int, default=100_000, help="env steps (frames) per run; the paper: 500000")
    parser.add_argument("--eval-frames", type=int, default=10_000, help="frames between in-training evaluations")
    parser.add_argument("--eval-episodes", type=int, default=5, help="episodes per in-training evaluation domain")
    parser.add_argument("--final-episodes", type=int, default=10, help="episodes per domain in the C0-C4 evaluation")
    parser.add_argument("--view-episodes", type=int, default=2, help="episodes per run of the view disagreement")
    parser.add_argument("--jobs", type=int, default=1, help="runs trained at once")
    parser.add_argument("--threads", type=int, default=0, help="torch threads per run (0: cores / jobs)")
    parser.add_argument("--device", default="auto", help="torch device of every run: auto, cpu, cuda, ...")
    parser.add_argument("--runs", type=Path, default=REPO / "runs" / "experiments" / SECTION)
    parser.add_argument("--out", type=Path, default=REPO / "docs" / "results" / SECTION)
    parser.add_argument("--status", action="store_true", help="print where each run is, then exit")
    parser.add_argument("--print-commands", action="store_true", help="print one train command per run, then exit")
    parser.add_argument("--smoke", action="store_true",
                        help="a tiny budget (2 seeds) into runs/experiments/paper_grid-smoke; docs untouched")
    return parser


def yield_to_other_sessions() -> None:
    """Gives a grid started in a session of its own (``setsid``) its niceness against the other
    sessions too. Under Linux's autogroup scheduling, nice only orders the processes of one
    session: a ``nice -n 19`` job that is its own session otherwise takes a full share of the
    CPU from every other session, as if it were not niced at all."""
    niceness = os.nice(0)
    if niceness > 0 and os.getsid(0) == os.getpid():
        try:
            Path("/proc/self/autogroup").write_text(str(niceness))
        except OSError:
            pass  # no autogroup (or not Linux): nice alone orders every process there


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    yield_to_other_sessions()
    args.threads = args.threads or max(1, (os.cpu_count() or 1) // args.jobs)
    if args.smoke:
        args.frames, args.eval_frames, args.eval_episodes = 200 * action_repeat(args.tasks[0]), 800, 1
        args.final_episodes, args.view_episodes, args.seeds = 1, 1, args.seeds[:2]
        args.runs = args.runs.with_name(SECTION + "-smoke")
        args.out = args.runs / "evaluation"
    if args.status:
        return status(args)
    if args.print_commands:
        return print_commands(args)
    runs = grid(args)
    stopped = threading.Event()  # a run stopped or failed: the queued ones must not start
    bar = tqdm(total=len(runs), desc="grid", unit="run")
    bar.update(sum(finished(r.path, int(train_values(args, r.task)["steps"])) for r in runs))

    def one(run: Run, domain_id: int) -> None:
        if stopped.is_set():
            return
        try:
            log = None if args.jobs == 1 else args.runs / f"{task_label(run.task)}-{run.algo}-seed{run.seed}.log"
            if train(run, train_values(args, run.task), domain_id, log):
                bar.update(1)
        except BaseException:
            stopped.set()
            raise

    with ThreadPoolExecutor(max_workers=args.jobs) as pool:  # each run is its own train process
        jobs = [pool.submit(one, run, 101 + i % 100) for i, run in enumerate(runs)]
        for job in jobs:
            job.result()
    bar.close()
    for task in args.tasks:
        task_runs = [r for r in runs if r.task == task]
        out = evaluate(args, task, task_runs, 201)
        per_algo = mechanism(args, task, task_runs, out)
        if not args.smoke:
            write_results(args, task, task_runs, out, per_algo)
    return 0


if __name__ == "__main__":
    sys.exit(main())
