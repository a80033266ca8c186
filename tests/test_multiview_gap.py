"""The multi-view experiment: its observers show one state with different nuisances, its agent
learns the task with each critic objective, and its report has the gaps with intervals."""

from __future__ import annotations

import json

import numpy as np
import pytest

from experiments import multiview_gap as mg


def test_observers_show_the_same_state_with_their_own_nuisance():
    rng = np.random.default_rng(0)
    state = mg.PointMass.reset(3, rng)
    clean = mg.Observers(3, "C0", "train", rng).observe(state) @ mg.Observers.CAMERA
    # C0: the rotated state and nothing else, so the state is read back exactly.
    np.testing.assert_allclose(clean[:, :mg.STATE_DIM], state, atol=1e-12)
    np.testing.assert_allclose(clean[:, mg.STATE_DIM:], 0.0, atol=1e-12)
    a, b = mg.Observers(3, "C2", "eval", rng), mg.Observers(3, "C2", "eval", rng)
    view_a, view_b = a.observe(state), b.observe(state)
    assert not np.allclose(view_a, view_b)  # two observers of one domain differ ...
    np.testing.assert_allclose((view_a @ mg.Observers.CAMERA)[:, :mg.STATE_DIM], state, atol=1e-12)  # ... in nuisance
    before = a.observe(state)
    a.advance()
    assert not np.allclose(before, a.observe(state))  # the nuisance moves every step


def test_domains_play_nested_videos_from_disjoint_pools():
    train, evaluation = mg.video_pool("train"), mg.video_pool("eval")
    np.testing.assert_array_equal(train, mg.video_pool("train"))  # fixed, like a data set
    assert not np.isclose(train[:, None], evaluation[None]).all(axis=(2, 3)).any()
    c4 = mg.Observers(5000, "C4", "eval", np.random.default_rng(0))
    c1 = mg.Observers(5000, "C1", "eval", np.random.default_rng(0))
    played = {tuple(np.round(m, 12).ravel()) for m in c1.mixing}
    assert played == {tuple(np.round(m, 12).ravel()) for m in evaluation[:2]}  # C1: the pool's first 2
    assert len({tuple(np.round(m, 12).ravel()) for m in c4.mixing}) == 50
    zero = np.zeros((5000, mg.STATE_DIM))
    assert np.std(c4.observe(zero)) / np.std(c1.observe(zero)) == pytest.approx(3.0 / 0.5, rel=0.1)


def test_point_mass_reward_in_unit_interval_and_highest_at_origin():
    state, reward = mg.PointMass.step(np.array([[0.1, -0.1], [1.0, 1.0]]), np.array([[-1.0, 1.0], [1.0, 1.0]]))
    np.testing.assert_allclose(state, [[-0.05, 0.05], [1.0, 1.0]])
    assert reward[0] == pytest.approx(1 - np.hypot(0.05, 0.05) / np.sqrt(2)) and reward[1] == pytest.approx(0.0)


@pytest.mark.parametrize("algo", mg.ALGOS)
def test_each_objective_learns_the_task_on_its_training_domain(algo):
    cfg = mg.Config(steps=700, initial_steps=200, eval_every=700, eval_episodes=20)
    run = mg.train(algo, seed=0, cfg=cfg)
    # Doing nothing scores 1 - E|s0|/sqrt(2) ~ 0.46 (s0 uniform in the square); after 500
    # updates the policy steers towards the origin from a single clean view.
    assert run["final"]["C0"] > 0.75
    assert all(0.0 <= v <= 1.0 for v in run["final"].values())


def test_main_reports_gaps_with_intervals(tmp_path):
    md = tmp_path / "results.md"
    assert mg.main(["--seeds", "2", "--steps", "300", "--reps", "100", "--out", str(tmp_path),
                    "--results-md", str(md)]) == 0
    data = json.loads((tmp_path / "results" / "multiview_gap.json").read_text())
    assert set(data["summary"]) == set(mg.ALGOS) and len(data["runs"]) == 2 * len(mg.ALGOS)
    for algo in mg.ALGOS:
        gap = data["summary"][algo]["gap"]["C1-C4"]
        assert gap["low"] <= gap["point"] <= gap["high"]
    text = md.read_text()
    assert "<!-- multiview_gap:begin -->" in text and "--seeds 2 --steps 300" in text
    for png in ("multiview_gap.png", "multiview_gap_curves.png"):
        assert (tmp_path / "figures" / png).read_bytes()[:4] == b"\x89PNG"


def test_train_is_reproducible_and_leaves_torch_state_alone():
    import torch

    threads = torch.get_num_threads()
    torch.manual_seed(5)
    expected = torch.rand(1)
    torch.manual_seed(5)
    cfg = mg.Config(steps=260, initial_steps=200, eval_every=260, eval_episodes=4)
    first, second = mg.train("vibr", 3, cfg), mg.train("vibr", 3, cfg)
    assert first["curve"] == second["curve"]
    assert torch.rand(1) == expected and torch.get_num_threads() == threads
