"""The paper's beta study on one task: vibr at each beta beside erm (beta 0), the C1-C4 IQM and
the gap as functions of beta (the paper's "IQM as a function of beta"), and how large the
variance term is against the mean residual along training (the paper: its effect is mostly early).

The runs are the paper grid's: ``--betas`` variants (``vibr-beta0.1-seed0``), the plain vibr
runs at the task's beta of table F, and erm, each with its committed result.json and updates.csv
(the critic's ``residual_mean`` and ``residual_var``). This rebuilds the section
``beta_study:<scale>:<task>`` of docs/results.md and ``docs/results/beta_study/<scale>/<task>/``
(the two figures, a JSON of the table) from those files alone:

    source ros_ws/env.bash
    python -m experiments.paper_grid --tasks T --algos erm --seeds 0 1 --betas 0.1 1 10 --commit  # the runs
    python -m experiments.beta_study --task T [--scale cpu]                                       # this section
"""

from __future__ import annotations

import argparse
import csv
import json
import statistics
from itertools import combinations
from pathlib import Path
from typing import Any

import numpy as np

from experiments import paper_grid
from experiments.paper_grid import DOMAINS
from experiments.results_doc import REPO, update_section
from vibr_interface import task_label
from vibr_learner.evaluation import scores as ev
from vibr_learner.evaluation.scores import format_estimate as fmt
from vibr_learner.training.run_dir import write_text_atomic

SECTION = "beta_study"
BETAS = (0.1, 1.0, 10.0)  # the study's, with the task's own beta of table F beside them
SEEDS = (0, 1)
PHASE = 0.2  # "early" and "late": the first and the last fifth of training's updates


def study_betas(task: str) -> list[float]:
    return sorted({*BETAS, paper_grid.task_beta(task)})


def grid_command(scale: str, task: str) -> str:
    betas = " ".join(f"{b:g}" for b in study_betas(task))
    return (f"python -m experiments.paper_grid --scale {scale} --tasks {task} --algos erm "
            f"--seeds {' '.join(map(str, SEEDS))} --betas {betas} --commit")


def run_beta(result: dict[str, Any]) -> float | None:
    """The beta a recorded run of the task trained with: erm's 0, a variant's own, a plain vibr
    run's the task's; None for the other algos."""
    if result["algo"] == "erm":
        return 0.0
    if result["algo"] != "vibr":
        return None
    beta = paper_grid.variant_beta(result)
    return paper_grid.task_beta(result["task"]) if beta is None else beta


def residual_curve(run_dir: Path) -> dict[str, np.ndarray] | None:
    """The critic's mean residual and variance term along training (the run's updates.csv);
    None for a run recorded without them."""
    path = run_dir / paper_grid.UPDATES
    if not path.exists():
        return None
    with path.open(newline="", encoding="utf-8") as f:
        rows = [r for r in csv.DictReader(f) if r.get("residual_mean") and r.get("residual_var")]
    if not rows:
        return None
    return {k: np.array([float(r[k]) for r in rows]) for k in ("step", "residual_mean", "residual_var")}


def relative_variance(curve: dict[str, np.ndarray]) -> np.ndarray:
    """Var / mean of the K² residuals per logged row (the variance term's size at beta 1)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        return curve["residual_var"] / curve["residual_mean"]


def phases(curve: dict[str, np.ndarray]) -> tuple[float, float]:
    """Mean Var / mean over the first and over the last fifth of the run's updates."""
    ratio, steps = relative_variance(curve), curve["step"]
    early, late = steps <= steps[-1] * PHASE, steps >= steps[-1] * (1 - PHASE)
    return float(np.nanmean(ratio[early])), float(np.nanmean(ratio[late]))


def study_runs(args: argparse.Namespace) -> dict[float, list[dict[str, Any]]]:
    """The task's recorded runs of the study by beta (ascending), each with its scores and curve."""
    runs: dict[float, list[dict[str, Any]]] = {}
    for r in paper_grid.read_results(args, args.task):
        beta = run_beta(r)
        if beta is None:
            continue
        means = [statistics.fmean(r["evaluation"]["returns"][d]) for d in DOMAINS]
        runs.setdefault(beta, []).append({"seed": r["seed"], "key": r["dir"].name, "curve": residual_curve(r["dir"]),
                                          "scores": ev.normalized_returns(means)})
    return {b: sorted(runs[b], key=lambda r: r["seed"]) for b in sorted(runs)}


def label(beta: float, task: str) -> str:
    if beta == 0:
        return "β=0 (erm)"
    return f"β={beta:g}" + (" (table F)" if beta == paper_grid.task_beta(task) else "")


def summarize(runs: list[dict[str, Any]], reps: int) -> dict[str, dict[str, ev.Estimate]]:
    """IQM and gap of one beta's runs (one task: a [runs, 1] matrix per domain)."""
    matrix = np.stack([r["scores"] for r in runs])
    return ev.curriculum_summary({d: matrix[:, [i]] for i, d in enumerate(DOMAINS)}, reps=reps)


def missing_runs(args: argparse.Namespace, runs: dict[float, list[dict[str, Any]]]) -> list[str]:
    have = {r["key"] for rs in runs.values() for r in rs}
    task_beta = paper_grid.task_beta(args.task)
    wanted = [paper_grid.run_key("erm", s) for s in SEEDS]
    wanted += [paper_grid.run_key("vibr", s, None if b == task_beta else b)
               for b in study_betas(args.task) for s in SEEDS]
    return [k for k in wanted if k not in have]


def intervals_say(summaries: dict[float, dict], runs: dict[float, list], task: str) -> str:
    """Which pairs of betas the C1-C4 IQM and gap intervals separate, in words."""
    judged = [b for b in summaries if len(runs[b]) > 1]
    single = [label(b, task) for b in summaries if len(runs[b]) == 1]
    parts = []
    for metric, name in (("iqm", "C1-C4 IQM"), ("gap", "C1-C4 gap")):
        apart = []
        for a, b in combinations(judged, 2):
            x, y = summaries[a][metric][ev.AGGREGATE], summaries[b][metric][ev.AGGREGATE]
            if x.high < y.low or y.high < x.low:
                low, high = (a, b) if x.high < y.low else (b, a)
                apart.append(f"{label(high, task)} above {label(low, task)}")
        pairs = len(judged) * (len(judged) - 1) // 2
        rest = pairs - len(apart)
        if not pairs:
            parts.append(f"no {name} verdict: fewer than two betas with two runs")
        elif apart:
            parts.append(f"the {name} intervals put {', '.join(apart)}"
                         + (f" and overlap for the other {rest} pair{'s' * (rest > 1)}" if rest else ""))
        else:
            parts.append(f"the {name} intervals overlap for every pair of betas ({pairs}): they separate none")
    note = f" No verdict for {', '.join(single)}: a single run, whose interval is a point." if single else ""
    said = "; ".join(parts)
    return said[0].upper() + said[1:] + "." + note


def variance_says(rows: list[dict[str, Any]]) -> str:
    """Early against late, for the betas whose runs logged the residual terms."""
    logged = [r for r in rows if r["early"] is not None and r["beta"] > 0]
    if not logged:
        return ("No run of a positive beta has logged the residual terms yet (train logs `residual_mean` and "
                "`residual_var` since this study; runs recorded before lack them).")
    early = [r for r in logged if r["early"] > r["late"]]
    verdict = ("larger in the first fifth of training than in the last for every beta: its effect is mostly early"
               if len(early) == len(logged) else
               f"larger early than late for {len(early)} of the {len(logged)} betas with logged runs")
    return ("The variance term β·Var against the mean residual is " + verdict + " ("
            + "; ".join(f"{label(r['beta'], r['task'])}: {r['beta'] * r['early']:.3g} early, "
                        f"{r['beta'] * r['late']:.3g} late" for r in logged) + ").")


def plot_iqm(rows: list[dict[str, Any]], path: Path, task: str) -> Path:
    """C0 and C1-C4 IQM (left) and the C1-C4 gap (right) against beta, with interval bars."""
    plt = ev.pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    x = np.arange(len(rows))
    for ax, series in ((axes[0], (("C0", "iqm", "C0"), ("C1-C4", "iqm", ev.AGGREGATE))),
                       (axes[1], (("C1-C4", "gap", ev.AGGREGATE),))):
        for name, metric, domain in series:
            est = [r["summary"][metric][domain] for r in rows]
            point = np.array([e.point for e in est])
            err = np.array([[e.point - e.low for e in est], [e.high - e.point for e in est]])
            ax.errorbar(x, point, yerr=err, fmt="o-", capsize=3, label=name)
        ax.set_xticks(x, [label(r["beta"], task).removeprefix("β=") for r in rows], fontsize=8)
        ax.set_xlabel("β")
        ax.grid(axis="y", alpha=0.3)
        ax.legend(fontsize=8)
    axes[0].set_ylabel("IQM (normalized return)")
    axes[1].set_ylabel("generalization gap")
    axes[1].axhline(0.0, color="k", lw=0.8)
    fig.suptitle(f"{task}: IQM and gap as functions of β (95% bootstrap intervals over runs)")
    return ev.save_figure(fig, path)


def plot_variance(rows: list[dict[str, Any]], path: Path, task: str) -> Path:
    """Var / mean of the K² residuals (left) and the variance term β·Var / mean (right) along
    training, per beta: the mean over its runs."""
    plt = ev.pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for r in rows:
        curves = [c for c in r["curves"] if c is not None]
        if not curves:
            continue
        steps = curves[0]["step"]
        ratio = np.nanmean([np.interp(steps, c["step"], relative_variance(c)) for c in curves], axis=0)
        runs = f"{len(curves)} run{'s' * (len(curves) > 1)}"
        (line,) = axes[0].plot(steps, ratio, label=f"{label(r['beta'], task)} ({runs})")
        if r["beta"] > 0:
            axes[1].plot(steps, r["beta"] * ratio, color=line.get_color(), label=label(r["beta"], task))
    for ax, ylabel in ((axes[0], "Var / mean of the K² residuals"), (axes[1], "β · Var / mean residual")):
        ax.set_xlabel("agent steps")
        ax.set_ylabel(ylabel)
        ax.set_yscale("log")
        ax.grid(alpha=0.3)
        if ax.lines:
            ax.legend(fontsize=8)
    fig.suptitle(f"{task}: the variance term against the mean residual along training (updates.csv)")
    return ev.save_figure(fig, path)


def write(args: argparse.Namespace) -> list[Path]:
    docs = args.results_repo / "docs"
    task, scale = args.task, args.scale
    runs = study_runs(args)
    missing = missing_runs(args, runs)
    command = grid_command(scale, task)
    print(f"the study's runs: source ros_ws/env.bash && {command}", flush=True)
    key, after = f"{SECTION}:{scale}:{task}", f"{paper_grid.SECTION}:{scale}:{task}"
    this = f"`python -m experiments.beta_study --task {task} --scale {scale}`"
    still = f"Still to run: {', '.join(missing)}." if missing else "Every run of the study is recorded."
    head = f"## {task}: the β study at the {scale} scale (IQM and gap as functions of β)"
    if not runs:
        betas = ", ".join(f"{b:g}" for b in study_betas(task))
        body = (f"{head}\n\nNo run of the study is recorded yet: vibr at β ∈ {{{betas}}} and erm (β = 0), "
                f"seeds {', '.join(map(str, SEEDS))}. {still}\n\nThe runs: "
                f"`source ros_ws/env.bash && {command}`; this section: {this}.")
        return [update_section(key, body, docs / "results.md", after=after)]
    out = docs / "results" / SECTION / scale / task_label(task)
    rows = []
    for beta, rs in runs.items():
        curves = [r["curve"] for r in rs]
        split = [phases(c) for c in curves if c is not None]
        rows.append({"beta": beta, "task": task, "runs": [r["key"] for r in rs], "summary": summarize(rs, args.reps),
                     "curves": curves, "logged": len(split),
                     "early": statistics.fmean(e for e, _ in split) if split else None,
                     "late": statistics.fmean(v for _, v in split) if split else None})
    logged = sum(r["logged"] for r in rows)
    figures = [plot_iqm(rows, out / "iqm_vs_beta.png", task)]
    if logged:  # no run with the residual terms: no curve to draw
        figures.append(plot_variance(rows, out / "variance_term.png", task))
    numbers = out / "beta_study.json"
    write_text_atomic(numbers, json.dumps({
        "task": task, "scale": scale, "reps": args.reps, "missing": missing, "command": command,
        "betas": [{"beta": r["beta"], "runs": r["runs"],
                   **{m: {d: e.to_dict() for d, e in by.items()} for m, by in r["summary"].items()},
                   "runs_with_residuals": r["logged"], "var_over_mean_early": r["early"],
                   "var_over_mean_late": r["late"]} for r in rows]}, indent=1))

    def term(r: dict[str, Any], phase: str) -> str:
        return "" if r[phase] is None else f"{r['beta'] * r[phase]:.3g}"

    table = "\n".join(
        f"| {label(r['beta'], task)} | {len(r['runs'])} ({', '.join(r['runs'])}) | "
        f"{fmt(r['summary']['iqm']['C0'])} | {fmt(r['summary']['iqm'][ev.AGGREGATE])} | "
        f"{fmt(r['summary']['gap'][ev.AGGREGATE])} | {term(r, 'early')} | {term(r, 'late')} |" for r in rows)
    total = sum(len(r["runs"]) for r in rows)
    rel = out.relative_to(docs)
    variance_figure = f"![variance term along training]({rel}/variance_term.png)" if logged else ""
    body = f"""{head}

vibr at each β (the grid's `--betas` runs, and the plain vibr runs at the task's β of table F)
beside erm (β = 0: the same K² residuals, no variance term); everything else is the task's grid
at the {scale} scale. {still} The runs: `source ros_ws/env.bash && {command}`;
this section: {this}, from the committed `docs/results/{paper_grid.SECTION}/{scale}/{task}/runs/` alone.

| β | runs | C0 IQM | C1-C4 IQM [95% CI] | gap C1-C4 [95% CI] | β·Var/mean, first fifth | β·Var/mean, last fifth |
|---|---|---|---|---|---|---|
{table}

IQM of normalized return over the runs of each β (one task), 95% bootstrap intervals over runs
({args.reps} reps); gap 1 − IQM(C1-C4)/IQM(C0), paired over runs. Var/mean: the population variance
of the critic's K² residuals over their mean (`residual_var` / `residual_mean` of `updates.csv`,
means over the first and the last fifth of the updates, then over the runs); the variance term's
size in the loss is β times it. Runs with those columns: {logged} of {total}.

**What the intervals say.** {intervals_say({r['beta']: r['summary'] for r in rows}, runs, task)}
{variance_says(rows)}

![IQM and gap against beta]({rel}/iqm_vs_beta.png)
{variance_figure}
"""
    section = update_section(key, body, docs / "results.md", after=after)
    print(f"wrote {section} section {key} from {total} recorded run(s); {len(missing)} still to run", flush=True)
    return [*figures, numbers, section]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", required=True)
    parser.add_argument("--scale", default="cpu", choices=tuple(paper_grid.SCALES))
    parser.add_argument("--reps", type=int, default=ev.DEFAULT_REPS, help="bootstrap replications")
    parser.add_argument("--results-repo", type=Path, default=REPO, help="the checkout whose docs/ is read and rebuilt")
    args = parser.parse_args(argv)
    args.results_repo = args.results_repo.resolve()
    write(args)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
