"""The pilot's figure reads each candidate's C0 curve from its committed eval.csv."""

import numpy as np

from experiments import cpu_pilot


def test_the_c0_curve_is_the_mean_c0_return_per_evaluation_normalized(tmp_path):
    path = tmp_path / "eval.csv"
    path.write_text("step,frames,domain,episode,return,length\n"
                    "1250,10000,C0,0,100,125\n1250,10000,C0,1,300,125\n1250,10000,C2,0,900,125\n"
                    "2500,20000,C0,0,500,125\n")
    frames, scores = cpu_pilot.c0_curve(path)
    assert frames.tolist() == [10_000, 20_000]
    assert scores.shape == (1, 1, 2) and np.allclose(scores[0, 0], [0.2, 0.5])  # C2 is not C0's


def test_the_state_curve_is_read_from_the_json_line_that_ends_the_log(tmp_path):
    path = tmp_path / "state.log"
    path.write_text('frames 10000 return 213.3\n{"curve": [{"frames": 10000, "return": 213.3}, '
                    '{"frames": 20000, "return": 724.5}]}\n')
    frames, scores = cpu_pilot.state_curve(path)
    assert frames.tolist() == [10_000, 20_000] and np.allclose(scores[0, 0], [0.2133, 0.7245])


def test_every_committed_candidate_file_is_found():
    files = {**cpu_pilot.CANDIDATES, **cpu_pilot.STATE_CONTROL}
    missing = [label for label, path in files.items() if not path.exists()]
    assert not missing, missing
