"""Which DCS task a 2-core CPU learns, how far and in how long: the task pilot's table.

The pilot is the paper grid at the ``cpu`` scale with vibr and drq, seed 0, on each task
(``PILOT_TASKS``; cartpole_swingup's runs come from its own grid). This rebuilds the section
``task_pilot:<scale>`` of docs/results.md and ``docs/results/task_pilot/<scale>/`` (the curves'
figure and a JSON of the table) from the runs the grid committed, nothing else:

    source ros_ws/env.bash
    python -m experiments.paper_grid --scale cpu --algos vibr drq --seeds 0 --commit \\
        --tasks ball_in_cup_catch finger_spin reacher_easy walker_walk cheetah_run   # the runs
    python -m experiments.task_pilot          # this section, from their committed files
"""

from __future__ import annotations

import argparse
import csv
import datetime
import json
import statistics
from collections import defaultdict
from pathlib import Path
from typing import Any

from experiments.paper_grid import DOMAINS, RESULT, SECTION
from experiments.results_doc import REPO, update_section
from vibr_learner.training.run_dir import write_text_atomic

PILOT_TASKS = ("cartpole_swingup", "ball_in_cup_catch", "finger_spin", "reacher_easy", "walker_walk", "cheetah_run")
PILOT_ALGOS = ("vibr", "drq")
PILOT_SEED = 0
LEARNS = 600.0  # the final C0 return the default `train` must reach (issue: "the bar is C0 >= 600")


def curve(eval_csv: Path) -> dict[str, list[tuple[int, float]]]:
    """Each domain's in-training evaluation: (frames, mean return) per evaluation."""
    by: dict[tuple[str, int], list[float]] = defaultdict(list)
    with eval_csv.open(newline="") as f:
        for row in csv.DictReader(f):
            by[row["domain"], int(row["frames"])].append(float(row["return"]))
    out: dict[str, list[tuple[int, float]]] = defaultdict(list)
    for (domain, frames), returns in sorted(by.items(), key=lambda kv: kv[0][1]):
        out[domain].append((frames, statistics.fmean(returns)))
    return dict(out)


def pilot_runs(results_root: Path, scale: str) -> list[dict[str, Any]]:
    """The pilot's recorded runs (task order, then algo), each with its curve and final means."""
    runs = []
    every = {p: json.loads(p.read_text(encoding="utf-8"))
             for p in sorted((results_root / scale).glob(f"*/runs/*/{RESULT}"))}
    for task in PILOT_TASKS:
        for algo in PILOT_ALGOS:
            path = results_root / scale / task / "runs" / f"{algo}-seed{PILOT_SEED}" / RESULT
            if path not in every:
                continue
            result = every[path]
            final = {d: statistics.fmean(result["evaluation"]["returns"][d]) for d in DOMAINS}
            runs.append({"task": task, "algo": algo, "dir": path.parent, "result": result, "final": final,
                         "curve": curve(path.parent / "eval.csv"),
                         "beside": trained_beside(result, list(every.values()))})
    return runs


def training_span(result: dict[str, Any]) -> tuple[float, float]:
    """When a recorded run's (last) training ran, in POSIX seconds: it ended when its final
    evaluation began, that evaluation's seconds before the result was recorded."""
    end = (datetime.datetime.fromisoformat(result["recorded"]).timestamp()
           - float(result.get("evaluation", {}).get("wall_s") or 0.0))
    return end - float(result["training"]["wall_s"]), end


def trained_beside(result: dict[str, Any], others: list[dict[str, Any]], share: float = 0.1) -> list[str]:
    """The other recorded runs whose training overlapped at least ``share`` of this one's: their
    minutes and updates/s are those of a machine shared with it."""
    start, end = training_span(result)
    names = []
    for other in others:
        if (other["task"], other["algo"], other["seed"]) == (result["task"], result["algo"], result["seed"]):
            continue
        o_start, o_end = training_span(other)
        if min(end, o_end) - max(start, o_start) >= share * (end - start):
            names.append(f"{other['task']} {other['algo']}-seed{other['seed']}")
    return names


def settled(points: list[tuple[int, float]], tolerance: float = 0.1) -> int | None:
    """The frames from which every later evaluation is within ``tolerance`` of the range of the
    whole curve of the last one (None for fewer than three evaluations)."""
    if len(points) < 3:
        return None
    values = [v for _, v in points]
    band = tolerance * max(max(values) - min(values), 1.0)
    last = values[-1]
    start = len(values) - 1
    while start > 0 and abs(values[start - 1] - last) <= band:
        start -= 1
    return points[start][0]


def plot_curves(runs: list[dict[str, Any]], path: Path) -> Path:
    """One panel per task: C0 (solid) and C2 (dashed) in-training evaluations of each algo."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = list(dict.fromkeys(r["task"] for r in runs))
    cols = min(3, len(tasks))
    rows = (len(tasks) + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.2 * rows), squeeze=False)
    colours = {"vibr": "tab:blue", "drq": "tab:orange"}
    for ax, task in zip(axes.flat, tasks):
        for r in (r for r in runs if r["task"] == task):
            for domain, style in (("C0", "-"), ("C2", "--")):
                points = r["curve"].get(domain, [])
                if points:
                    ax.plot([f / 1000 for f, _ in points], [v for _, v in points], style, marker=".",
                            color=colours.get(r["algo"]), label=f"{r['algo']} {domain}")
        ax.axhline(LEARNS, color="grey", lw=0.6, ls=":")
        ax.set_title(task, fontsize=10)
        ax.set_xlabel("frames (thousands)")
        ax.set_ylabel("return")
        ax.set_ylim(0, 1000)
        ax.legend(fontsize=7)
    for ax in list(axes.flat)[len(tasks):]:
        ax.axis("off")
    fig.suptitle("Task pilot at the cpu scale: in-training evaluations (5 episodes each), seed 0", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def table(runs: list[dict[str, Any]]) -> str:
    rows = ["| task | run | C0 along training (frames: return) | C2 along training | final C0 | C1 | C2 | C3 | C4 "
            "| random | C0 settled from | training (min) | updates/s | trained beside | machine |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in runs:
        t = r["result"]["training"]
        along = {d: ", ".join(f"{f // 1000}k: {v:.0f}" for f, v in r["curve"].get(d, [])) for d in ("C0", "C2")}
        since = settled(r["curve"].get("C0", []))
        random_return = "" if t.get("random_return") is None else f"{t['random_return']:.1f}"
        rows.append(f"| {r['task']} | {r['algo']}-seed{PILOT_SEED} | {along['C0']} | {along['C2']} | "
                    + " | ".join(f"{r['final'][d]:.1f}" for d in DOMAINS)
                    + f" | {random_return} | {'' if since is None else f'{since // 1000}k'} | "
                      f"{t['wall_s'] / 60:.1f} | {t['updates_per_s']:.2f} | {', '.join(r['beside']) or '-'} | "
                      f"{r['result']['machine']} |")
    return "\n".join(rows)


def findings(runs: list[dict[str, Any]]) -> str:
    """What a user asks first: which task learns, how far, in how long."""
    if not runs:
        return "No pilot run is recorded yet."
    best = max(runs, key=lambda r: r["final"]["C0"])
    reached = [r for r in runs if r["final"]["C0"] >= LEARNS]
    tasks = list(dict.fromkeys(r["task"] for r in runs))
    missing = [t for t in PILOT_TASKS if t not in tasks]
    lines = [f"Recorded: {len(runs)} run(s) on {', '.join(tasks)}"
             + (f"; still to run: {', '.join(missing)}." if missing else ".")]
    if reached:
        lines.append("Final C0 of at least " + f"{LEARNS:.0f}: " + ", ".join(
            f"{r['task']} {r['algo']} ({r['final']['C0']:.0f} in {r['result']['training']['wall_s'] / 60:.0f} min)"
            for r in reached) + ".")
    else:
        lines.append(f"No recorded run reaches a final C0 of {LEARNS:.0f} yet.")
    lines.append(f"Highest final C0: {best['task']} {best['algo']}, {best['final']['C0']:.1f} (C2 "
                 f"{best['final']['C2']:.1f}) after {best['result']['training']['frames']:,} frames in "
                 f"{best['result']['training']['wall_s'] / 60:.1f} min on {best['result']['machine']}.")
    return " ".join(lines)


def write(results_root: Path, docs: Path, scale: str) -> list[Path]:
    runs = pilot_runs(results_root, scale)
    out = docs / "results" / "task_pilot" / scale
    figure = plot_curves(runs, out / "curves.png") if runs else None
    summary = out / "pilot.json"
    out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(summary, json.dumps([{
        "task": r["task"], "run": f"{r['algo']}-seed{PILOT_SEED}",
        "final": {d: round(v, 1) for d, v in r["final"].items()},
        "curve": r["curve"], "minutes": round(r["result"]["training"]["wall_s"] / 60, 1),
        "updates_per_s": r["result"]["training"]["updates_per_s"], "frames": r["result"]["training"]["frames"],
        "machine": r["result"]["machine"], "commit": r["result"]["commit"], "trained_beside": r["beside"],
        "source": str(r["dir"].relative_to(docs.parent))} for r in runs], indent=1))
    rel = out.relative_to(docs)
    body = f"""## Which task learns on a CPU: the task pilot ({scale} scale)

{findings(runs)}

Each task's runs: vibr (the task's β from the paper's table F) and drq, seed 0, K = 2 observers
(C0 + C2, train split), 100k frames (agent steps: 100k / the task's action repeat, so 50 000 updates
on finger_spin and walker_walk, 25 000 on ball_in_cup_catch, reacher_easy and cheetah_run, 12 500
on cartpole_swingup), the `cpu` scale of the comparison below. Final C0-C4: `evaluate`, eval
split, camera 0, 10 episodes per domain; along training: 5 episodes per evaluation. "C0 settled
from": the frames from which every later evaluation stays within a tenth of the curve's range of
the last one. Minutes: the training's last start to its end (nice 19; the machine is named per
run); "trained beside": the recorded runs that trained at the same time for at least a tenth of
it (two grids side by side), whose minutes and updates/s are those of a shared machine (two at
once on the Zen 5 VM: 4.9 and 5.0 steps/s, against 7.3 and 8.6 for such runs alone). Files:
`docs/results/paper_grid/{scale}/<task>/runs/`.

Command: `source ros_ws/env.bash && python -m experiments.paper_grid --scale {scale} --algos vibr drq
--seeds 0 --tasks ball_in_cup_catch finger_spin reacher_easy walker_walk cheetah_run --commit`;
this section: `python -m experiments.task_pilot`.

{table(runs)}

{f'![pilot curves]({rel}/curves.png)' if figure else ''}
"""
    section = update_section(f"task_pilot:{scale}", body, docs / "results.md")
    print(f"wrote {section} section task_pilot:{scale} from {len(runs)} recorded run(s)")
    return [p for p in (figure, summary, section) if p is not None]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scale", default="cpu")
    parser.add_argument("--results-repo", type=Path, default=REPO, help="the checkout whose docs/ is rebuilt")
    args = parser.parse_args(argv)
    docs = args.results_repo.resolve() / "docs"
    write(docs / "results" / SECTION, docs, args.scale)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
