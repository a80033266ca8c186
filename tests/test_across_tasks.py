"""The aggregate over tasks comes from the committed runs alone, keeps each task's runs in their
stratum, pairs each algo with vibr by task and seed, and says plainly what the intervals say."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from experiments import across_tasks, paper_grid
from vibr_learner.evaluation import scores as ev

HARD, EASY = "cartpole_swingup", "finger_spin"  # vibr's C1-C4 about 0.22 on one, 0.8 on the other


def grid_args(repo: Path, *argv: str):
    args = paper_grid.build_parser().parse_args(["--results-repo", str(repo), "--runs", str(repo / "runs"), *argv])
    return args


def record(repo: Path, task: str, algo: str, seed: int, c0: float, shifted: float, beta: str | None = None) -> Path:
    """A run's result.json as the grid records it: C0 at ``c0``, C1-C4 at ``shifted`` (normalized);
    returns its folder."""
    args = grid_args(repo, "--tasks", task, "--seeds", str(seed), "--algos", algo, *(["--betas", beta] if beta else []))
    (run,) = [r for r in paper_grid.grid(args) if (r.beta is None) == (beta is None)]
    path = paper_grid.result_path(args, run)
    path.parent.mkdir(parents=True)
    returns = {d: [1000 * (c0 if d == "C0" else shifted)] * 3 for d in paper_grid.DOMAINS}
    path.write_text(json.dumps({"task": task, "algo": algo, "seed": seed, "scale": "cpu",
                                "settings": {"train": paper_grid.run_settings(args, run)},
                                "evaluation": {"returns": returns}}))
    return path.parent


def vibr(task: str, seed: int) -> tuple[float, float]:
    base = 0.25 if task == HARD else 0.85
    return base + 0.01 * seed, base - 0.05 + 0.01 * seed


def run(repo: Path) -> tuple[str, dict]:
    assert across_tasks.main(["--results-repo", str(repo), "--reps", "300"]) == 0
    text = (repo / "docs" / "results.md").read_text()
    return text, json.loads((repo / "docs" / "results" / "across_tasks" / "cpu" / "across_tasks.json").read_text())


def test_the_aggregate_pairs_by_task_and_seed_and_says_which_intervals_separate(tmp_path: Path) -> None:
    docs = tmp_path / "docs"
    docs.mkdir()
    (docs / "results.md").write_text("# Results\n\n<!-- task_pilot:cpu:begin -->\npilot\n<!-- task_pilot:cpu:end -->"
                                     "\n\nby hand\n")
    for task in (HARD, EASY):
        for seed in range(4):
            c0, shifted = vibr(task, seed)
            record(tmp_path, task, "vibr", seed, c0, shifted)
            record(tmp_path, task, "erm", seed, c0, shifted - 0.1)  # every pair 0.1 lower on C1-C4
            record(tmp_path, task, "drq", seed, *vibr(task, 3 - seed))  # vibr's scores, seeds reversed
    record(tmp_path, EASY, "vibr", 0, 0.1, 0.1, beta="10")  # the beta study's: not in the aggregate
    text, numbers = run(tmp_path)
    assert numbers["runs"]["vibr"] == {HARD: [0, 1, 2, 3], EASY: [0, 1, 2, 3]}
    assert numbers["common_tasks"] == [HARD, EASY]  # alphabetical
    # Stratified: every replicate keeps four hard and four easy runs, so the IQM (which pools
    # the top of the hard runs with the bottom of the easy ones) hardly moves; resampling the
    # eight runs as one pool would mix in replicates of mostly one task.
    est = numbers["summary"]["vibr"]["iqm"]["C1-C4"]
    assert est["high"] - est["low"] < 0.05
    pool = np.array([vibr(t, s)[1] for t in (HARD, EASY) for s in range(4)])
    rng = np.random.default_rng(0)
    mixed = [ev.iqm(pool[rng.integers(0, 8, 8)][:, None]) for _ in range(300)]
    assert np.percentile(mixed, 97.5) - np.percentile(mixed, 2.5) > 0.3
    erm = numbers["against_vibr"]["erm"]["difference"]["C1-C4 IQM"]
    assert np.allclose([erm["point"], erm["low"], erm["high"]], -0.1)  # the IQM of pairs each 0.1 apart
    drq = numbers["against_vibr"]["drq"]["difference"]["C1-C4 IQM"]
    assert drq["low"] < 0 < drq["high"] and abs(drq["point"]) < 1e-9
    section = text.split("<!-- across_tasks:cpu:begin -->")[1]
    assert "Every algo has runs on every task" in section
    assert ("vibr's C1-C4 IQM is above that of erm (the paired interval of the difference excludes 0); "
            "not separated from that of drq (the paired interval holds 0)") in section
    assert f"| {HARD} | 4 (seeds 0-3) | 4 (seeds 0-3) | 4 (seeds 0-3) |" in section
    assert (docs / "results" / "across_tasks" / "cpu" / "iqm.png").stat().st_size > 10_000

    for seed in (0, 1):  # an algo on one task only: every comparison is then over that task
        record(tmp_path, HARD, "fm", seed, *vibr(HARD, seed))
    text, numbers = run(tmp_path)
    assert text.count("<!-- across_tasks:cpu:begin -->") == 1 and text.count("<!-- across_tasks:cpu:end -->") == 1
    assert text.index("<!-- task_pilot:cpu:end -->") < text.index("<!-- across_tasks:cpu:begin -->")
    assert text.index("<!-- across_tasks:cpu:end -->") < text.index("by hand")  # after the pilot, in place
    assert numbers["common_tasks"] == [HARD] and numbers["runs"]["fm"] == {HARD: [0, 1]}
    assert numbers["against_vibr"]["erm"]["pairs"] == {HARD: 4} and numbers["against_vibr"]["fm"]["pairs"] == {HARD: 2}
    assert numbers["summary"]["vibr"]["iqm"]["C1-C4"] == est  # an algo's own row keeps all its tasks
    assert (f"fm only on {HARD}" in text and "the comparison with vibr is only over the tasks where all "
            f"compared algos have runs: {HARD}") in text
    assert "| fm | cartpole_swingup: 2 |" in text and "| 2 (seeds 0, 1) |" in text


def test_with_no_recorded_run_the_section_says_so(tmp_path: Path) -> None:
    (tmp_path / "docs").mkdir()
    assert across_tasks.main(["--results-repo", str(tmp_path)]) == 0
    assert "No run is recorded at the cpu scale yet" in (tmp_path / "docs" / "results.md").read_text()
