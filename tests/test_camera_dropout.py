"""The camera-dropout report: its modes meet the same episodes, so it compares them pairwise."""

from __future__ import annotations

import json
from pathlib import Path

from experiments import camera_dropout


def test_the_report_pairs_the_modes_by_episode_and_rebuilds_from_its_json(tmp_path: Path) -> None:
    # Episodes that differ a lot from each other but by exactly 10 between the ensemble and one
    # camera: the marginal intervals overlap, the paired one is a point.
    one = [0.0, 500.0, 100.0, 900.0]
    result = {"task": "finger_spin", "policy": "policy.pt", "episodes": 4, "seed": 0, "quality": "standard",
              "returns": {"C2": {"one camera": one, "three cameras": [r + 10 for r in one],
                                 "three, one lost": [r + 10 for r in one]}}}
    (tmp_path / "camera_dropout.json").write_text(json.dumps(result))
    assert camera_dropout.main(["--report", "--out", str(tmp_path)]) == 0
    table = (tmp_path / "camera_dropout.md").read_text()
    assert "| C2 | +10.0 [+10.0, +10.0] | +0.0 [+0.0, +0.0] |" in table
    assert "| C2 | 375.0 [" in table and "385.0 [" in table
    assert json.loads((tmp_path / "camera_dropout.json").read_text()) == result  # the episodes kept as they were
