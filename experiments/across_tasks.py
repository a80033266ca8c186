"""The paper's aggregate over tasks: the IQM of normalized return over every recorded (task, run)
of each algo, per domain and over C1-C4, with 95% stratified bootstrap intervals (strata: the
tasks), the generalization gap, and each algo against vibr paired by task and seed.

Built from the runs the paper grid committed (``docs/results/paper_grid/<scale>/*/runs/``) and
nothing else: it rewrites the section ``across_tasks:<scale>`` of docs/results.md and writes
``docs/results/across_tasks/<scale>/`` (the figure and a JSON of the numbers):

    source ros_ws/env.bash
    python -m experiments.across_tasks [--scale cpu]
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from experiments import paper_grid
from experiments.paper_grid import DOMAINS
from experiments.results_doc import REPO, update_section
from vibr_learner.evaluation import scores as ev
from vibr_learner.evaluation.scores import format_estimate as fmt
from vibr_learner.training.run_dir import write_text_atomic

SECTION = "across_tasks"
REFERENCE = "vibr"
# The columns of a run's scores (C0..C4) each domain and the aggregate pool.
COLUMNS: dict[str, tuple[int, ...]] = {**{d: (i,) for i, d in enumerate(DOMAINS)},
                                       ev.AGGREGATE: tuple(range(1, len(DOMAINS)))}
Summary = dict[str, dict[str, ev.Estimate]]  # "iqm" | "gap" -> domain -> estimate
Scores = dict[str, dict[str, dict[int, np.ndarray]]]  # algo -> task -> seed -> score per domain


def recorded_scores(args: argparse.Namespace) -> Scores:
    """Each recorded run's score per domain (its mean normalized return over the final
    evaluation's episodes there), by algo, task and seed; the beta study's variants left out."""
    scores: Scores = {}
    for task in paper_grid.recorded_tasks(args):
        for r in paper_grid.load_results(args, task):
            means = [statistics.fmean(r["evaluation"]["returns"][d]) for d in DOMAINS]
            scores.setdefault(r["algo"], {}).setdefault(task, {})[r["seed"]] = ev.normalized_returns(means)
    return scores


def pooled(strata: Sequence[np.ndarray], columns: Sequence[int]) -> np.ndarray:
    """``[R, runs x columns]``: each replicate's scores on these domains, every task's runs side by side."""
    return np.concatenate([s[..., list(columns)].reshape(len(s), -1) for s in strata], axis=1)


def iqm_of(columns: Sequence[int]) -> Callable[[Sequence[np.ndarray]], np.ndarray]:
    return lambda strata: ev.row_iqm(pooled(strata, columns))


def gap_of(columns: Sequence[int]) -> Callable[[Sequence[np.ndarray]], np.ndarray]:
    """The paper's G = 1 - IQM(Ci) / IQM(C0), C0 and Ci from the same resampled runs."""
    return lambda strata: 1.0 - iqm_of(columns)(strata) / iqm_of(COLUMNS["C0"])(strata)


def difference(statistic: Callable[[Sequence[np.ndarray]], np.ndarray]) -> Callable[[Sequence[np.ndarray]], np.ndarray]:
    """The statistic of the algo minus vibr's, on strata of pairs ``[..., pairs, 2, domains]``."""
    return lambda strata: statistic([s[..., 0, :] for s in strata]) - statistic([s[..., 1, :] for s in strata])


def summarize(strata: Sequence[np.ndarray], reps: int) -> Summary:
    """IQM per domain and over C1-C4, and the gap of each, of runs ``[runs of a task, domains]`` per task."""
    return {"iqm": {name: ev.stratified_estimate(strata, iqm_of(c), reps) for name, c in COLUMNS.items()},
            "gap": {name: ev.stratified_estimate(strata, gap_of(c), reps) for name, c in COLUMNS.items()
                    if name != "C0"}}


def common_tasks(scores: Scores) -> list[str]:
    """The tasks where every algo has runs: the only ones a comparison of all of them may use."""
    tasks = [set(by_task) for by_task in scores.values()]
    return sorted(set.intersection(*tasks)) if tasks else []


def paired(scores: Scores, algo: str, tasks: Sequence[str]) -> dict[str, np.ndarray]:
    """Per task, the (algo, vibr) scores of the seeds both have: ``[pairs, 2, domains]``."""
    out = {}
    for task in tasks:
        seeds = sorted(set(scores[algo][task]) & set(scores[REFERENCE][task]))
        if seeds:
            out[task] = np.stack([np.stack([scores[algo][task][s], scores[REFERENCE][task][s]]) for s in seeds])
    return out


def compare(scores: Scores, algo: str, tasks: Sequence[str], reps: int) -> dict:
    """The algo against vibr over its (task, seed) pairs: each side's C1-C4 IQM and gap, and the
    paired differences (algo - vibr) of the C0 IQM, the C1-C4 IQM and the C1-C4 gap."""
    pairs = paired(scores, algo, tasks)
    if not pairs:
        return {"pairs": {}}
    strata = list(pairs.values())
    agg = COLUMNS[ev.AGGREGATE]

    def side(i: int) -> list[np.ndarray]:
        return [s[:, i] for s in strata]

    return {"pairs": {t: len(p) for t, p in pairs.items()},
            "iqm": {"algo": ev.stratified_estimate(side(0), iqm_of(agg), reps),
                    REFERENCE: ev.stratified_estimate(side(1), iqm_of(agg), reps)},
            "difference": {"C0 IQM": ev.stratified_estimate(strata, difference(iqm_of(COLUMNS["C0"])), reps),
                           "C1-C4 IQM": ev.stratified_estimate(strata, difference(iqm_of(agg)), reps),
                           "C1-C4 gap": ev.stratified_estimate(strata, difference(gap_of(agg)), reps)}}


def seeds_text(seeds: Sequence[int]) -> str:
    seeds = sorted(seeds)
    contiguous = len(seeds) > 2 and seeds == list(range(seeds[0], seeds[-1] + 1))
    return f"{seeds[0]}-{seeds[-1]}" if contiguous else ", ".join(map(str, seeds))


def runs_table(scores: Scores, tasks: Sequence[str]) -> str:
    algos = list(scores)
    rows = ["| task | " + " | ".join(algos) + " |", "|---" * (len(algos) + 1) + "|"]
    for task in tasks:
        cells = [f"{len(s)} (seed{'s' * (len(s) > 1)} {seeds_text(s)})" if (s := scores[a].get(task)) else "—"
                 for a in algos]
        rows.append(f"| {task} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


def verdict(algo: str, comparison: dict) -> tuple[str, str]:
    """(where the paired C1-C4 IQM interval puts vibr against the algo: above, below, overlap or
    none (no verdict), the sentence that says so for the IQMs and the gap)."""
    if not comparison["pairs"]:
        return "none", f"{algo}: no (task, seed) pair with vibr."
    if all(n == 1 for n in comparison["pairs"].values()):
        return "none", f"{algo}: one pair per task, whose interval is a point; no verdict."
    d = comparison["difference"]

    def reads(e: ev.Estimate, bigger: str, smaller: str) -> str:
        if e.low > 0:
            return f"separated, {algo}'s {bigger}"
        if e.high < 0:
            return f"separated, {algo}'s {smaller}"
        return "not separated (the interval holds 0)"

    side = "above" if d["C1-C4 IQM"].high < 0 else "below" if d["C1-C4 IQM"].low > 0 else "overlap"
    return side, (f"{algo} − vibr over {sum(comparison['pairs'].values())} pairs: C1-C4 IQM "
                  f"{fmt(d['C1-C4 IQM'], '+')}, {reads(d['C1-C4 IQM'], 'higher', 'lower')}; C1-C4 gap "
                  f"{fmt(d['C1-C4 gap'], '+')}, {reads(d['C1-C4 gap'], 'larger', 'smaller')}; C0 IQM "
                  f"{fmt(d['C0 IQM'], '+')}, {reads(d['C0 IQM'], 'higher', 'lower')}.")


def comparison_text(scores: Scores, comparisons: dict[str, dict], tasks: Sequence[str]) -> str:
    if REFERENCE not in scores:
        return "vibr is not recorded: no comparison."
    if not comparisons:
        return "No other algo is recorded: no comparison."
    rows = ["| algo | pairs (task: runs) | its C1-C4 IQM | vibr's C1-C4 IQM | C0 IQM difference "
            "| C1-C4 IQM difference | C1-C4 gap difference |", "|---|---|---|---|---|---|---|"]
    lines: list[str] = []
    sides: dict[str, list[str]] = {"above": [], "below": [], "overlap": [], "none": []}
    for algo, c in comparisons.items():
        side, line = verdict(algo, c)
        sides[side].append(algo)
        lines.append(f"- {line}")
        if not c["pairs"]:
            rows.append(f"| {algo} | none | | | | | |")
            continue
        d = c["difference"]
        pairs = ", ".join(f"{t}: {n}" for t, n in c["pairs"].items())
        rows.append(f"| {algo} | {pairs} | {fmt(c['iqm']['algo'])} | {fmt(c['iqm'][REFERENCE])} | "
                    f"{fmt(d['C0 IQM'], '+')} | {fmt(d['C1-C4 IQM'], '+')} | {fmt(d['C1-C4 gap'], '+')} |")
    reads = {"above": "above that of {} (the paired interval of the difference excludes 0)",
             "below": "below that of {} (the paired interval of the difference excludes 0)",
             "overlap": "not separated from that of {} (the paired interval holds 0)",
             "none": "without a verdict against {}"}
    summary = "vibr's C1-C4 IQM is " + "; ".join(reads[side].format(", ".join(algos))
                                                 for side, algos in sides.items() if algos)
    return (f"**Against vibr, paired by task and seed** (over {', '.join(tasks)} only, the tasks where all "
            "compared algos have runs; the same (task, seed) pairs on both sides; difference: algo − vibr, "
            "95% stratified bootstrap over the pairs):\n\n" + "\n".join(rows)
            + f"\n\n**Do the intervals separate?** Over {', '.join(tasks)}, {summary}.\n\n" + "\n".join(lines))


def write(args: argparse.Namespace) -> list[Path]:
    """The section, the figure and the JSON from the recorded runs; returns the files written."""
    docs = args.results_repo / "docs"
    scores = recorded_scores(args)
    tasks = sorted({t for by_task in scores.values() for t in by_task})
    out = docs / "results" / SECTION / args.scale
    command = f"`source ros_ws/env.bash && python -m experiments.across_tasks --scale {args.scale}`"
    if not scores:
        body = (f"## Across tasks ({args.scale} scale)\n\nNo run is recorded at the {args.scale} scale yet "
                f"(`docs/results/paper_grid/{args.scale}/*/runs/`). This section: {command}.")
        return [update_section(f"{SECTION}:{args.scale}", body, docs / "results.md", after=f"task_pilot:{args.scale}")]
    summaries = {a: summarize([np.stack(list(runs.values())) for runs in by_task.values()], args.reps)
                 for a, by_task in scores.items()}
    common = common_tasks(scores)
    comparisons = {a: compare(scores, a, common, args.reps) for a in scores if a != REFERENCE} \
        if REFERENCE in scores else {}
    counts = {a: (len(by_task), sum(map(len, by_task.values()))) for a, by_task in scores.items()}
    figure = ev.plot_curriculum({f"{a} ({t} task{'s' * (t > 1)}, {n} runs)": s for a, s in summaries.items()
                                 for t, n in [counts[a]]}, out / "iqm.png",
                                title=f"Across tasks, {args.scale} scale: each algo over its own tasks")
    numbers = out / "across_tasks.json"
    write_text_atomic(numbers, json.dumps({
        "scale": args.scale, "reps": args.reps, "domains": list(DOMAINS), "common_tasks": common,
        "runs": {a: {t: sorted(s) for t, s in by_task.items()} for a, by_task in scores.items()},
        "summary": ev.summary_to_dict(summaries),
        "against_vibr": {a: {"pairs": c["pairs"], **({} if not c["pairs"] else {
            "iqm": {k: e.to_dict() for k, e in c["iqm"].items()},
            "difference": {k: e.to_dict() for k, e in c["difference"].items()}})} for a, c in comparisons.items()},
        "sources": f"docs/results/paper_grid/{args.scale}/*/runs/*/result.json"}, indent=1))
    partial: dict[tuple[str, ...], list[str]] = {}  # the algos of each incomplete set of tasks
    for a, by_task in scores.items():
        if sorted(by_task) != tasks:
            partial.setdefault(tuple(sorted(by_task)), []).append(a)
    coverage = (f"Every algo has runs on every task ({', '.join(tasks)})." if not partial else
                "Not every algo has every task: " + "; ".join(f"{', '.join(a)} only on {', '.join(t)}"
                                                             for t, a in partial.items())
                + ". Each row of the two tables below is over that algo's own tasks, so rows of different tasks "
                  f"do not compare; the comparison with vibr is only over the tasks where all compared algos have "
                  f"runs: {', '.join(common) or 'none'}.")
    rel = out.relative_to(docs)
    body = f"""## Across tasks: every recorded run at the {args.scale} scale (the paper's aggregate)

Command: {command} (from the committed results under `docs/results/paper_grid/{args.scale}/*/runs/`
alone; the numbers: `docs/{rel}/across_tasks.json`). Runs that enter (runs and seeds per algo and
task; the beta study's variants are left out):

{runs_table(scores, tasks)}

A run's score in a domain: its mean normalized return (return / 1000) over the final evaluation's
episodes there. Each algo's IQM pools all its (task, run) scores, so a task with more runs weighs
more; 95% intervals by a stratified bootstrap that resamples whole runs within each task (a task
with one run adds no spread of its own), {args.reps} reps; gap: the paper's 1 − IQM(Ci)/IQM(C0),
C0 and Ci from the same resampled runs. {coverage}

{ev.summary_markdown(summaries)}
{comparison_text(scores, comparisons, common)}

![IQM and gap across tasks]({rel}/iqm.png)
"""
    section = update_section(f"{SECTION}:{args.scale}", body, docs / "results.md", after=f"task_pilot:{args.scale}")
    for a, s in summaries.items():
        print(f"{a:5s} {counts[a][0]} task(s), {counts[a][1]:2d} runs: C0 IQM {fmt(s['iqm']['C0'])}, C1-C4 IQM "
              f"{fmt(s['iqm'][ev.AGGREGATE])}, gap {fmt(s['gap'][ev.AGGREGATE])}")
    for a, c in comparisons.items():
        print(verdict(a, c)[1])
    print(f"wrote {section} section {SECTION}:{args.scale} from {sum(n for _, n in counts.values())} recorded "
          f"run(s) on {len(tasks)} task(s)", flush=True)
    return [figure, numbers, section]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scale", default="cpu", choices=tuple(paper_grid.SCALES))
    parser.add_argument("--reps", type=int, default=ev.DEFAULT_REPS, help="bootstrap replications")
    parser.add_argument("--results-repo", type=Path, default=REPO, help="the checkout whose docs/ is read and rebuilt")
    args = parser.parse_args(argv)
    args.results_repo = args.results_repo.resolve()
    args.algos = paper_grid.build_parser().get_default("algos")  # load_results orders the grid's algos first
    write(args)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
