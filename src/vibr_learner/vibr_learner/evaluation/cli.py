"""``evaluate``: the curriculum evaluation of trained policies, as deployed.

For each run directory (its ``policy.pt``) or exported policy file, N deterministic episodes in
each domain of the eval split, seen from the single camera the policy was trained for, in an
in-process ``vibr_sim.world.World``. Runs are grouped by algo (policy metadata); each algo gets
the IQM per domain and over C1-C4 and the generalization gap, with 95% stratified bootstrap
intervals. Writes ``episodes.json``, ``summary.json``, ``summary.md``, ``curriculum.png`` (the
paper's Figure 3a) and, for run directories with evaluations logged during training,
``sample_efficiency.png``. ``--merge`` adds the runs of an earlier evaluation with the same
settings, so that a new run joins a report without evaluating the old ones again (or after their
checkpoints are gone).

    ros_ws/run vibr_learner evaluate runs/a runs/b policy.pt --episodes 10 --out eval/
    ros_ws/run vibr_learner evaluate runs/c --episodes 10 --out eval/ --merge eval/episodes.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from collections import defaultdict
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
from tqdm import tqdm

from vibr_learner.evaluation import scores as ev
from vibr_learner.training.run_dir import EVAL_COLUMNS, CsvLog, write_text_atomic

ALL_DOMAINS = ("C0", "C1", "C2", "C3", "C4")
POLICY_FILE = "policy.pt"  # what a run directory exports (vibr_learner.training.run_dir.RunDir.policy_path)
EVAL_LOG = "eval.csv"  # a run directory's evaluations during training (vibr_learner.training.run_dir)


@dataclass
class RunResult:
    """One policy's episodes: where it came from, its metadata, its returns per domain."""

    source: str
    policy: str
    algo: str
    task: str
    step: int
    camera: int | str
    returns: dict[str, list[float]] = field(default_factory=dict)

    def mean_score(self, domain: str) -> float:
        """Mean normalized return over this run's episodes in ``domain``."""
        return float(np.mean(ev.normalized_returns(self.returns[domain])))


def policy_path(source: str | os.PathLike) -> Path:
    """The exported policy of a run directory, or the file itself."""
    path = Path(source)
    if path.is_dir():
        path = path / POLICY_FILE
        if not path.is_file():
            raise FileNotFoundError(f"{source} is a directory without {POLICY_FILE}: not a finished run")
    elif not path.is_file():
        raise FileNotFoundError(f"{source}: no such run directory or policy file")
    return path


def policy_camera(metadata: Mapping) -> int | str:
    """The camera of the observer the policy was exported for (camera 0 when it does not say)."""
    from vibr_sim.observers import ObserverSpec

    observer = metadata.get("observer")
    if isinstance(observer, Mapping):
        return observer.get("camera", 0)
    return ObserverSpec.parse(observer).camera if isinstance(observer, str) and observer else 0


def evaluate_policy(source: str, domains: Sequence[str], episodes: int, seed: int, quality: str,
                    background_dir: str | None, bar: tqdm, video_dir: Path | None = None) -> RunResult:
    """``episodes`` episodes per domain, each domain from a world with one eval-split observer of
    it; episode i has seed ``seed + i`` in every domain and for every policy, so policies meet
    the same episodes. With ``video_dir`` each domain's first episode is written there as
    ``<run>-<domain>.gif`` (``evaluation.video``)."""
    from vibr_learner.evaluation.video import EpisodeFilm
    from vibr_learner.training.export import load_policy
    from vibr_learner.training.rollout import run_episode
    from vibr_sim.observers import ObserverSpec
    from vibr_sim.world import World

    path = policy_path(source)
    policy = load_policy(path)
    meta = policy.metadata
    camera = policy_camera(meta)
    result = RunResult(source=str(source), policy=str(path), algo=str(meta.get("algo", "unknown")),
                       task=str(meta["task"]), step=int(meta.get("step", 0)), camera=camera)
    for domain in domains:  # one world per domain: one observer of it, as deployed
        observer = ObserverSpec(domain=domain, split="eval", camera=camera, seed=seed)
        returns = []
        with World(result.task, [observer], image_size=policy.image_size, quality=quality, seed=seed,
                   background_dir=background_dir) as world:
            for i in range(episodes):
                bar.set_postfix_str(f"{Path(source).name} {domain} ep {i}", refresh=False)
                film = EpisodeFilm() if video_dir is not None and i == 0 else None
                episode = run_episode(world, policy.act, policy.frame_stack, views=[0], reset_kwargs={"seed": seed + i},
                                      on_step=film)
                if film is not None:
                    film.write(video_dir / f"{video_name(source)}-{domain}.gif",
                               f"{result.algo} {result.task} {domain}", fps=1.0 / world.control_period_s)
                returns.append(episode.return_)
                bar.update(1)
        result.returns[domain] = returns
    return result


def video_name(source: str) -> str:
    """A file-name stem for a source: the run directory's name, or the policy file's stem."""
    path = Path(source)
    return (path.parent.name if path.name == POLICY_FILE else path.stem if path.suffix else path.name) or "policy"


MERGE_KEYS = ("episodes", "domains", "seed", "quality", "background_dir")  # what makes episodes comparable


def merged_runs(path: Path, settings: Mapping, sources: Sequence[str]) -> tuple[list[RunResult], dict]:
    """The runs of an earlier ``episodes.json`` that ``sources`` do not evaluate again, and its
    settings; a ValueError when it cannot be read or its episodes are not comparable."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        earlier, runs = data["settings"], data["runs"]
        differ = [k for k in MERGE_KEYS if earlier.get(k) != settings[k]]
        results = [RunResult(**run) for run in runs]
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise ValueError(f"--merge {path}: not an evaluation's episodes.json ({err})") from err
    if differ:
        raise ValueError(f"--merge {path}: its episodes differ in " + ", ".join(
            f"{k} ({earlier.get(k)!r}, here {settings[k]!r})" for k in differ))
    again = {Path(s).resolve() for s in sources}
    return [r for r in results if Path(r.source).resolve() not in again], earlier


def score_matrices(runs: Sequence[RunResult], domains: Sequence[str]) -> dict[str, dict[str, np.ndarray]]:
    """``{algo: {domain: [runs, tasks]}}`` of mean normalized returns, tasks sorted by name.

    rliable needs as many runs of an algo on each of its tasks; a ValueError says when not."""
    by_algo: dict[str, dict[str, list[RunResult]]] = defaultdict(lambda: defaultdict(list))
    for run in runs:
        by_algo[run.algo][run.task].append(run)
    matrices: dict[str, dict[str, np.ndarray]] = {}
    for algo, by_task in by_algo.items():
        counts = {task: len(r) for task, r in by_task.items()}
        if len(set(counts.values())) != 1:
            raise ValueError(f"algo {algo!r} has unequal runs per task {counts}: give every task as many runs")
        tasks = sorted(by_task)
        matrices[algo] = {d: np.array([[r.mean_score(d) for r in by_task[t]] for t in tasks]).T for d in domains}
    return matrices


def aligned_evaluations(schedules: Sequence[Sequence[int]]) -> tuple[list[int], list[list[int]]]:
    """The evaluations that every run made, paired across runs: (the step each is shown at, and
    per run the step of its own evaluation there).

    Runs evaluate on one schedule, but a run resumed by an older ``train`` evaluated at offsets
    from its resume step (2567, 5067, ... beside 2500, 5000, ...). Each run's evaluation nearest a
    point of the first run's schedule counts as that point if every run has one within half the
    shortest interval between two evaluations of a run; the point is shown at their median step."""
    if not schedules or not all(schedules):
        return [], [[] for _ in schedules]
    gaps = [b - a for s in schedules for a, b in zip(s, s[1:])]
    tolerance = min(gaps) / 2 if gaps else 0.0
    points, matched = [], [[] for _ in schedules]
    for step in schedules[0]:
        own = [min(s, key=lambda x: abs(x - step)) for s in schedules]
        if all(abs(x - step) < tolerance or x == step for x in own):
            points.append(int(np.median(own)))
            for run, x in zip(matched, own):
                run.append(x)
    return points, matched


def training_curves(runs: Sequence[RunResult]) -> dict[str, dict[str, tuple[np.ndarray, np.ndarray]]]:
    """Sample-efficiency data from the run directories' ``eval.csv``:
    ``{algo: {domain: (steps [P], scores [runs, tasks, P])}}`` over the evaluations every run of
    the algo made (mean normalized return per evaluation; `aligned_evaluations` pairs them)."""
    per_run: dict[str, dict[str, list[tuple[str, dict[int, float]]]]] = defaultdict(lambda: defaultdict(list))
    for run in runs:
        log = Path(run.source) / EVAL_LOG
        if not Path(run.source).is_dir() or not log.is_file():
            continue
        sums: dict[str, dict[int, list[float]]] = defaultdict(lambda: defaultdict(list))
        for row in CsvLog(log, EVAL_COLUMNS).rows():
            sums[row["domain"]][int(row["step"])].append(float(row["return"]))
        for domain, by_step in sums.items():
            means = {s: float(np.mean(ev.normalized_returns(v))) for s, v in by_step.items()}
            per_run[run.algo][domain].append((run.task, means))
    curves: dict[str, dict[str, tuple[np.ndarray, np.ndarray]]] = {}
    for algo, by_domain in per_run.items():
        for domain, entries in by_domain.items():
            steps, matched = aligned_evaluations([sorted(m) for _, m in entries])
            by_task: dict[str, list[list[float]]] = defaultdict(list)
            for (task, means), own in zip(entries, matched):
                by_task[task].append([means[s] for s in own])
            if not steps or len({len(v) for v in by_task.values()}) != 1:
                continue  # no common evaluations, or unequal runs per task: no stratified curve
            scores = np.array([by_task[t] for t in sorted(by_task)])  # [tasks, runs, P]
            curves.setdefault(algo, {})[domain] = (np.array(steps), scores.transpose(1, 0, 2))
    return curves


def write_report(out: Path, runs: Sequence[RunResult], domains: Sequence[str], settings: dict,
                 reps: int, seed: int) -> dict[str, Path]:
    """episodes.json, summary.json, summary.md, curriculum.png (+ sample_efficiency.png)."""
    matrices = score_matrices(runs, domains)
    summary = {algo: ev.curriculum_summary(m, reps=reps, seed=seed) for algo, m in matrices.items()}
    runs_per_algo = {algo: int(next(iter(m.values())).size) for algo, m in matrices.items()}
    paths = {"episodes": out / "episodes.json", "summary": out / "summary.json",
             "table": out / "summary.md", "curriculum": out / "curriculum.png"}
    episodes = {"settings": settings, "runs": [asdict(r) for r in runs]}
    write_text_atomic(paths["episodes"], json.dumps(episodes, indent=2))
    write_text_atomic(paths["summary"], json.dumps({"settings": settings, "runs_per_algo": runs_per_algo,
                                              "summary": ev.summary_to_dict(summary)}, indent=2))
    tasks = sorted({r.task for r in runs})
    counts = ", ".join(f"{a} ({n} run{'' if n == 1 else 's'})" for a, n in runs_per_algo.items())
    header = (f"Curriculum evaluation: {counts}; "
              f"tasks {', '.join(tasks)}; {settings['episodes']} episodes per domain, eval split, single camera; "
              f"seed {settings['seed']}, quality {settings['quality']}, {reps} bootstrap reps.\n\n")
    write_text_atomic(paths["table"], header + ev.summary_markdown(summary))
    ev.plot_curriculum(summary, paths["curriculum"], title=", ".join(tasks))
    curves = training_curves(runs)
    if curves:
        paths["sample_efficiency"] = ev.plot_sample_efficiency(curves, out / "sample_efficiency.png", reps=reps,
                                                               seed=seed, title=", ".join(tasks))
    return paths


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="evaluate", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("sources", nargs="+", metavar="RUN_OR_POLICY",
                        help="run directories (with policy.pt) or exported policy files")
    parser.add_argument("--episodes", type=int, default=10, help="episodes per domain and policy")
    parser.add_argument("--domains", nargs="+", default=list(ALL_DOMAINS), help="curriculum domains (C0 first)")
    parser.add_argument("--out", type=Path, default=Path("evaluation"), help="output folder")
    parser.add_argument("--seed", type=int, default=0, help="seed of the episodes and of the bootstrap")
    parser.add_argument("--quality", default="fast", choices=("fast", "standard"), help="rendering quality")
    parser.add_argument("--background-dir", default=None, help="DAVIS-style video folder (default: built-in set)")
    parser.add_argument("--reps", type=int, default=ev.DEFAULT_REPS, help="bootstrap replications")
    parser.add_argument("--threads", type=int, default=1,
                        help="torch CPU threads (0: torch's default); one by default: a batch-1 forward pass gains "
                             "nothing from a second, which slows it beside other work (benchmarks/beside.py). The "
                             "returns are reproducible for one thread count, and a different count can change them "
                             "(the float sums differ and the task is chaotic), so it is recorded")
    parser.add_argument("--video", action="store_true",
                        help="also write each domain's first episode as an animated GIF with its return on it, "
                             "under OUT/videos/<run>-<domain>.gif")
    parser.add_argument("--merge", type=Path, default=None, metavar="EPISODES_JSON",
                        help="an earlier evaluation's episodes.json with the same --episodes, --domains, --seed, "
                             "--quality and --background-dir: its runs that the sources do not replace join the "
                             "report, first, without being evaluated again")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.episodes < 1:
        build_parser().error("--episodes must be at least 1")
    if args.domains[0] != ev.REFERENCE_DOMAIN:
        build_parser().error(f"--domains must start with {ev.REFERENCE_DOMAIN}, the gap's reference")
    from vibr_sim.curriculum import get_domain

    for domain in args.domains:
        try:
            get_domain(domain)
        except ValueError as err:
            build_parser().error(str(err))
    try:
        for source in args.sources:
            policy_path(source)
    except FileNotFoundError as err:
        print(f"evaluate: {err}", file=sys.stderr)
        return 2
    settings = {"episodes": args.episodes, "domains": list(args.domains), "seed": args.seed, "quality": args.quality,
                "background_dir": args.background_dir, "reps": args.reps}
    kept: list[RunResult] = []
    if args.merge is not None:
        try:
            kept, earlier = merged_runs(args.merge, settings, args.sources)
        except ValueError as err:
            print(f"evaluate: {err}", file=sys.stderr)
            return 2
        settings["merged"] = {"from": str(args.merge), "runs": [r.source for r in kept], "settings": earlier}
    import torch

    if args.threads:
        torch.set_num_threads(args.threads)
    started = time.monotonic()
    total = len(args.sources) * len(args.domains) * args.episodes
    runs = []
    with tqdm(total=total, unit="episode", dynamic_ncols=True, desc="evaluate") as bar:
        for source in args.sources:
            runs.append(evaluate_policy(source, args.domains, args.episodes, args.seed, args.quality,
                                        args.background_dir, bar, args.out / "videos" if args.video else None))
    settings.update(threads=torch.get_num_threads(), machine=platform.node(), platform=platform.platform(),
                    wall_s=round(time.monotonic() - started, 1))
    try:
        paths = write_report(args.out, kept + runs, args.domains, settings, args.reps, args.seed)
    except ValueError as err:
        print(f"evaluate: {err}", file=sys.stderr)
        return 2
    print((args.out / "summary.md").read_text(encoding="utf-8"))
    print("wrote " + ", ".join(str(p) for p in paths.values()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
