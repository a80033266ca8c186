"""The task pilot's section is built from the committed runs alone and says which task learns."""

from __future__ import annotations

import json
from pathlib import Path

from experiments import task_pilot


def write_run(root: Path, task: str, algo: str, c0: list[float], final_c0: float,
              recorded: str = "2026-12-25T12:00:00+00:00") -> None:
    run = root / "cpu" / task / "runs" / f"{algo}-seed0"
    run.mkdir(parents=True)
    rows = ["step,frames,domain,episode,return,length"]
    for i, value in enumerate(c0):
        frames = 20_000 * (i + 1)
        rows += [f"{frames // 4},{frames},C0,{e},{value},250" for e in range(2)]
        rows += [f"{frames // 4},{frames},C2,{e},{value / 2},250" for e in range(2)]
    (run / "eval.csv").write_text("\n".join(rows) + "\n")
    returns = {d: [final_c0 - 10 * k] * 10 for k, d in enumerate(("C0", "C1", "C2", "C3", "C4"))}
    (run / "result.json").write_text(json.dumps({
        "task": task, "algo": algo, "seed": 0, "machine": "test machine", "commit": "abc", "recorded": recorded,
        "training": {"wall_s": 1800.0, "updates_per_s": 9.5, "frames": 100_000, "random_return": 1.0},
        "evaluation": {"returns": returns, "wall_s": 300.0}}))


def test_the_section_names_the_task_that_reaches_the_bar_and_lists_every_run(tmp_path: Path) -> None:
    docs = tmp_path / "docs"
    root = docs / "results" / "paper_grid"
    write_run(root, "finger_spin", "vibr", [300, 550, 700, 720, 730], 735.0)
    write_run(root, "ball_in_cup_catch", "drq", [200, 200, 390, 300, 310], 254.0, "2026-12-25T12:20:00+00:00")
    write_run(root, "reacher_easy", "vibr", [100, 100, 100, 100, 100], 101.0, "2026-12-25T09:00:00+00:00")
    (docs / "results.md").write_text("# Results\n")
    task_pilot.write(root, docs, "cpu")
    text = (docs / "results.md").read_text()
    assert "Final C0 of at least 600: finger_spin vibr (735 in 30 min)" in text
    assert "Highest final C0: finger_spin vibr, 735.0" in text
    assert "still to run: cartpole_swingup, walker_walk, cheetah_run" in text
    assert text.index("| ball_in_cup_catch | drq-seed0") < text.index("| finger_spin | vibr-seed0")  # pilot order
    assert "20k: 300, 40k: 550, 60k: 700" in text and "| 60k |" in text  # settled from 60k frames on
    assert (docs / "results" / "task_pilot" / "cpu" / "curves.png").stat().st_size > 10_000
    pilot = json.loads((docs / "results" / "task_pilot" / "cpu" / "pilot.json").read_text())
    # finger and ball_in_cup trained 20 of their 30 minutes at once; reacher three hours before
    assert {r["task"]: r["trained_beside"] for r in pilot} == {
        "ball_in_cup_catch": ["finger_spin vibr-seed0"], "finger_spin": ["ball_in_cup_catch drq-seed0"],
        "reacher_easy": []}
    assert "| 9.50 | ball_in_cup_catch drq-seed0 | test machine |" in text


def test_settled_is_where_the_curve_stays_near_its_last_value() -> None:
    assert task_pilot.settled([(1, 0.0), (2, 10.0)]) is None
    assert task_pilot.settled([(1, 0.0), (2, 500.0), (3, 900.0), (4, 910.0), (5, 905.0)]) == 3
    assert task_pilot.settled([(1, 900.0), (2, 100.0), (3, 500.0)]) == 3
