"""The appendix-E toy experiment: the minima ERM and V-REx find, and what V-REx buys."""

from __future__ import annotations

import json

import numpy as np
import pytest

from experiments import toy_vrex as toy


@pytest.fixture(scope="module")
def rows() -> list[dict]:
    return toy.minima_table()


def test_domains_are_the_papers():
    params = [(d.a, d.b, d.c, d.d, d.train) for d in toy.DOMAINS]
    assert params == [(1, 1, 1, 0, True), (2, 1, 0.75, 0.25, True), (1, 2, 0.75, 0.25, True), (2, 2, 0.5, 0.4, False)]
    for d in toy.DOMAINS:  # each valley's minimum d sits at (a, b)
        assert d.loss(d.a, d.b) == pytest.approx(d.d)
        assert d.loss(d.a + 0.1, d.b) > d.d


def test_erm_minimum_is_the_curvature_weighted_mean(rows):
    # The mean of quadratics is minimised at the mean of the centres weighted by 1/c^2:
    # x* = (1*1 + (16/9)*2 + (16/9)*1) / (1 + 32/9) = 57/41, and y* the same by symmetry.
    erm = rows[0]
    assert erm["objective"] == "ERM"
    assert (erm["x"], erm["y"]) == pytest.approx((57 / 41, 57 / 41), abs=1e-6)


def test_minima_are_stationary_and_global(rows):
    for r in rows:
        objective = toy.erm if r["beta"] == 0 else toy.vrex(r["beta"])
        h = 1e-5
        grad = [(objective(r["x"] + h, r["y"]) - objective(r["x"] - h, r["y"])) / (2 * h),
                (objective(r["x"], r["y"] + h) - objective(r["x"], r["y"] - h)) / (2 * h)]
        assert np.abs(grad).max() < 1e-4
        grid = np.linspace(-1, 4, 301)
        gx, gy = np.meshgrid(grid, grid)
        assert objective(gx, gy).min() >= r["objective_value"] - 1e-9


def test_vrex_lowers_spread_of_domain_losses_relative_to_erm(rows):
    erm, vrex = rows[0], rows[1:]
    assert [r["beta"] for r in vrex] == [0.5, 1.0, 5.0]
    previous = erm
    for r in vrex:  # larger beta: strictly smaller variance and range of the training losses
        assert r["train_variance"] < previous["train_variance"]
        assert r["train_range"] < previous["train_range"]
        # and the trade: mean training loss goes up, the held-out domain's loss goes down
        assert np.mean([r["loss"][d.name] for d in toy.TRAIN]) > np.mean([previous["loss"][d.name] for d in toy.TRAIN])
        assert r["loss"]["D4 top-right"] < previous["loss"]["D4 top-right"]
        previous = r
    # For beta=5 the minimum has left the training domains' hull (the triangle x + y <= 3).
    assert vrex[-1]["x"] + vrex[-1]["y"] > 3.0 > erm["x"] + erm["y"]


def test_main_writes_figure_json_and_results_section(tmp_path):
    md = tmp_path / "results.md"
    md.write_text("# Results\n\nthe lead's text\n")
    args = ["--figure", str(tmp_path / "figures" / "toy.png"), "--json", str(tmp_path / "toy.json"),
            "--results-md", str(md)]
    assert toy.main(args) == 0
    assert toy.main(args) == 0  # rerun replaces its section, keeps the rest
    text = md.read_text()
    assert text.count("<!-- toy_vrex:begin -->") == 1 and "the lead's text" in text
    assert "V-REx beta=5" in text and "figures/toy.png" in text
    data = json.loads((tmp_path / "toy.json").read_text())
    assert [m["objective"] for m in data["minima"]] == ["ERM", "V-REx beta=0.5", "V-REx beta=1", "V-REx beta=5"]
    assert (tmp_path / "figures" / "toy.png").read_bytes()[:4] == b"\x89PNG"
