"""Speed of ``train``, ``evaluate`` and the policy node on a machine that is doing something else.

Each workload runs quiet and beside N busy single-threaded processes (``python -c 'while True:
pass'``), each started with ``setsid`` as another terminal's job would be (its own session, so
its own autogroup under Linux's autogroup scheduling), at nice 0 and at nice 19, started and
ended by this script. Conditions alternate within a round, and ``--repeats`` rounds run, so a
figure and its quiet reference come from one sitting; ratios are against that quiet figure.

- ``train``: the installed ``train`` over ROS (its own simulator) with ``train_loop.py``'s
  ``train`` regime (the ``cpu`` preset's batch and scale, 600 steps, 400 updates); updates/s
  and steps/s of its loop. ``train-base`` is the same with the behaviour before the thread
  governor: ``--threads`` = the usable CPUs and libgomp's default spin (``GOMP_SPINCOUNT=300000``),
  quiet only unless ``--base-beside`` (beside one busy process an update of it takes ~30x longer).
- ``evaluate``: the installed ``evaluate`` on that run's policy, C0 and C2; episodes/s of its
  evaluation (its own ``wall_s``, not the start-up).
- ``policy``: ``policy_latency.py`` (the policy node over DDS, 84x84 and 640x480); p50/p99 ms of
  the round trip, and inside the node (image received to action published); at its default
  ``realtime_priority`` (SCHED_FIFO where permitted), and ``policy-normal`` at normal priority.

Prints a table and, last, one JSON line.

    source ros_ws/env.bash && python benchmarks/beside.py [--beside 1 2] [--workloads train evaluate policy]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path

from train_loop import REGIMES, run_ros, settings  # noqa: I001  (a script beside this one)
from vibr_interface.dds import free_domain_id
from vibr_learner.cpu_threads import cpu_model, usable_cpus

REPO = Path(__file__).resolve().parents[1]
EVALUATE = REPO / "ros_ws" / "install" / "vibr_learner" / "lib" / "vibr_learner" / "evaluate"
WORKLOADS = ("train", "train-base", "evaluate", "policy", "policy-normal")
BUSY = "while True: pass"


@contextlib.contextmanager
def busy_neighbours(count: int, niceness: int) -> Iterator[list[int]]:
    """``count`` busy processes, each its own session (``setsid``) at ``niceness``; ended on exit."""
    procs = [subprocess.Popen(["setsid", "nice", "-n", str(niceness), sys.executable, "-c", BUSY],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL) for _ in range(count)]
    try:
        yield [p.pid for p in procs]
    finally:
        for p in procs:
            p.kill()
        for p in procs:
            p.wait()


def run_train(args: argparse.Namespace, out: Path, base: bool) -> dict[str, float]:
    values = settings(args, "train")
    env = None
    if base:
        values = {**values, "threads": usable_cpus()}
        env = {"GOMP_SPINCOUNT": "300000"}
    with patched_environ(env):
        summary = run_ros(values, out)
    return {"updates_per_s": summary["updates_per_s"], "steps_per_s": summary["steps_per_s"],
            "threads": summary.get("threads"), "thread_switches": summary.get("thread_switches")}


@contextlib.contextmanager
def patched_environ(values: dict[str, str] | None) -> Iterator[None]:
    saved = dict(os.environ)
    os.environ.update(values or {})
    try:
        yield
    finally:
        os.environ.clear()
        os.environ.update(saved)


def run_evaluate(args: argparse.Namespace, run: Path, out: Path) -> dict[str, float]:
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_DOMAIN_ID=str(free_domain_id()))
    cmd = [str(EVALUATE), str(run), "--episodes", str(args.eval_episodes), "--domains", "C0", "C2",
           "--out", str(out), "--reps", "100"]
    subprocess.run(cmd, env=env, check=True, capture_output=True, text=True, timeout=1800)
    data = json.loads((out / "episodes.json").read_text())
    episodes = 2 * args.eval_episodes
    return {"episodes_per_s": round(episodes / data["settings"]["wall_s"], 4), "threads": data["settings"]["threads"]}


def run_policy(args: argparse.Namespace, priority: int) -> dict[str, float]:
    cmd = [sys.executable, str(REPO / "benchmarks" / "policy_latency.py"), "--images", str(args.images),
           "--realtime-priority", str(priority)]
    proc = subprocess.run(cmd, check=True, capture_output=True, text=True, timeout=1800)
    data = json.loads(proc.stdout.strip().splitlines()[-1])
    return {k: data[k] for k in ("p50_ms_84", "p99_ms_84", "node_p50_ms_84", "node_p99_ms_84", "p50_ms_640",
                                 "p99_ms_640") if k in data}


# The figure each workload is judged by, and whether higher is better.
HEADLINE = {"train": ("updates_per_s", True), "train-base": ("updates_per_s", True),
            "evaluate": ("episodes_per_s", True), "policy": ("p99_ms_84", False),
            "policy-normal": ("p99_ms_84", False)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--beside", nargs="+", type=int, default=[1, 2], help="busy processes beside the workload")
    parser.add_argument("--nice", nargs="+", type=int, default=[0, 19], help="the busy processes' niceness")
    parser.add_argument("--workloads", nargs="+", default=list(WORKLOADS), choices=WORKLOADS)
    parser.add_argument("--repeats", type=int, default=2, help="rounds of all conditions; the best of each counts")
    parser.add_argument("--base-beside", action="store_true", help="train-base beside the busy processes too")
    parser.add_argument("--eval-episodes", type=int, default=5, help="episodes per domain of evaluate")
    parser.add_argument("--images", type=int, default=300, help="timed images per size of the policy latency")
    parser.add_argument("--task", default="cartpole_swingup")
    parser.add_argument("--image-size", type=int, default=0)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    conditions = [("quiet", 0, 0)] + [(f"beside {n} (nice {k})", n, k) for k in args.nice for n in args.beside]
    results: dict[str, dict[str, list[dict]]] = {w: {} for w in args.workloads}
    with tempfile.TemporaryDirectory(prefix="beside_") as tmp:
        policy_run = None
        if "evaluate" in args.workloads:  # a trained run to evaluate: the quiet train regime's
            policy_run = Path(tmp) / "policy-run"
            run_ros(settings(args, "train"), policy_run)
        for round_ in range(args.repeats):
            for workload in args.workloads:
                for i, (label, count, niceness) in enumerate(conditions):
                    if workload == "train-base" and count and not args.base_beside:
                        continue
                    out = Path(tmp) / f"{workload}-{round_}-{i}"
                    with busy_neighbours(count, niceness):
                        if workload.startswith("train"):
                            figures = run_train(args, out, base=workload == "train-base")
                        elif workload == "evaluate":
                            figures = run_evaluate(args, policy_run, out)
                        else:
                            figures = run_policy(args, 0 if workload == "policy-normal" else 50)
                    results[workload].setdefault(label, []).append(figures)
                    print(f"  {workload} {label}: {figures}", file=sys.stderr, flush=True)
    summary: dict[str, object] = {}
    print(f"{'workload':<12}{'condition':<22}{'figure':<16}{'value':>10}{'x quiet':>9}")
    for workload, by_condition in results.items():
        key, higher = HEADLINE[workload]
        best = {label: (max if higher else min)(runs, key=lambda r: r[key]) for label, runs in by_condition.items()}
        quiet = best["quiet"][key]
        for label, figures in best.items():
            ratio = figures[key] / quiet if higher else quiet / figures[key]
            print(f"{workload:<12}{label:<22}{key:<16}{figures[key]:>10.3f}{ratio:>9.3f}")
            summary[f"{workload}|{label}"] = {**figures, "x_quiet": round(ratio, 4)}
    if "train" in results and "train-base" in results:
        ratio = best_of(results["train"]["quiet"], "updates_per_s") / best_of(results["train-base"]["quiet"],
                                                                                "updates_per_s")
        print(f"train quiet / train-base quiet: {ratio:.3f} (the bar: >= 0.97)")
        summary["train_quiet_x_base"] = round(ratio, 4)
    print("the bars (2 cores): train >= 0.45 x quiet beside 1, >= 0.3 beside 2 (nice 0); evaluate the same; "
          "policy p99 within 2 x quiet ('x quiet' is quiet/p99 there, so >= 0.5)")
    summary["machine"] = {"cpu": cpu_model(), "cpus": os.cpu_count(), "usable_cpus": usable_cpus(),
                          "load_average": list(os.getloadavg())}
    summary["settings"] = {"train": {k: v for k, v in REGIMES["train"].items()}, "task": args.task,
                           "eval_episodes_per_domain": args.eval_episodes, "policy_images": args.images,
                           "repeats": args.repeats}
    print(json.dumps(summary))
    return 0


def best_of(runs: list[dict], key: str) -> float:
    return max(r[key] for r in runs)


if __name__ == "__main__":
    sys.exit(main())
