"""The beta study reads erm, vibr at the task's beta and the --betas variants of one task from
their committed files, and says what the intervals and the variance term along training say."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from experiments import beta_study
from tests.test_across_tasks import record

TASK = "cartpole_swingup"  # table F: beta 1, the plain vibr run


def updates(run: Path, early: float, late: float, residuals: bool = True) -> None:
    """updates.csv over 5000 steps: Var / mean at ``early`` for the first 1000, ``late`` after."""
    header = "step,critic_loss" + (",residual_mean,residual_var" if residuals else "")
    rows = [f"{s},2.0" + (f",2.0,{2.0 * (early if s <= 1000 else late)}" if residuals else "")
            for s in range(25, 5001, 25)]
    (run / "updates.csv").write_text("\n".join([header, *rows]) + "\n")


def study(repo: Path) -> str:
    assert beta_study.main(["--task", TASK, "--results-repo", str(repo), "--reps", "200"]) == 0
    return (repo / "docs" / "results.md").read_text()


def test_the_study_tabulates_each_beta_and_says_what_its_intervals_and_variance_term_say(tmp_path: Path) -> None:
    docs = tmp_path / "docs"
    docs.mkdir()
    (docs / "results.md").write_text(f"# Results\n\n<!-- paper_grid:cpu:{TASK}:begin -->\ngrid\n"
                                     f"<!-- paper_grid:cpu:{TASK}:end -->\n\nby hand\n")
    for seed in (0, 1):
        updates(record(tmp_path, TASK, "erm", seed, 0.6 + 0.01 * seed, 0.30 + 0.01 * seed), 2.0, 1.0)
        updates(record(tmp_path, TASK, "vibr", seed, 0.5 + 0.01 * seed, 0.45 + 0.01 * seed), 1.0, 0.1,
                residuals=seed == 0)  # seed 1 logged before the residual terms
        updates(record(tmp_path, TASK, "vibr", seed, 0.55, 0.30 + 0.2 * seed, beta="0.1"), 1.0, 0.1)
    updates(record(tmp_path, TASK, "vibr", 0, 0.4, 0.35, beta="10"), 0.1, 0.01)  # seed 1 still to run
    record(tmp_path, TASK, "drq", 0, 0.9, 0.9)  # not in the study
    text = study(tmp_path)
    section = text.split(f"<!-- beta_study:cpu:{TASK}:begin -->")[1].split(f"<!-- beta_study:cpu:{TASK}:end -->")[0]
    assert text.index(f"<!-- paper_grid:cpu:{TASK}:end -->") < text.index("<!-- beta_study") < text.index("by hand")
    rows = [line for line in section.splitlines() if line.startswith("| β=")]
    assert [r.split(" | ")[0] for r in rows] == ["| β=0 (erm)", "| β=0.1", "| β=1 (table F)", "| β=10"]
    assert rows[1].startswith("| β=0.1 | 2 (vibr-beta0.1-seed0, vibr-beta0.1-seed1) | 0.550 [0.550, 0.550] |")
    assert "| 0.1 | 0.01 |" in rows[1] and rows[3].endswith("| 1 | 0.1 |")  # beta x Var/mean, early and late
    assert "Still to run: vibr-beta10-seed1." in section and "Runs with those columns: 6 of 7." in section
    assert "--tasks cartpole_swingup --algos erm --seeds 0 1 --betas 0.1 1 10 --commit" in section
    # beta 0.1's two runs are far apart: its interval overlaps both neighbours'; erm and beta 1 separate
    assert ("The C1-C4 IQM intervals put β=1 (table F) above β=0 (erm) and overlap for the other 2 pairs"
            in section)
    assert "No verdict for β=10: a single run" in section
    assert ("larger in the first fifth of training than in the last for every beta: its effect is mostly early"
            in section)
    out = docs / "results" / "beta_study" / "cpu" / TASK
    numbers = json.loads((out / "beta_study.json").read_text())
    assert [b["beta"] for b in numbers["betas"]] == [0.0, 0.1, 1.0, 10.0]
    assert numbers["betas"][2]["runs_with_residuals"] == 1 and numbers["betas"][0]["var_over_mean_early"] == (
        pytest.approx(2.0))
    for name in ("iqm_vs_beta.png", "variance_term.png"):
        assert (out / name).stat().st_size > 10_000
    assert study(tmp_path).count(f"<!-- beta_study:cpu:{TASK}:begin -->") == 1  # rewritten in place


def test_with_no_run_the_section_names_what_is_missing_and_the_command(tmp_path: Path, capsys) -> None:
    (tmp_path / "docs").mkdir()
    assert beta_study.main(["--task", "walker_walk", "--results-repo", str(tmp_path)]) == 0
    command = ("python -m experiments.paper_grid --scale cpu --tasks walker_walk --algos erm --seeds 0 1 "
               "--betas 0.1 1 5 10")
    assert command in capsys.readouterr().out  # walker's own beta 5 beside the study's
    text = (tmp_path / "docs" / "results.md").read_text()
    assert "No run of the study is recorded yet" in text and command in text
    assert "Still to run: erm-seed0, erm-seed1, vibr-beta0.1-seed0" in text and "vibr-seed1" in text
