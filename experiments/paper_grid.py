"""The paper's comparison as one grid: tasks x algos x seeds, each run ``train`` over ROS (its
own ``sim`` node, DDS on LOCALHOST, a private ROS_DOMAIN_ID), then, as soon as it has trained,
evaluated on C0-C4 (eval split, camera 0) with ``evaluate``, the view disagreement of its critic
and policy measured, and its small result files written (and with ``--commit`` committed) under
``docs/results/paper_grid/<scale>/<task>/runs/<algo>-seed<seed>/``. The results section of each
task in ``docs/results.md``, its tables, verdicts and figures are built from those committed
files alone, so a replaced machine loses at most the run in flight.

Two scales (``--scale``): ``cpu`` (the default: the ``cpu`` preset of ``train``, a run in about
31 minutes on a 2-core CPU) and ``paper`` (the paper's table of appendix F, ``PAPER``; GPU
work). The deviations of each from the paper are in ``deviations()`` and in the results section.
The grid is resumable as a whole: run it again after a crash, a reboot or ``kill`` and every run
whose results are there is skipped, every started one continues from its last checkpoint
(``train --resume``).

    source ros_ws/env.bash
    nohup nice -n 19 python -m experiments.paper_grid --commit > runs/paper_grid.log 2>&1 &  # background
    python -m experiments.paper_grid --status                               # where each run is
    python -m experiments.paper_grid --report                               # the section from the results
    python -m experiments.paper_grid --scale paper --print-commands > grid.txt   # one line per run
    python -m experiments.paper_grid --scale paper --jobs 8 --device cuda   # on a GPU machine
    python -m experiments.paper_grid --smoke                                # a minutes-long check
    python -m experiments.paper_grid --algos erm --seeds 0 1 --betas 0.1 1 10 --commit  # the beta study's runs

``--results-repo`` names the checkout that receives the result files, the section and the
commits (default: this one): a grid running from a ``git worktree`` pinned at a commit writes
into the working checkout of the branch that should hold its results. ``--print-commands``
writes each run's config file and prints one self-contained shell line per run (a Slurm array
runs line ``$SLURM_ARRAY_TASK_ID``); afterwards this script, run again on the machine holding
``runs/``, skips the trained runs and evaluates them.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import datetime
import fcntl
import functools
import io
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
from typing import Any

import yaml
from tqdm import tqdm

from experiments.results_doc import REPO, update_section
from vibr_interface import task_label
from vibr_interface.dds import claimed_domain
from vibr_learner.cpu_threads import cpu_model, usable_cpus
from vibr_learner.training.presets import PRESETS
from vibr_learner.training.run_dir import holder, try_lock
from vibr_params import nest

TRAIN = REPO / "ros_ws" / "install" / "vibr_learner" / "lib" / "vibr_learner" / "train"
EVALUATE = REPO / "ros_ws" / "install" / "vibr_learner" / "lib" / "vibr_learner" / "evaluate"
SECTION = "paper_grid"
DOMAINS = ("C0", "C1", "C2", "C3", "C4")
EVAL_SEED = 0  # episode i of the final evaluation has seed i in every domain, for every run
VIEWS_SEED = 10_000
RESULT = "result.json"  # a run's committed result; the files beside it: PER_RUN_FILES, UPDATES
PER_RUN_FILES = ("eval.csv", "curve.png", "config.yaml")
UPDATES = "updates.csv"  # the agent's losses along training (the beta study's variance term), thinned:
UPDATE_ROWS = 500  # at most this many rows committed, each the mean of consecutive logged rows

# The paper's table of appendix F, as train parameters (dotted: agent.lr is agent: {lr: ...} of
# the config file; beta -1: the task's value from the table). The agent's equal train's defaults.
PAPER = {"batch_size": 128, "replay_capacity": 100_000, "agent.lr": 3e-4, "agent.tau": 5e-3,
         "agent.hidden_dim": 512, "agent.num_filters": 32, "image_size": 84, "frame_stack": 3,
         "updates_per_step": 1.0, "initial_steps": 25_000, "n_step": 1, "agent.beta": -1.0,
         "agent.critic_grad_clip": 0.0, "agent.target_encoder": False, "observers": ["C0", "C2"], "split": "train",
         "agent.precision": "fp32", "quality": "standard"}
# What the grid derives per task and budget itself, whatever the preset says.
GRID_BUDGET = ("steps", "eval_every", "eval_episodes", "checkpoint_every", "time_limit_s")
# Each scale: its train preset and the table F values it replaces (the cpu preset's scale and budget).
SCALES: dict[str, dict[str, Any]] = {
    "paper": {**PAPER, "preset": "paper"},
    "cpu": {**PAPER, **{k: v for k, v in PRESETS["cpu"].items() if k not in GRID_BUDGET}, "preset": "cpu"},
}
# Why each cpu-scale setting departs from table F (the pilot: docs/results.md, "A CPU scale for cartpole_swingup").
CPU_REASONS = {
    "image_size": "the conv stack's cost falls with the image's area (the pilot's update times)",
    "agent.num_filters": "the stride-1 convs' cost falls with the square of their width (the pilot's update times)",
    "batch_size": "an update's cost falls with the batch (102 against 180 ms at 64 px, 16 filters, K = 2); at "
                  "16 filters batch 128 left the plateau no sooner (the pilot's F)",
    "agent.lr": "DrQ's and RAD's for 100k-frame budgets; the paper's 3e-4 is for 500k steps",
    "agent.tau": "DrQ's and DrQ-v2's; at 5e-3 the critic's Q rises at the EMA's pace, too slowly for "
                 "12.5k updates (docs/results/cpu_pilot/notes.md, the earlier runs)",
    "n_step": "DrQ-v2's 3-step return: the reward reaches the swing-up's early states in fewer updates",
    "initial_steps": "DrQ's 1000 random steps for 100k frames",
}
# A niced grid on a shared machine can wait seconds for the CPU; a step is given up only after this.
STEP_TIMEOUT_S = 60.0
# --smoke: the whole pipeline in minutes on a CPU (nothing it learns means anything).
SMOKE = {"batch_size": 16, "updates_per_step": 0.25, "agent.hidden_dim": 64, "replay_capacity": 10_000}


@dataclass(frozen=True)
class Run:
    task: str
    algo: str
    seed: int
    path: Path
    beta: float | None = None  # vibr at this beta (--betas); None: the task's beta of table F

    @property
    def name(self) -> str:
        return f"{self.task}/{self.key}"

    @property
    def key(self) -> str:
        return run_key(self.algo, self.seed, self.beta)

    @property
    def values(self) -> dict[str, object]:
        """The ``train`` parameters the run sets itself (beside its task's, ``train_values``)."""
        return {"agent.algo": self.algo, "seed": self.seed, **({} if self.beta is None else {"agent.beta": self.beta})}


def run_key(algo: str, seed: int, beta: float | None = None) -> str:
    """``vibr-seed0``; a beta variant ``vibr-beta0.1-seed0``, so it never takes a plain run's place."""
    return f"{algo}{'' if beta is None else f'-beta{beta:g}'}-seed{seed}"


def task_beta(task: str) -> float:
    """The task's beta of table F (what a plain vibr run trains with)."""
    from vibr_learner.agent.config import AgentConfig

    return AgentConfig().for_task(task).beta


def variant_beta(result: dict[str, Any]) -> float | None:
    """The beta of a recorded beta variant (``--betas``); None for every other run, whose
    ``agent.beta`` is the scale's -1 (the task's)."""
    beta = float(result["settings"]["train"].get("agent.beta", -1.0))
    return beta if beta >= 0 else None


@functools.cache
def action_repeat(task: str) -> int:
    """The task's action repeat: a DCS or suite task's from its table, a plug-in's from its factory."""
    from vibr_sim.tasks import task_settings

    return task_settings(task).action_repeat


def initial_steps(scale: dict[str, Any], steps: int) -> int:
    """The scale's random steps first (table F: 25k), unless they would be more than half of the
    run's steps; then 1000 (at most a tenth), DrQ's choice for 100k-frame budgets."""
    first = int(scale["initial_steps"])
    return first if first <= steps // 2 else min(1000, steps // 10)


def eval_frames(args: argparse.Namespace) -> int:
    """Frames between in-training evaluations: --eval-frames, else 10k (paper) or 20k (cpu)."""
    return args.eval_frames or (20_000 if args.scale == "cpu" else 10_000)


def train_values(args: argparse.Namespace, task: str) -> dict[str, object]:
    """``train`` parameters of every run of ``task`` (algo and seed come per run)."""
    scale = SCALES[args.scale]
    steps = args.frames // action_repeat(task)
    eval_every = max(1, eval_frames(args) // action_repeat(task))
    values = {**scale, "task": task, "steps": steps, "initial_steps": initial_steps(scale, steps),
              "eval_every": eval_every, "eval_episodes": args.eval_episodes, "eval_domains": ["C0", "C2"],
              "final_eval_domains": [],
              "checkpoint_every": max(1, min(eval_every, 1000)), "threads": train_threads(args), "device": args.device,
              "progress": args.jobs == 1, "time_limit_s": 0.0, "step_timeout_s": STEP_TIMEOUT_S}
    return {**values, **SMOKE} if args.smoke else values


def train_threads(args: argparse.Namespace) -> int:
    """A run's torch threads: --threads, else (one job) 0, train's own choice from the machine's
    load (vibr_learner.cpu_threads), else the usable CPUs shared among the jobs."""
    return args.threads or (0 if args.jobs == 1 else max(1, usable_cpus() // args.jobs))


def evaluation_settings(args: argparse.Namespace) -> dict[str, Any]:
    """What makes two runs' final episodes comparable (``evaluate``'s settings)."""
    return {"episodes": args.final_episodes, "domains": list(DOMAINS), "seed": EVAL_SEED,
            "quality": SCALES[args.scale]["quality"], "background_dir": None, "split": "eval", "camera": 0}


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
    for name, why in CPU_REASONS.items():
        if name != "initial_steps" and values[name] != PAPER[name]:
            rows.append((name, f"{PAPER[name]:g}" if isinstance(PAPER[name], float) else str(PAPER[name]),
                         f"{values[name]:g}" if isinstance(values[name], float) else str(values[name]), why))
    rows.append(("final evaluation", "21 episodes per domain", f"{args.final_episodes} episodes per domain",
                 f"time; {args.final_episodes} episodes x {len(args.seeds)} seeds per domain"))
    rows.append(("evaluation during training", "every 50k steps", f"every {eval_frames(args):,} frames on "
                 f"C0 and C2 ({args.eval_episodes} episodes)", "learning curves within the shorter budget"))
    if args.device != "cuda":
        rows.append(("hardware", "GPU", f"{args.device}: {cpu_model()}", "no GPU in this task; the code is the same"))
    return rows


def commit_of(repo: Path) -> str:
    """The commit the code runs at (``+dirty`` with uncommitted changes to tracked files)."""
    def git(*args: str) -> str:
        return subprocess.run(["git", "-C", str(repo), *args], capture_output=True, text=True).stdout.strip()

    head = git("rev-parse", "--short=12", "HEAD") or "unknown"
    return head + ("+dirty" if git("status", "--porcelain", "--untracked-files=no") else "")


def grid(args: argparse.Namespace) -> list[Run]:
    """Every run: each task, seed and algo, then vibr at each of ``--betas``; the task's own beta
    is the plain vibr run (the same training), so nothing is trained twice."""
    runs = []
    for task in args.tasks:
        for seed in args.seeds:
            variants = [(algo, None) for algo in args.algos]
            variants += [("vibr", None if beta == task_beta(task) else beta) for beta in args.betas]
            runs += [Run(task, algo, seed, args.runs / task_label(task) / run_key(algo, seed, beta), beta)
                     for algo, beta in dict.fromkeys(variants)]
    return runs


def results_dir(args: argparse.Namespace, task: str) -> Path:
    """Where a task's committed results live: ``<results repo>/docs/results/paper_grid/<scale>/<task>``."""
    return args.results_repo / "docs" / "results" / SECTION / args.scale / task_label(task)


def result_path(args: argparse.Namespace, run: Run) -> Path:
    return results_dir(args, run.task) / "runs" / run.key / RESULT


def recorded(args: argparse.Namespace, run: Run) -> bool:
    """Whether the run's result is there with this grid's settings. Results of other settings at
    its place are an error: the grid never overwrites what was committed."""
    path = result_path(args, run)
    if not path.exists():
        return False
    data = json.loads(path.read_text(encoding="utf-8"))
    mine = {"train": run_settings(args, run), "evaluation": evaluation_settings(args)}
    theirs = {"train": {k: v for k, v in data["settings"]["train"].items() if k not in UNRECORDED},
              "evaluation": data["settings"]["evaluation"]}
    if mine != theirs:
        differ = sorted(k for part in ("train", "evaluation") for k in set(mine[part]) | set(theirs[part])
                        if mine[part].get(k) != theirs[part].get(k))
        raise SystemExit(f"[{run.name}] {path} holds a result of other settings ({', '.join(differ)}); "
                         "move it away or pass the settings it was made with")
    return True


# How a run was computed, not what it is; final_eval_domains [] (train's final evaluation on
# eval_domains, the grid's own evaluation comes after it) is what every run did before the field.
UNRECORDED = frozenset({"threads", "device", "progress", "step_timeout_s", "final_eval_domains"})


def run_settings(args: argparse.Namespace, run: Run) -> dict[str, Any]:
    """The train parameters that make the run what it is (its result records them)."""
    values = {**train_values(args, run.task), **run.values}
    return {k: v for k, v in values.items() if k not in UNRECORDED}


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
    config.write_text(yaml.safe_dump(nest({**values, **run.values}), sort_keys=False))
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


_RENDER = threading.Lock()  # the view disagreement renders in this process: one world at a time
@contextlib.contextmanager
def run_owned(run: Run):
    """Whether this grid is the one that trains and records ``run`` (an flock held while the block
    runs): two grids over the same runs each skip what the other has, its evaluation included
    (after ``train`` ends and lets go of the run directory). The lock file sits beside the run
    directory, which a fresh start deletes."""
    run.path.parent.mkdir(parents=True, exist_ok=True)
    handle = try_lock(run.path.parent / f".{run.path.name}.grid.lock")
    try:
        yield handle is not None
    finally:
        if handle is not None:
            handle.close()


@contextlib.contextmanager
def results_lock(repo: Path):
    """One rebuild and commit of ``repo``'s results at a time, across this grid's jobs and other
    grid processes writing to the same checkout (each rewrites its task's part of the same
    docs/results.md). Each holder opens the file anew, so the flock orders this grid's threads too."""
    lock = Path(subprocess.run(["git", "-C", str(repo), "rev-parse", "--absolute-git-dir"],
                               capture_output=True, text=True).stdout.strip() or repo) / "paper_grid.lock"
    with open(lock, "a") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)  # let go when the file closes
        yield


def evaluate_run(args: argparse.Namespace, run: Run, domain_id: int) -> dict[str, Any]:
    """The run's final policy on C0-C4 with ``evaluate`` (a process of its own); its episodes."""
    settings = evaluation_settings(args)
    out = run.path / "evaluation"
    cmd = [str(EVALUATE), str(run.path), "--episodes", str(settings["episodes"]), "--quality", settings["quality"],
           "--seed", str(settings["seed"]), "--domains", *settings["domains"], "--out", str(out),
           "--threads", str(args.threads or max(1, usable_cpus() // args.jobs))]
    started = time.monotonic()
    if subprocess.call(cmd, env=ros_env(domain_id), stdout=subprocess.DEVNULL) != 0:
        raise SystemExit(f"[{run.name}] evaluate failed: {shlex.join(cmd)}; run the grid again (training is kept)")
    (episodes,) = json.loads((out / "episodes.json").read_text(encoding="utf-8"))["runs"]
    return {**{k: episodes[k] for k in ("algo", "task", "step", "camera", "returns")},
            "wall_s": round(time.monotonic() - started, 1)}


def measure_views(args: argparse.Namespace, run: Run) -> dict[str, dict[str, float]]:
    """The view disagreement of the run's last critic and policy (``vibr_learner.evaluation.view_disagreement``)."""
    from vibr_learner.evaluation.view_disagreement import agent_from_run, view_disagreement

    with _RENDER:
        agent = agent_from_run(run.path)
        return view_disagreement(agent, run.task, DOMAINS, args.view_episodes, seed=VIEWS_SEED,
                                 quality=SCALES[args.scale]["quality"], frame_stack=agent.obs_shape[0] // 3,
                                 image_size=agent.obs_shape[1])


def record(args: argparse.Namespace, run: Run, domain_id: int) -> list[Path]:
    """A trained run's result, self-contained and small (settings, commit, machine, its training's
    summary, the per-episode returns of each domain, the view disagreement; its learning curve,
    its plot and its config beside it; no checkpoints, no replay), written atomically. Returns the
    files written."""
    from vibr_learner.training.run_dir import write_text_atomic

    evaluation = evaluate_run(args, run, domain_id)
    views = measure_views(args, run)
    target = result_path(args, run)
    target.parent.mkdir(parents=True, exist_ok=True)
    files = []
    for name in PER_RUN_FILES:
        shutil.copyfile(run.path / name, target.parent / f".{name}.tmp")
        os.replace(target.parent / f".{name}.tmp", target.parent / name)
        files.append(target.parent / name)
    if (run.path / UPDATES).exists():
        write_text_atomic(target.parent / UPDATES, thin_updates((run.path / UPDATES).read_text(encoding="utf-8")))
        files.append(target.parent / UPDATES)
    summary = json.loads((run.path / "summary.json").read_text(encoding="utf-8"))
    result = {
        "task": run.task, "algo": run.algo, "seed": run.seed, "scale": args.scale,
        "settings": {"train": run_settings(args, run), "evaluation": evaluation_settings(args),
                     "view_episodes": args.view_episodes},
        "commit": commit_of(REPO), "machine": cpu_model(), "host": platform.node(),
        "recorded": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "training": {k: summary.get(k) for k in ("steps", "frames", "updates", "episodes", "wall_s", "loop_s",
                                                   "loop_cpu_s", "steps_per_s", "updates_per_s", "eval",
                                                   "random_return", "failed_episodes", "resumed_from")},
        "evaluation": evaluation,
        "view_disagreement": views,
    }
    write_text_atomic(target, json.dumps(result, indent=1))
    return [target, *files]


def thin_updates(text: str, rows: int = UPDATE_ROWS) -> str:
    """``updates.csv`` in at most ``rows`` rows, each the mean of consecutive rows (its step the
    last one's): small enough to commit for a 500k-update run, and what a plot along training
    shows at any budget."""
    lines = list(csv.reader(io.StringIO(text)))
    header, body = lines[0], [r for r in lines[1:] if len(r) == len(lines[0])]
    size = -(-len(body) // rows) if body else 1
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(header)
    for start in range(0, len(body), size):
        group = body[start:start + size]
        cells = [[float(r[i]) for r in group if r[i] != ""] for i in range(len(header))]  # "": not logged then
        writer.writerow([group[-1][i] if name == "step" else f"{statistics.fmean(cells[i]):.6g}" if cells[i] else ""
                         for i, name in enumerate(header)])
    return out.getvalue()


def commit(repo: Path, paths: list[Path], message: str) -> None:
    """Commits exactly ``paths`` in ``repo`` (whatever else is staged there stays staged); retries
    while another git command holds the index."""
    rel = [os.path.relpath(p, repo) for p in paths]
    git = ["git", "-C", str(repo)]
    for _ in range(20):
        # -f: these files are named one by one to be committed, whatever an ignore pattern says
        added = subprocess.run([*git, "add", "-f", "--", *rel], capture_output=True, text=True)
        if added.returncode == 0:
            if subprocess.run([*git, "diff", "--cached", "--quiet", "--", *rel]).returncode == 0:
                return  # nothing new
            done = subprocess.run([*git, "commit", "-q", "-m", message, "--", *rel], capture_output=True, text=True)
            if done.returncode == 0:
                print(f"committed {len(rel)} file(s) in {repo}: {message.splitlines()[0]}", flush=True)
                return
            error = done.stderr
        else:
            error = added.stderr
        if "index.lock" not in error:
            raise SystemExit(f"git commit in {repo} failed: {error.strip()}")
        time.sleep(3)
    raise SystemExit(f"git commit in {repo}: the index stayed locked")


# --- the results section, from the recorded files alone -------------------------------------
def read_results(args: argparse.Namespace, task: str) -> list[dict[str, Any]]:
    """Every recorded result of ``task`` at this scale, beta variants too, each with its ``dir``."""
    return [{**json.loads(path.read_text(encoding="utf-8")), "dir": path.parent}
            for path in sorted((results_dir(args, task) / "runs").glob(f"*/{RESULT}"))]


def load_results(args: argparse.Namespace, task: str) -> list[dict[str, Any]]:
    """Every recorded run of ``task``'s comparison at this scale (beta variants are the beta
    study's), the grid's algos first: a grid of further algos (``--algos fm curl``) adds to the
    section instead of replacing the comparison."""
    from vibr_learner.agent.objectives import OBJECTIVES

    results = [r for r in read_results(args, task) if variant_beta(r) is None]
    order = {algo: i for i, algo in enumerate(dict.fromkeys([*args.algos, *OBJECTIVES]))}
    return sorted(results, key=lambda r: (order.get(r["algo"], len(order)), r["algo"], r["seed"]))


def recorded_tasks(args: argparse.Namespace) -> list[str]:
    """The tasks with a recorded run at this scale, as their results name them."""
    root = args.results_repo / "docs" / "results" / SECTION / args.scale
    return sorted({json.loads(p.read_text(encoding="utf-8"))["task"] for p in root.glob(f"*/runs/*/{RESULT}")})


def report(args: argparse.Namespace, task: str) -> list[Path]:
    """The task's evaluation report (``evaluate``'s files), the view-disagreement figure, a
    summary JSON and the results section, from the recorded runs; returns the files written."""
    from vibr_learner.evaluation import cli as evaluate_cli
    from vibr_learner.training.run_dir import write_text_atomic
    from vibr_learner.evaluation.view_disagreement import plot_view_disagreement

    results = load_results(args, task)
    if not results:
        return []
    out = results_dir(args, task)
    repo = args.results_repo
    settings = {**evaluation_settings(args), "reps": args.reps, "runs_from": "runs/*/result.json"}
    with contextlib.chdir(repo):  # sources relative to the results repo: the files read the same anywhere
        runs = [evaluate_cli.RunResult(source=os.path.relpath(r["dir"], repo), policy="", algo=r["algo"], task=task,
                                       step=r["evaluation"]["step"], camera=r["evaluation"]["camera"],
                                       returns=r["evaluation"]["returns"]) for r in results]
        paths = list(evaluate_cli.write_report(out, runs, DOMAINS, settings, args.reps, EVAL_SEED).values())
    per_algo: dict[str, list[dict]] = {}
    for r in results:
        per_algo.setdefault(r["algo"], []).append(r["view_disagreement"])
    paths.append(plot_view_disagreement(per_algo, out / "view_disagreement.png",
                                        title=f"{task}: what changes with the observer"))
    grid_json = out / "grid.json"
    write_text_atomic(grid_json, json.dumps({
        "task": task, "scale": args.scale, "domains": list(DOMAINS), "episodes_per_domain": args.final_episodes,
        "runs_per_algo": {a: [f"{a}-seed{r['seed']}" for r in results if r["algo"] == a] for a in per_algo},
        "final_return": {f"{r['algo']}-seed{r['seed']}": {d: round(statistics.fmean(v), 1)
                                                           for d, v in r["evaluation"]["returns"].items()}
                         for r in results},
        "commits": sorted({r["commit"] for r in results}), "machines": sorted({r["machine"] for r in results}),
    }, indent=1))
    paths.append(grid_json)
    paths.append(write_section(args, task, results, out, per_algo))
    return paths


def runs_table(results: list[dict[str, Any]]) -> str:
    rows = ["| run | C0 | C1 | C2 | C3 | C4 | random policy | training (min, last start) | updates/s | commit "
            "| machine |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        means = [f"{statistics.fmean(r['evaluation']['returns'][d]):.1f}" for d in DOMAINS]
        t = r["training"]
        random_return = "" if t.get("random_return") is None else f"{t['random_return']:.1f}"
        rows.append(f"| {r['algo']}-seed{r['seed']} | " + " | ".join(means)
                    + f" | {random_return} | {t['wall_s'] / 60:.1f} | {t['updates_per_s']:.2f} | "
                      f"{r['commit']} | {r['machine']} |")
    return "\n".join(rows)


def mechanism_table(per_algo: dict[str, list[dict]]) -> str:
    domains = list(next(iter(per_algo.values()))[0])
    rows = ["| algo | runs | " + " | ".join(f"Q {d}" for d in domains) + " | "
            + " | ".join(f"action {d}" for d in domains)
            + " |", "|---|---|" + "---|" * (2 * len(domains))]
    for algo, runs in per_algo.items():
        cells = [f"{statistics.fmean(r[d][m] for r in runs):.3f}" for m in ("q", "action") for d in domains]
        rows.append(f"| {algo} | {len(runs)} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


def write_section(args: argparse.Namespace, task: str, results: list[dict[str, Any]], out: Path,
                  per_algo: dict) -> Path:
    """The task's tables, verdicts, figures and the command that made them, into the results
    repo's docs/results.md."""
    from vibr_learner.evaluation import scores as ev

    summary = json.loads((out / "summary.json").read_text())
    estimates = {algo: {metric: {d: ev.Estimate(**{k: float("nan") if v is None else v for k, v in e.items()})
                                 for d, e in by_domain.items()} for metric, by_domain in s.items()}
                 for algo, s in summary["summary"].items()}
    # A single run's interval is a point: no verdict for or against an algo with one run.
    judged = {algo: e for algo, e in estimates.items() if len(per_algo.get(algo, ())) > 1}
    verdicts = [ev.separation(judged, "vibr", metric, ev.AGGREGATE) for metric in ("iqm", "gap")
                if "vibr" in judged and ev.AGGREGATE in judged["vibr"][metric] and len(judged) > 1]
    single = [algo for algo, runs in per_algo.items() if len(runs) == 1]
    no_verdict = ("Not yet: vibr has a single recorded run, whose interval is a point; a verdict needs two runs "
                  "(the paper has four)." if "vibr" in single else "Not yet: no baseline has two recorded runs."
                  if "vibr" in per_algo else "vibr is not recorded.")
    verdict = " ".join(v for v in verdicts if v) or no_verdict
    if single and "vibr" not in single:
        verdict += (f" No verdict against {', '.join(single)}: "
                    + ("a single recorded run each." if len(single) > 1 else "a single recorded run."))
    docs = args.results_repo / "docs"
    rel = out.relative_to(docs)
    values = train_values(args, task)
    clip = (f"critic gradient norm clipped at {values['agent.critic_grad_clip']:g}" if values["agent.critic_grad_clip"]
            else "no gradient clipping")
    table = "\n".join(f"| {s} | {p} | {o} | {w} |" for s, p, o, w in deviations(args, task))
    counts = ", ".join(f"{a}: {len(v)}" for a, v in per_algo.items())
    wanted = {f"{a}-seed{s}" for a in args.algos for s in args.seeds}
    have = wanted & {f"{r['algo']}-seed{r['seed']}" for r in results}
    complete = "" if have == wanted else (
        f"\n**Incomplete: {len(have)} of the grid's {len(wanted)} runs are recorded**; the figures below are "
        "of the recorded runs. The grid resumes where it stopped.\n")
    others = {a: sorted(r["seed"] for r in results if r["algo"] == a) for a in per_algo if a not in args.algos}
    seeds = "; ".join(f"{a} seed{'s' * (len(s) > 1)} {', '.join(map(str, s))}" for a, s in others.items())
    beside = ("\nAlso recorded, at the same settings by the same command with other `--algos` and `--seeds`: "
              f"{seeds}.") if others else ""
    c0 = [statistics.fmean(r["evaluation"]["returns"]["C0"]) for r in results if r["algo"] == "vibr"]
    swing = (f"vibr's final C0 return is at least 600 in {sum(v >= 600 for v in c0)} of its {len(c0)} recorded "
             f"runs ({', '.join(f'{v:.0f}' for v in c0)}).") if c0 else ""
    algos = list(per_algo)
    named = ", ".join(algos[:-1]) + f" and {algos[-1]}" if len(algos) > 1 else algos[0]
    body = f"""## {task}: {named} over seeds at the {args.scale} scale (the paper's comparison)

Command: `source ros_ws/env.bash && python -m experiments.paper_grid --scale {args.scale} --tasks {task}
--algos {' '.join(args.algos)} --seeds {' '.join(map(str, args.seeds))} --frames {args.frames} --commit`
(resumable; each run's result is committed as it ends, under `docs/{rel}/runs/`; this section is
rebuilt from those files by `python -m experiments.paper_grid --scale {args.scale} --report`).{beside}
Recorded runs per algo: {counts}. Machines, commits and times per run: the table below.
Training: `train` over ROS with its own `sim` node, K = 2 observers C0 + C2 (train split),
{values['steps']} agent steps ({args.frames:,} frames), batch {values['batch_size']},
{values['updates_per_step']:g} update(s) per step, {values['image_size']} px, {values['agent.num_filters']} filters,
Adam {values['agent.lr']:g}, tau {values['agent.tau']:g}, {values['n_step']}-step returns, hidden
{values['agent.hidden_dim']}, {clip}, beta the task's (cartpole: 1), {values['quality']} rendering, fp32.
Evaluation: `evaluate` on C0-C4, eval split, camera 0, {args.final_episodes} episodes per domain (seeds
0-{args.final_episodes - 1}, the same for every run); IQM of normalized return with 95% stratified
bootstrap intervals over runs, gaps by a paired bootstrap ({args.reps} reps).
{complete}
Where this grid departs from the paper:

| setting | paper | here | why |
|---|---|---|---|
{table}

Per run (mean return over the {args.final_episodes} final episodes of each domain; random policy: the
mean return of its random-action training episodes):

{runs_table(results)}

{swing}

{(out / 'summary.md').read_text(encoding='utf-8')}

**Do the intervals separate vibr from the baselines over C1-C4?** {verdict}

![curriculum]({rel}/curriculum.png)
![sample efficiency]({rel}/sample_efficiency.png)

Mechanism: how much the critic's Q (relative to its C0 value, at the C0 policy's action) and the
policy's action change when the same states are seen by an eval observer of Ci instead of C0,
along {args.view_episodes} episode(s) of each run's policy (mean over runs; whiskers: lowest and
highest run; per run in `docs/{rel}/runs/*/result.json`):

{mechanism_table(per_algo)}

![view disagreement]({rel}/view_disagreement.png)

Summary of the runs, episodes and domains: `docs/{rel}/grid.json`; every episode's return:
`docs/{rel}/episodes.json`; each run's learning curve: `docs/{rel}/runs/<algo>-seed<seed>/{{eval.csv,curve.png}}`.
"""
    path = update_section(f"{SECTION}:{args.scale}:{task}", body, docs / "results.md")
    print(f"wrote {path} section {SECTION}:{args.scale}:{task} from {len(results)} recorded run(s)", flush=True)
    return path


# --- commands -----------------------------------------------------------------------------
def status(args: argparse.Namespace) -> int:
    for run in grid(args):
        steps = int(train_values(args, run.task)["steps"])
        state = ("recorded" if recorded(args, run) else "trained, not recorded" if finished(run.path, steps)
                 else f"{progress(run.path)}/{steps} steps")
        if (pid := holder(run.path)) is not None:
            state += f", training now (pid {pid})"
        print(f"{run.name:40s} {state}")
    return 0


def print_commands(args: argparse.Namespace) -> int:
    """One shell line per unfinished run, each on a domain id of its own."""
    for i, run in enumerate(grid(args)):
        values = train_values(args, run.task)
        if recorded(args, run) or finished(run.path, int(values["steps"])) or holder(run.path) is not None:
            continue
        cmd = train_command(run, {**values, "progress": False})
        print(f"cd {shlex.quote(str(REPO))} && ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_DOMAIN_ID={101 + i % 100} "
              f"MUJOCO_GL=egl {shlex.join(cmd)}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--scale", default="cpu", choices=tuple(SCALES),
                        help="cpu: train's cpu preset (a run in about 31 minutes on 2 cores); paper: table F")
    parser.add_argument("--tasks", nargs="+", default=["cartpole_swingup"])
    parser.add_argument("--algos", nargs="+", default=["vibr", "erm", "drq"])
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3])
    parser.add_argument("--betas", nargs="+", type=positive_beta, default=[],
                        help="also vibr at each of these betas, runs of their own (vibr-beta0.1-seed0); the "
                             "task's own beta of table F is the plain vibr run. The beta study reads them")
    parser.add_argument("--frames", type=int, default=100_000, help="env steps (frames) per run; the paper: 500000")
    parser.add_argument("--eval-frames", type=int, default=0,
                        help="frames between in-training evaluations (0: 10k at the paper scale, 20k at cpu)")
    parser.add_argument("--eval-episodes", type=int, default=5, help="episodes per in-training evaluation domain")
    parser.add_argument("--final-episodes", type=int, default=10, help="episodes per domain in the C0-C4 evaluation")
    parser.add_argument("--view-episodes", type=int, default=2, help="episodes per run of the view disagreement")
    parser.add_argument("--reps", type=int, default=2000, help="bootstrap replications of the intervals")
    parser.add_argument("--jobs", type=int, default=1, help="runs trained at once")
    parser.add_argument("--threads", type=int, default=0,
                        help="torch threads per run (0: one job chooses its own from the machine's load; "
                             "several share the usable CPUs)")
    parser.add_argument("--device", default="auto", help="torch device of every run: auto, cpu, cuda, ...")
    parser.add_argument("--runs", type=Path, default=None,
                        help="run directories (checkpoints; not committed); default: runs/experiments/paper_grid/SCALE")
    parser.add_argument("--results-repo", type=Path, default=REPO,
                        help="the checkout that receives the result files, the section of docs/results.md and, "
                             "with --commit, the commits")
    parser.add_argument("--commit", action="store_true",
                        help="commit each run's result files as they are written, and the section, in --results-repo")
    parser.add_argument("--status", action="store_true", help="print where each run is, then exit")
    parser.add_argument("--report", action="store_true", help="rebuild the results section from the recorded runs")
    parser.add_argument("--print-commands", action="store_true", help="print one train command per run, then exit")
    parser.add_argument("--smoke", action="store_true",
                        help="a tiny budget (2 seeds) into runs/experiments/paper_grid/SCALE-smoke, results and "
                             "section there too (docs untouched)")
    return parser


def positive_beta(text: str) -> float:
    beta = float(text)
    if not beta > 0:
        raise argparse.ArgumentTypeError(f"beta {text}: must be positive (beta 0 is erm: --algos erm)")
    return beta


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
    args.results_repo = args.results_repo.resolve()
    args.runs = args.runs or REPO / "runs" / "experiments" / SECTION / args.scale
    if args.smoke:
        args.frames, args.eval_frames, args.eval_episodes = 200 * action_repeat(args.tasks[0]), 800, 1
        args.final_episodes, args.view_episodes, args.seeds, args.reps = 1, 1, args.seeds[:2], 200
        args.runs = args.runs.with_name(args.scale + "-smoke")
        args.results_repo, args.commit = args.runs, False  # its results and section stay in runs/
    if args.status:
        return status(args)
    if args.print_commands:
        return print_commands(args)
    if args.report:
        for task in args.tasks:
            with results_lock(args.results_repo):
                written = report(args, task)
                if args.commit and written:
                    commit(args.results_repo, written,
                           f"results: {task} at the {args.scale} scale, the section rebuilt")
        return 0
    runs = grid(args)
    stopped = threading.Event()  # a run stopped or failed: the queued ones must not start
    bar = tqdm(total=len(runs), desc="grid", unit="run")
    bar.update(sum(recorded(args, r) for r in runs))

    def one(run: Run) -> None:
        if stopped.is_set() or recorded(args, run):
            return
        with run_owned(run) as mine:
            pid = holder(run.path) if mine else None
            if not mine or pid is not None:  # another grid has it, or a train started by hand
                print(f"[{run.name}] trained or recorded now by another process"
                      f"{f' (train, pid {pid})' if pid is not None else ' (another grid)'}; left to it", flush=True)
            elif not recorded(args, run):  # (the other grid may have recorded it just before)
                train_and_record(run)

    def train_and_record(run: Run) -> None:
        try:
            log = None if args.jobs == 1 else args.runs / f"{task_label(run.task)}-{run.algo}-seed{run.seed}.log"
            with claimed_domain() as domain_id:  # free of this grid's other jobs and of other grids
                train(run, train_values(args, run.task), domain_id, log)
                files = record(args, run, domain_id)
            c0 = statistics.fmean(json.loads(files[0].read_text())["evaluation"]["returns"]["C0"])
            print(f"[{run.name}] recorded: final C0 return {c0:.1f} -> {files[0].parent}", flush=True)
            with results_lock(args.results_repo):  # the section follows every recorded run
                if run.beta is None:  # a beta variant is in the beta study, not in the task's section
                    files += report(args, run.task)
                if args.commit:
                    commit(args.results_repo, files, f"results: {run.task} {run.key} at the {args.scale} scale\n\n"
                           f"Final C0 return {c0:.1f} over {args.final_episodes} episodes; recorded by "
                           f"experiments/paper_grid.py at {commit_of(REPO)}; the section rebuilt.")
            bar.update(1)
        except BaseException:
            stopped.set()
            raise

    with ThreadPoolExecutor(max_workers=args.jobs) as pool:  # each run is its own train process
        jobs = [pool.submit(one, run) for run in runs]
        for job in jobs:
            job.result()
    bar.close()  # each recorded run rebuilt its task's section; --report rebuilds one by hand
    return 0


if __name__ == "__main__":
    sys.exit(main())
