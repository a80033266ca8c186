"""Curriculum statistics against values computed by hand, and the plots they feed."""

from __future__ import annotations

import json

import numpy as np
import pytest

from vibr_learner import evaluation as ev

# 4 runs x 2 tasks. Sorted: 0.0 0.1 0.2 0.3 | 0.4 0.5 0.8 0.9 -> the middle 50% is 0.2 0.3 0.4 0.5.
SCORES = np.array([[0.1, 0.9], [0.4, 0.5], [0.2, 0.8], [0.3, 0.0]])
SCORES_IQM = (0.2 + 0.3 + 0.4 + 0.5) / 4


def test_normalized_returns_divide_by_dmc_maximum():
    np.testing.assert_allclose(ev.normalized_returns([1000.0, 250.0, 0.0]), [1.0, 0.25, 0.0])


def test_iqm_is_mean_of_middle_half_of_all_scores():
    assert ev.iqm(SCORES) == pytest.approx(SCORES_IQM)
    # 12 scores: 3 dropped at each end; the outliers do not move it.
    twelve = np.array([[-100.0, 1, 2, 3, 4, 5], [6, 7, 8, 9, 10, 1e6]])
    assert ev.iqm(twelve) == pytest.approx(np.mean([3, 4, 5, 6, 7, 8]))


def test_gap_by_hand():
    assert ev.gap(SCORES, SCORES * 0.5) == pytest.approx(0.5)
    assert ev.gap(SCORES, SCORES) == pytest.approx(0.0)
    assert np.isnan(ev.gap(np.zeros((2, 1)), SCORES))


def test_interval_contains_point_and_is_reproducible():
    est = ev.iqm_estimate(SCORES, reps=500, seed=3)
    assert est.point == pytest.approx(SCORES_IQM)
    assert est.low <= est.point <= est.high
    assert est.low < est.high
    assert ev.iqm_estimate(SCORES, reps=500, seed=3) == est


def test_bootstrap_leaves_global_rng_alone():
    np.random.seed(11)
    expected = np.random.rand()
    np.random.seed(11)
    ev.iqm_estimate(SCORES, reps=50, seed=0)
    assert np.random.rand() == expected


def test_constant_scores_give_zero_width_and_one_run_too():
    const = ev.iqm_estimate(np.full((5, 3), 0.7), reps=200)
    assert const.low == pytest.approx(0.7) and const.high == pytest.approx(0.7)
    single = ev.iqm_estimate(np.array([[0.2, 0.6]]), reps=200)  # one run per task: nothing to resample
    assert single.low == single.high == pytest.approx(0.4)


def test_two_run_bootstrap_matches_its_exact_distribution():
    # One task, runs {0, 1}: a resample's IQM (trim of 2 values cuts nothing) is 0 w.p. 1/4,
    # 0.5 w.p. 1/2, 1 w.p. 1/4. So the 95% interval is [0, 1] and the 40% one (30th..70th
    # percentile) is [0.5, 0.5].
    runs = np.array([[0.0], [1.0]])
    wide = ev.iqm_estimate(runs, reps=4000, confidence=0.95, seed=1)
    assert (wide.point, wide.low, wide.high) == pytest.approx((0.5, 0.0, 1.0))
    narrow = ev.iqm_estimate(runs, reps=4000, confidence=0.40, seed=1)
    assert (narrow.low, narrow.high) == pytest.approx((0.5, 0.5))


def test_interval_narrows_with_more_runs():
    rng = np.random.default_rng(0)
    few = ev.iqm_estimate(rng.uniform(size=(4, 2)), reps=1000)
    many = ev.iqm_estimate(rng.uniform(size=(200, 2)), reps=1000)
    assert many.high - many.low < 0.5 * (few.high - few.low)


def test_stratified_bootstrap_keeps_tasks_apart():
    # Task 0 scores 0 or 0.1, task 1 scores 0.9 or 1. Resampling runs within each task keeps 4
    # scores of each task in every resample, so the middle 4 of the 8 are 2 of each task and every
    # resample's IQM lies in [0.45, 0.55]; resampling all 8 scores together could fall to 0.
    scores = np.array([[0.0, 0.9], [0.1, 1.0], [0.0, 1.0], [0.1, 0.9]])
    est = ev.iqm_estimate(scores, reps=1000)
    assert est.point == pytest.approx(0.5)
    assert 0.45 <= est.low < est.point < est.high <= 0.55


def test_gap_interval_contains_point_and_is_zero_width_for_constants():
    shifted = SCORES * np.array([0.5, 0.7])
    est = ev.gap_estimate(SCORES, shifted, reps=500)
    assert est.point == pytest.approx(ev.gap(SCORES, shifted))
    assert est.low <= est.point <= est.high
    const = ev.gap_estimate(np.full((4, 2), 0.8), np.full((4, 2), 0.2), reps=200)
    assert (const.point, const.low, const.high) == pytest.approx((0.75, 0.75, 0.75))


def test_curriculum_summary_aggregates_shifted_domains():
    scores = {"C0": SCORES, "C1": SCORES * 0.9, "C2": SCORES * 0.5}
    summary = ev.curriculum_summary(scores, reps=300)
    assert set(summary["iqm"]) == {"C0", "C1", "C2", ev.AGGREGATE}
    assert set(summary["gap"]) == {"C1", "C2", ev.AGGREGATE}
    agg = np.concatenate([SCORES * 0.9, SCORES * 0.5], axis=1)
    assert summary["iqm"][ev.AGGREGATE].point == pytest.approx(ev.iqm(agg))
    assert summary["gap"]["C2"].point == pytest.approx(0.5)
    assert summary["gap"][ev.AGGREGATE].point == pytest.approx(1 - ev.iqm(agg) / SCORES_IQM)
    for by_domain in summary.values():
        for e in by_domain.values():
            assert e.low <= e.point + 1e-12 and e.point <= e.high + 1e-12
    with pytest.raises(ValueError, match="C0"):
        ev.curriculum_summary({"C1": SCORES})


def test_iqm_curve_per_point():
    rng = np.random.default_rng(1)
    curve = rng.uniform(size=(5, 2, 3)) + np.arange(3)  # later points score higher
    point, low, high = ev.iqm_curve(curve, reps=300)
    np.testing.assert_allclose(point, [ev.iqm(curve[:, :, j]) for j in range(3)])
    assert np.all(low <= point) and np.all(point <= high)
    assert np.all(np.diff(point) > 0)


def test_table_json_and_plots(tmp_path):
    summary = {algo: ev.curriculum_summary({"C0": SCORES, "C1": SCORES * f}, reps=200)
               for algo, f in (("vibr", 0.9), ("drq", 0.6))}
    table = ev.summary_markdown(summary)
    assert "| vibr |" in table and "| drq |" in table and ev.AGGREGATE in table
    assert f"{SCORES_IQM:.3f}" in table
    data = json.loads(json.dumps(ev.summary_to_dict(summary)))
    assert data["drq"]["gap"]["C1"]["point"] == pytest.approx(0.4)
    png = ev.plot_curriculum(summary, tmp_path / "curriculum.png", title="test")
    curves = {"vibr": {"C0": (np.array([0, 10, 20]), np.random.default_rng(0).uniform(size=(3, 1, 3)))}}
    eff = ev.plot_sample_efficiency(curves, tmp_path / "efficiency.png", reps=100)
    for p in (png, eff):
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 5000
    assert sorted(x.name for x in tmp_path.iterdir()) == ["curriculum.png", "efficiency.png"]  # no temp files left
