"""experiments.code_equivalence: its comparison names what differs between two probes, and by how much."""

from __future__ import annotations

import numpy as np

from experiments import code_equivalence


def test_compare_reports_each_arrays_largest_difference_and_the_share_of_changed_pixels(tmp_path, capsys):
    images = np.zeros((2, 4, 4, 3), np.uint8)
    other = images.copy()
    other[1, 0, 0] = (0, 66, 0)  # one pixel of 16 in the second frame
    np.savez(tmp_path / "a.npz", images=images, rewards=np.array([1.0, 2.0]), init=np.zeros(3))
    np.savez(tmp_path / "b.npz", images=other, rewards=np.array([1.0, 2.5]), init=np.zeros(4))
    code_equivalence.compare(str(tmp_path / "a.npz"), str(tmp_path / "b.npz"))
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("images (2, 4, 4, 3): max |difference| 66,")
    assert lines[0].endswith("share of pixels that differ per frame: max 0.0625")
    assert lines[1] == "rewards (2,): max |difference| 0.5"
    assert lines[2] == "init: shapes differ, (3,) against (4,)"
