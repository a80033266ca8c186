"""Curriculum statistics against values computed by hand, and the plots they feed."""

from __future__ import annotations

import json

import numpy as np
import pytest

from vibr_learner.evaluation import scores as ev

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
    assert set(summary["iqm"]) == {"C0", "C1", "C2", "C1+C2"}
    assert set(summary["gap"]) == {"C1", "C2", "C1+C2"}
    agg = np.concatenate([SCORES * 0.9, SCORES * 0.5], axis=1)
    assert summary["iqm"]["C1+C2"].point == pytest.approx(ev.iqm(agg))
    assert summary["gap"]["C2"].point == pytest.approx(0.5)
    assert summary["gap"]["C1+C2"].point == pytest.approx(1 - ev.iqm(agg) / SCORES_IQM)
    for by_domain in summary.values():
        for e in by_domain.values():
            assert e.low <= e.point + 1e-12 and e.point <= e.high + 1e-12
    full = ev.curriculum_summary({d: SCORES for d in ("C0", "C1", "C2", "C3", "C4")}, reps=50)
    assert ev.AGGREGATE in full["gap"] and full["gap"][ev.AGGREGATE].point == pytest.approx(0.0)
    assert set(ev.curriculum_summary({"C0": SCORES, "C3": SCORES}, reps=50)["gap"]) == {"C3"}
    with pytest.raises(ValueError, match="C0"):
        ev.curriculum_summary({"C1": SCORES})


def test_iqm_curve_per_point():
    rng = np.random.default_rng(1)
    curve = rng.uniform(size=(5, 2, 3)) + np.arange(3)  # later points score higher
    point, low, high = ev.iqm_curve(curve, reps=300)
    np.testing.assert_allclose(point, [ev.iqm(curve[:, :, j]) for j in range(3)])
    assert np.all(low <= point) and np.all(point <= high)
    assert np.all(np.diff(point) > 0)


def test_separation_reads_the_intervals():
    e = ev.Estimate
    summary = {"vibr": {"gap": {"C4": e(0.1, 0.05, 0.15)}}, "erm": {"gap": {"C4": e(0.3, 0.2, 0.4)}},
               "drq": {"gap": {"C4": e(0.12, 0.0, 0.3)}}, "fm": {"gap": {"C4": e(0.0, -0.1, 0.02)}}}
    text = ev.separation(summary, "vibr", "gap", "C4")
    assert "lower than erm's" in text and "not separated from (overlapping intervals) drq's" in text
    assert "higher than fm's" in text


def test_the_gap_bootstrap_is_paired_over_runs():
    """C0 and Ci come from the same runs: when every run loses the same share on Ci, every
    paired resample has the same gap (zero width), while resampling C0 and Ci independently
    would mix good C0 runs with bad Ci runs and give a wide interval."""
    runs = np.array([[0.2], [0.4], [0.6], [0.8], [0.9]])  # five runs of one task, very unequal
    shifted = runs * 0.5
    paired = ev.gap_estimate(runs, shifted, reps=400)
    assert (paired.point, paired.low, paired.high) == pytest.approx((0.5, 0.5, 0.5))
    rng = np.random.default_rng(0)  # the same draws, unpaired: C0 and Ci rows drawn apart
    independent = [ev.gap(runs[rng.integers(0, 5, 5)], shifted[rng.integers(0, 5, 5)]) for _ in range(400)]
    assert np.percentile(independent, 97.5) - np.percentile(independent, 2.5) > 0.3
    # the aggregate of two shifted domains pairs each domain's column with its task's runs
    both = np.concatenate([runs * 0.5, runs * 0.5], axis=1)
    assert ev.gap_estimate(runs, both, reps=200).high == pytest.approx(0.5)
    with pytest.raises(ValueError, match="paired gap"):
        ev.gap_estimate(runs, shifted[:3])


def test_the_ragged_stratified_bootstrap_keeps_tasks_and_runs_together():
    """Tasks of unequal runs: the IQM of a rectangular matrix equals rliable's point; each
    replicate draws runs within each task only (an easy task's runs never stand in for a hard
    one's); a task of one run adds no spread; a run's columns stay one run."""
    def pooled(strata):
        return ev.row_iqm(np.concatenate([s.reshape(len(s), -1) for s in strata], axis=1))

    square = [SCORES[:, [t]] for t in range(2)]
    assert ev.stratified_estimate(square, pooled, reps=200).point == pytest.approx(SCORES_IQM)
    easy, hard = np.array([0.9, 0.92, 0.94, 0.96]), np.array([0.1])
    within = ev.stratified_estimate([easy, hard], pooled, reps=500, seed=1)
    assert 0.9 <= within.low <= within.high <= 0.96  # trims the hard task's one run in every replicate
    assert ev.stratified_estimate([hard, hard], pooled, reps=50) == ev.Estimate(0.1, 0.1, 0.1)
    runs = np.array([[0.2, 0.1], [0.6, 0.3], [0.8, 0.4]])  # C0 and Ci of three runs, Ci half of C0
    ratio = ev.stratified_estimate([runs], lambda s: ev.row_iqm(s[0][..., 1]) / ev.row_iqm(s[0][..., 0]), reps=300)
    assert (ratio.low, ratio.high) == pytest.approx((0.5, 0.5))
    with pytest.raises(ValueError, match="every stratum needs a run"):
        ev.stratified_estimate([easy, hard[:0]], pooled)


def test_table_json_and_plots(tmp_path):
    summary = {algo: ev.curriculum_summary({"C0": SCORES, "C1": SCORES * f}, reps=200)
               for algo, f in (("vibr", 0.9), ("drq", 0.6))}
    table = ev.summary_markdown(summary)
    assert "| vibr |" in table and "| drq |" in table and "| C1 |" in table
    assert f"{SCORES_IQM:.3f}" in table
    data = json.loads(json.dumps(ev.summary_to_dict(summary)))
    assert data["drq"]["gap"]["C1"]["point"] == pytest.approx(0.4)
    png = ev.plot_curriculum(summary, tmp_path / "curriculum.png", title="test")
    curves = {"vibr": {"C0": (np.array([0, 10, 20]), np.random.default_rng(0).uniform(size=(3, 1, 3)))}}
    eff = ev.plot_sample_efficiency(curves, tmp_path / "efficiency.png", reps=100)
    for p in (png, eff):
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 5000
    assert sorted(x.name for x in tmp_path.iterdir()) == ["curriculum.png", "efficiency.png"]  # no temp files left


# --- the evaluate command, end to end on real exported policies ---------------------------

from vibr_learner.evaluation import cli as evaluate_cli  # noqa: E402
from vibr_learner.agent.config import AgentConfig  # noqa: E402
from vibr_learner.agent.sac import VIBRSAC  # noqa: E402
from vibr_learner.training.export import export_policy  # noqa: E402
from vibr_learner.training.run_dir import RunDir  # noqa: E402

TASK = "cartpole_swingup"  # the shortest episodes: 1000 physics steps / action repeat 8 = 125 agent steps


def make_policy(path, algo: str, seed: int):
    """A freshly initialised small agent of ``algo``, exported as a deployable single-view policy."""
    config = AgentConfig(algo=algo, hidden_dim=32, feature_dim=16, num_filters=8, seed=seed)
    agent = VIBRSAC((9, 32, 32), action_dim=1, num_views=2, config=config, device="cpu")
    export_policy(agent, path, {"task": TASK, "action_low": [-1.0], "action_high": [1.0],
                                "observer": "C0-train-cam0-seed1", "step": 1000})
    return path


def test_score_matrices_group_by_algo_and_task():
    def run(algo, task, c0, c1):
        return evaluate_cli.RunResult("src", "p", algo, task, 0, 0, {"C0": c0, "C1": c1})

    runs = [run("vibr", "a", [1000.0, 0.0], [250.0]), run("vibr", "b", [100.0], [50.0]),
            run("vibr", "a", [200.0], [200.0]), run("vibr", "b", [300.0], [0.0]), run("drq", "a", [400.0], [0.0])]
    m = evaluate_cli.score_matrices(runs, ["C0", "C1"])
    np.testing.assert_allclose(m["vibr"]["C0"], [[0.5, 0.1], [0.2, 0.3]])  # [runs, tasks (a, b)]
    np.testing.assert_allclose(m["vibr"]["C1"], [[0.25, 0.05], [0.2, 0.0]])
    assert m["drq"]["C0"].shape == (1, 1)
    with pytest.raises(ValueError, match="unequal runs per task"):
        evaluate_cli.score_matrices(runs[:3], ["C0"])


def test_evaluations_of_a_run_resumed_off_schedule_are_paired_with_the_others():
    # A run resumed at step 567 by an older train evaluated at 2567, 5067, ...: each is the
    # others' 2500, 5000, ... (within half an interval), not a missing point of the curve.
    on, off = [2500, 5000, 7500, 10000, 12500], [2567, 5067, 7567, 10067, 12500]
    points, matched = evaluate_cli.aligned_evaluations([on, on, on, off])
    assert points == on and matched == [on, on, on, off]
    points, matched = evaluate_cli.aligned_evaluations([off, on])
    assert points == [2533, 5033, 7533, 10033, 12500] and matched == [off, on]
    # An evaluation that some run did not make (none within half an interval) is left out.
    points, matched = evaluate_cli.aligned_evaluations([[1000, 2000, 3000], [1000, 3000]])
    assert points == [1000, 3000] and matched == [[1000, 3000], [1000, 3000]]
    assert evaluate_cli.aligned_evaluations([[5], []]) == ([], [[], []])


def test_evaluate_two_runs_end_to_end(tmp_path, processes):
    # A run directory (policy.pt + the evaluations its training logged) and two policy files.
    run = RunDir(tmp_path / "run_vibr_0")
    make_policy(run.policy_path, "vibr", seed=0)
    for step, ret in ((0, 10.0), (500, 40.0), (1000, 80.0)):
        for domain in ("C0", "C1"):
            run.eval_log.append({"step": step, "frames": step * 8, "domain": domain, "episode": 0,
                                 "return": ret, "length": 125})
    run.close()
    vibr_file = make_policy(tmp_path / "vibr_1.pt", "vibr", seed=1)
    drq_file = make_policy(tmp_path / "drq_0.pt", "drq", seed=2)
    out = tmp_path / "eval"
    # What `ros2 run vibr_learner evaluate ...` runs.
    proc = processes.executable("vibr_learner", "evaluate", [
        str(run.path), str(vibr_file), str(drq_file), "--episodes", "1", "--domains", "C0", "C1",
        "--out", str(out), "--reps", "200", "--threads", "1"])
    output, _ = proc.communicate(timeout=240)
    assert proc.returncode == 0, output
    assert "episode/s" in output or "s/episode" in output  # the progress bar with its rate

    episodes = json.loads((out / "episodes.json").read_text())
    assert [r["algo"] for r in episodes["runs"]] == ["vibr", "vibr", "drq"]
    assert episodes["settings"]["threads"] == 1  # the returns depend on it
    for r in episodes["runs"]:
        assert r["task"] == TASK and r["step"] == 1000 and r["camera"] == 0
        assert set(r["returns"]) == {"C0", "C1"}
        for returns in r["returns"].values():  # one real episode: a return within DMC's [0, 1000]
            assert len(returns) == 1 and 0.0 <= returns[0] <= 1000.0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["runs_per_algo"] == {"vibr": 2, "drq": 1}
    for algo in ("vibr", "drq"):
        scores = {d: np.array([[evaluate_cli.RunResult(**r).mean_score(d)] for r in episodes["runs"]
                               if r["algo"] == algo]) for d in ("C0", "C1")}
        s = summary["summary"][algo]
        assert s["iqm"]["C0"]["point"] == pytest.approx(ev.iqm(scores["C0"]))
        if ev.iqm(scores["C0"]) > 0:
            assert s["gap"]["C1"]["point"] == pytest.approx(ev.gap(scores["C0"], scores["C1"]))
    drq_c0 = summary["summary"]["drq"]["iqm"]["C0"]  # one run: nothing to resample
    assert drq_c0["low"] == drq_c0["point"] == drq_c0["high"]
    table = (out / "summary.md").read_text()
    assert "| vibr |" in table and "| drq |" in table and "vibr (2 runs)" in table
    for png in ("curriculum.png", "sample_efficiency.png"):  # curves from the run directory's eval.csv
        assert (out / png).read_bytes()[:4] == b"\x89PNG"


def test_evaluate_rejects_what_it_cannot_evaluate(tmp_path, capsys):
    (tmp_path / "empty_run").mkdir()
    assert evaluate_cli.main([str(tmp_path / "empty_run")]) == 2
    assert "without policy.pt" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        evaluate_cli.main([str(tmp_path), "--domains", "C1", "C2"])  # the gap needs C0 first


def test_evaluate_merges_an_earlier_evaluation_and_refuses_other_settings(tmp_path, capsys):
    # An earlier report of two runs whose checkpoints are gone: only their episodes remain.
    gone = [{"source": str(tmp_path / f"gone_{algo}"), "policy": "-", "algo": algo, "task": TASK, "step": 1000,
             "camera": 0, "returns": {"C0": [c0], "C1": [c0 / 2]}} for algo, c0 in (("vibr", 600.0), ("drq", 400.0))]
    settings = {"episodes": 1, "domains": ["C0", "C1"], "seed": 0, "quality": "fast", "background_dir": None,
                "reps": 200, "threads": 1, "wall_s": 60.0}
    earlier = tmp_path / "earlier.json"
    earlier.write_text(json.dumps({"settings": settings, "runs": gone}))
    new = make_policy(tmp_path / "drq_1.pt", "drq", seed=3)
    out = tmp_path / "eval"
    common = ["--episodes", "1", "--domains", "C0", "C1", "--reps", "200", "--threads", "1"]
    assert evaluate_cli.main([str(new), *common, "--out", str(out), "--merge", str(earlier)]) == 0
    episodes = json.loads((out / "episodes.json").read_text())
    assert [r["source"] for r in episodes["runs"]] == [gone[0]["source"], gone[1]["source"], str(new)]
    assert episodes["runs"][:2] == gone  # kept as they were, not evaluated again
    assert episodes["settings"]["merged"] == {"from": str(earlier), "runs": [r["source"] for r in gone],
                                              "settings": settings}
    summary = json.loads((out / "summary.json").read_text())
    assert summary["runs_per_algo"] == {"vibr": 1, "drq": 2}
    assert summary["summary"]["vibr"]["iqm"]["C0"]["point"] == pytest.approx(0.6)

    # A source the earlier report holds is evaluated again and replaces it.
    replaced = dict(gone[1], source=str(new), returns={"C0": [1.0], "C1": [1.0]})
    earlier.write_text(json.dumps({"settings": settings, "runs": [gone[0], replaced]}))
    assert evaluate_cli.main([str(new), *common, "--out", str(out), "--merge", str(earlier)]) == 0
    runs = json.loads((out / "episodes.json").read_text())["runs"]
    assert [r["source"] for r in runs] == [gone[0]["source"], str(new)] and runs[1]["returns"] != replaced["returns"]

    capsys.readouterr()
    for argv, message in (
            ([*common[:1], "2", *common[2:]], "differ in episodes (1, here 2)"),  # other episodes: no merge
            ([*common[:4], "C2", *common[5:]], "differ in domains"),
    ):
        assert evaluate_cli.main([str(new), *argv, "--out", str(tmp_path / "x"), "--merge", str(earlier)]) == 2
        assert message in capsys.readouterr().err
    earlier.write_text('{"settings": {"episodes": 1')  # cut off mid-write
    assert evaluate_cli.main([str(new), *common, "--out", str(tmp_path / "x"), "--merge", str(earlier)]) == 2
    assert "not an evaluation's episodes.json" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()  # refused before any episode: nothing written


def test_evaluate_video_films_each_domains_first_episode_with_its_return(tmp_path):
    from PIL import Image

    from vibr_learner.evaluation.video import still

    policy = make_policy(tmp_path / "vibr_0.pt", "vibr", seed=1)
    out = tmp_path / "eval"
    assert evaluate_cli.main([str(policy), "--episodes", "2", "--domains", "C0", "C2", "--reps", "50", "--out",
                              str(out), "--video"]) == 0
    episodes = json.loads((out / "episodes.json").read_text())
    for domain in ("C0", "C2"):
        gif = out / "videos" / f"vibr_0-{domain}.gif"
        with Image.open(gif) as image:  # the first frame, then one per step of the episode
            assert image.n_frames >= 2 and image.width > 4 * 16
        png = still(gif, tmp_path / f"{domain}.png")
        assert png.read_bytes()[:4] == b"\x89PNG"
    assert len(list((out / "videos").iterdir())) == 2  # the first episode of each domain only
    assert all(len(r) == 2 for r in episodes["runs"][0]["returns"].values())


def test_episode_gif_needs_one_frame_more_than_rewards(tmp_path):
    from vibr_learner.evaluation.video import write_episode_gif

    frames = [np.full((8, 8, 3), v, np.uint8) for v in (0, 100, 200)]
    path = write_episode_gif(tmp_path / "e.gif", frames, [1.0, 2.0], "test", fps=10)
    from PIL import Image

    with Image.open(path) as image:
        assert image.n_frames == 3
    with pytest.raises(ValueError, match="3 steps has 4 frames, got 3"):
        write_episode_gif(tmp_path / "f.gif", frames, [1.0, 2.0, 3.0], "test", fps=10)
