"""Curriculum statistics in the paper's terms: normalized returns, the interquartile mean (IQM)
with 95% stratified bootstrap intervals (``rliable``), the generalization gap
``G(Ci) = 1 - IQM(Ci) / IQM(C0)``, and their plots.

Scores are arranged as rliable wants them: ``[num_runs, num_tasks]`` (one run is one seed of one
algo; its score on a task is its mean normalized return there), or ``[num_runs, num_tasks,
num_points]`` for curves over training. rliable's stratified bootstrap resamples runs within each
task (and within each point of a curve).
"""

from __future__ import annotations

import contextlib
import math
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable, Iterator, Mapping, Sequence

import numpy as np
import scipy.stats

with warnings.catch_warnings():  # arch (rliable's bootstrap) warns about optional numba on import
    warnings.simplefilter("ignore")
    from rliable import library as rly
    from rliable import metrics as rly_metrics

from vibr_learner.training.checkpoint import atomic_write

DMC_MAX_RETURN = 1000.0  # every DMC task's reward is in [0, 1] per step over 1000 steps
REFERENCE_DOMAIN = "C0"
AGGREGATE = "C1-C4"  # the aggregate over all the distracting domains
DEFAULT_REPS = 2000  # bootstrap replications; rliable's default 50 000 is slow for little gain


@dataclass(frozen=True)
class Estimate:
    """A point estimate with the bounds of its confidence interval."""

    point: float
    low: float
    high: float

    def to_dict(self) -> dict[str, float | None]:
        return {k: (None if math.isnan(v) else v) for k, v in asdict(self).items()}


def normalized_returns(returns: np.ndarray | Sequence[float]) -> np.ndarray:
    """DMC returns (out of 1000) as scores in [0, 1]."""
    return np.asarray(returns, dtype=np.float64) / DMC_MAX_RETURN


def iqm(scores: np.ndarray) -> float:
    """Mean of the middle 50% of all runs' scores over all tasks (25% trimmed on each side)."""
    return float(rly_metrics.aggregate_iqm(np.asarray(scores, dtype=np.float64)))


def gap(reference: np.ndarray, shifted: np.ndarray) -> float:
    """``1 - IQM(shifted) / IQM(reference)``; NaN when the reference IQM is zero."""
    ref = iqm(reference)
    return float("nan") if ref == 0.0 else 1.0 - iqm(shifted) / ref


@contextlib.contextmanager
def _seeded_global_rng(seed: int) -> Iterator[None]:
    """rliable's stratified bootstrap draws from numpy's global RNG; seed it, then restore it."""
    state = np.random.get_state()
    np.random.seed(seed)
    try:
        yield
    finally:
        np.random.set_state(state)


def _check_scores(scores: np.ndarray, name: str = "scores") -> np.ndarray:
    scores = np.asarray(scores, dtype=np.float64)
    if scores.ndim < 2 or scores.shape[0] == 0 or scores.shape[1] == 0:
        raise ValueError(f"{name} must be [num_runs >= 1, num_tasks >= 1, ...], got shape {scores.shape}")
    return scores


def iqm_estimate(scores: np.ndarray, reps: int = DEFAULT_REPS, confidence: float = 0.95,
                 seed: int = 0) -> Estimate:
    """IQM of ``scores [runs, tasks]`` with its stratified bootstrap interval."""
    scores = _check_scores(scores)
    with _seeded_global_rng(seed):
        points, intervals = rly.get_interval_estimates(
            {"x": scores}, lambda x: np.array([iqm(x)]), reps=reps, confidence_interval_size=confidence)
    return Estimate(float(points["x"][0]), float(intervals["x"][0, 0]), float(intervals["x"][1, 0]))


def gap_estimate(reference: np.ndarray, shifted: np.ndarray, reps: int = DEFAULT_REPS,
                 confidence: float = 0.95, seed: int = 0) -> Estimate:
    """Generalization gap with its interval, by a **paired** stratified bootstrap: C0 and Ci
    come from the same runs, so each replicate resamples runs within each task once and takes
    both matrices' rows from those runs (a run that does well on C0 and on Ci stays one run).

    ``reference`` is ``[runs, tasks]``; ``shifted`` is ``[runs, d * tasks]``: one or more
    shifted domains' matrices side by side (``curriculum_summary``'s aggregate), column j on
    task ``j % tasks``. Percentile interval, as rliable's."""
    reference, shifted = _check_scores(reference, "reference"), _check_scores(shifted, "shifted")
    runs, tasks = reference.shape
    if shifted.shape[0] != runs or shifted.shape[1] % tasks:
        raise ValueError(f"paired gap: shifted {shifted.shape} must be [runs={runs}, a multiple of tasks={tasks}]")
    draws = np.random.default_rng(seed).integers(0, runs, (reps, runs, tasks))  # run drawn per replicate and task
    ref = np.take_along_axis(np.broadcast_to(reference, (reps, runs, tasks)), draws, axis=1)
    paired = np.tile(draws, (1, 1, shifted.shape[1] // tasks))
    shf = np.take_along_axis(np.broadcast_to(shifted, (reps, *shifted.shape)), paired, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        gaps = np.array([gap(r, s) for r, s in zip(ref, shf)])
        point = gap(reference, shifted)
    tail = 100 * (1 - confidence) / 2
    if np.isnan(gaps).all():
        return Estimate(point, math.nan, math.nan)
    low, high = np.nanpercentile(gaps, [tail, 100 - tail])
    return Estimate(point, float(low), float(high))


def row_iqm(values: np.ndarray) -> np.ndarray:
    """The IQM of each row of ``values [R, N]`` (each row: one bootstrap replicate's scores), as
    ``iqm`` takes it of all scores at once."""
    return scipy.stats.trim_mean(np.asarray(values, dtype=np.float64), proportiontocut=0.25, axis=1)


def stratified_estimate(strata: Sequence[np.ndarray], statistic: Callable[[list[np.ndarray]], np.ndarray],
                        reps: int = DEFAULT_REPS, confidence: float = 0.95, seed: int = 0) -> Estimate:
    """A statistic of runs grouped by task, with its percentile interval from a stratified
    bootstrap that resamples whole runs within each task; unlike rliable's, the tasks may hold
    different numbers of runs (four seeds of one task, one of another).

    ``strata[t]`` is ``[runs of task t, ...]``: everything of one run (its domains, the run of
    another algo paired with it) in one row, so a replicate keeps it together, as
    ``gap_estimate`` pairs C0 with Ci. ``statistic`` maps the strata with a leading replicate
    axis (``[R, runs of task t, ...]`` each) to ``R`` values; the point is its value on the
    strata as they are. A task of one run adds no spread of its own."""
    if not strata or any(len(s) == 0 for s in strata):
        raise ValueError(f"every stratum needs a run; got sizes {[len(s) for s in strata]}")
    rng = np.random.default_rng(seed)
    arrays = [np.asarray(s, dtype=np.float64) for s in strata]
    draws = [s[rng.integers(0, len(s), (reps, len(s)))] for s in arrays]  # [R, n_t, ...] per task
    with np.errstate(divide="ignore", invalid="ignore"):
        values = np.asarray(statistic(draws), dtype=np.float64)
        point = float(np.asarray(statistic([s[None] for s in arrays]))[0])
    if np.isnan(values).all():
        return Estimate(point, math.nan, math.nan)
    tail = 100 * (1 - confidence) / 2
    low, high = np.nanpercentile(values, [tail, 100 - tail])
    return Estimate(point, float(low), float(high))


def iqm_curve(scores: np.ndarray, reps: int = DEFAULT_REPS, confidence: float = 0.95,
              seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """IQM at each point of ``scores [runs, tasks, points]`` with its interval: ``(iqm, low, high)``."""
    scores = _check_scores(scores)
    if scores.ndim != 3:
        raise ValueError(f"curve scores must be [runs, tasks, points], got shape {scores.shape}")

    def per_point(x: np.ndarray) -> np.ndarray:
        return np.array([iqm(x[:, :, j]) for j in range(x.shape[2])])

    with _seeded_global_rng(seed):
        points, intervals = rly.get_interval_estimates(
            {"x": scores}, per_point, reps=reps, confidence_interval_size=confidence)
    return points["x"], intervals["x"][0], intervals["x"][1]


def aggregate_name(shifted: Sequence[str]) -> str:
    """``C1-C4`` for the whole curriculum, else the domains joined by ``+`` (``C2+C4``)."""
    return AGGREGATE if list(shifted) == ["C1", "C2", "C3", "C4"] else "+".join(shifted)


def curriculum_summary(scores: Mapping[str, np.ndarray], reps: int = DEFAULT_REPS,
                       confidence: float = 0.95, seed: int = 0) -> dict[str, dict[str, Estimate]]:
    """IQM per domain and over C1-C4, and the gap of each non-reference domain and of C1-C4.

    ``scores`` maps a domain name (``C0`` must be one) to its ``[runs, tasks]`` matrix. With two
    or more other domains, their aggregate (``aggregate_name``) concatenates their tasks, so each
    (domain, task) is a stratum.
    Returns ``{"iqm": {domain: Estimate}, "gap": {domain: Estimate}}``.
    """
    if REFERENCE_DOMAIN not in scores:
        raise ValueError(f"the gap needs the reference domain {REFERENCE_DOMAIN}; got {sorted(scores)}")
    shifted = [d for d in scores if d != REFERENCE_DOMAIN]
    matrices = {d: _check_scores(scores[d], d) for d in scores}
    if len(shifted) > 1:
        matrices[aggregate_name(shifted)] = np.concatenate([matrices[d] for d in shifted], axis=1)
    reference = matrices[REFERENCE_DOMAIN]
    return {
        "iqm": {d: iqm_estimate(m, reps, confidence, seed) for d, m in matrices.items()},
        "gap": {d: gap_estimate(reference, m, reps, confidence, seed)
                for d, m in matrices.items() if d != REFERENCE_DOMAIN},
    }


def summary_to_dict(summary: Mapping[str, Mapping[str, Mapping[str, Estimate]]]) -> dict:
    """``{algo: {"iqm"|"gap": {domain: Estimate}}}`` as plain JSON-ready dicts (NaN -> None)."""
    return {algo: {metric: {d: e.to_dict() for d, e in by_domain.items()} for metric, by_domain in s.items()}
            for algo, s in summary.items()}


def format_estimate(e: Estimate, sign: str = "") -> str:
    """``point [low, high]`` to three decimals (``sign="+"``: signed, for differences)."""
    return "n/a" if math.isnan(e.point) else f"{e.point:{sign}.3f} [{e.low:{sign}.3f}, {e.high:{sign}.3f}]"


def separation(summary: Mapping[str, Mapping[str, Mapping[str, Estimate]]], algo: str, metric: str,
               domain: str) -> str:
    """One sentence per other algo: is ``algo``'s ``metric`` ("iqm" or "gap") on ``domain``
    higher than, lower than, or not separated from (overlapping intervals) the other's?"""
    mine = summary[algo][metric][domain]
    parts = []
    for other, s in summary.items():
        if other == algo or domain not in s[metric]:
            continue
        theirs = s[metric][domain]
        if mine.high < theirs.low:
            verdict = "lower than"
        elif mine.low > theirs.high:
            verdict = "higher than"
        else:
            verdict = "not separated from (overlapping intervals)"
        parts.append(f"{algo}'s {metric} on {domain} ({format_estimate(mine)}) is {verdict} {other}'s "
                     f"({format_estimate(theirs)})")
    return "; ".join(parts) + "." if parts else ""


def summary_markdown(summary: Mapping[str, Mapping[str, Mapping[str, Estimate]]]) -> str:
    """Two markdown tables (IQM, gap): one row per algo, one column per domain, ``point [low, high]``."""
    lines: list[str] = []
    for metric, title in (("iqm", "IQM of normalized return"),
                          ("gap", "Generalization gap 1 - IQM(Ci)/IQM(C0), paired over runs")):
        domains = list(dict.fromkeys(d for s in summary.values() for d in s[metric]))
        lines += [f"**{title}** (95% stratified bootstrap intervals)", "",
                  "| algo | " + " | ".join(domains) + " |", "|---" * (len(domains) + 1) + "|"]
        for algo, s in summary.items():
            cells = [format_estimate(s[metric][d]) if d in s[metric] else "" for d in domains]
            lines.append(f"| {algo} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def save_figure(fig, path: str | Path) -> Path:
    """Writes ``fig`` as PNG atomically and closes it."""
    import matplotlib.pyplot as plt

    try:
        with atomic_write(path) as f:
            fig.savefig(f, format="png", dpi=120, bbox_inches="tight")
    finally:
        plt.close(fig)
    return Path(path)


def pyplot():
    """matplotlib.pyplot on the file-only Agg backend (no display here)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_curriculum(summary: Mapping[str, Mapping[str, Mapping[str, Estimate]]], path: str | Path,
                    title: str = "") -> Path:
    """The paper's Figure 3a: IQM (left) and gap (right) per domain, one marker per algo with its
    interval bar."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    algos = list(summary)
    width = 0.8 / max(len(algos), 1)
    for ax, metric, label in ((axes[0], "iqm", "IQM (normalized return)"),
                              (axes[1], "gap", "generalization gap")):
        domains = list(dict.fromkeys(d for s in summary.values() for d in s[metric]))
        for i, algo in enumerate(algos):
            est = [summary[algo][metric].get(d, Estimate(*(float("nan"),) * 3)) for d in domains]
            x = np.arange(len(domains)) + (i - (len(algos) - 1) / 2) * width
            point = np.array([e.point for e in est])
            err = np.array([[e.point - e.low for e in est], [e.high - e.point for e in est]])
            ax.errorbar(x, point, yerr=err, fmt="o", capsize=3, label=algo)
        ax.set_xticks(np.arange(len(domains)), domains)
        ax.set_ylabel(label)
        ax.grid(axis="y", alpha=0.3)
        if metric == "gap":
            ax.axhline(0.0, color="k", lw=0.8)
    axes[0].legend(fontsize=8)
    if title:
        fig.suptitle(title)
    return save_figure(fig, path)


def plot_sample_efficiency(curves: Mapping[str, Mapping[str, tuple[np.ndarray, np.ndarray]]], path: str | Path,
                           reps: int = DEFAULT_REPS, seed: int = 0, title: str = "",
                           xlabel: str = "agent steps") -> Path:
    """IQM over training with its interval band, one panel per domain, one line per algo.

    ``curves[algo][domain] = (steps [P], scores [runs, tasks, P])``.
    """
    plt = pyplot()
    domains = sorted({d for c in curves.values() for d in c})
    fig, axes = plt.subplots(1, len(domains), figsize=(3.2 * len(domains), 3.0), squeeze=False)
    for ax, domain in zip(axes[0], domains):
        for algo, by_domain in curves.items():
            if domain not in by_domain:
                continue
            steps, scores = by_domain[domain]
            point, low, high = iqm_curve(scores, reps=reps, seed=seed)
            (line,) = ax.plot(steps, point, "o-", ms=3, label=algo)  # markers: a curve may be one point
            ax.fill_between(steps, low, high, color=line.get_color(), alpha=0.25)
        ax.set_title(domain)
        ax.set_xlabel(xlabel)
        ax.xaxis.set_major_formatter(lambda x, _: f"{x / 1000:g}k" if abs(x) >= 1000 else f"{x:g}")  # no overlap
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("IQM (normalized return)")
    if len(curves) > 4:  # many lines: the legend beside the panels, not over the curves
        axes[0][-1].legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.02, 1.0))
    else:
        axes[0][0].legend(fontsize=8)
    if title:
        fig.suptitle(title, y=1.03)
    return save_figure(fig, path)
