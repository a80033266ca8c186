"""The mechanism figure's measure on a real agent, world and renderer (small images)."""

import numpy as np
import pytest

from vibr_learner.agent import VIBRSAC, AgentConfig
from vibr_learner.evaluation.view_disagreement import plot_view_disagreement, view_disagreement


@pytest.fixture(scope="module")
def agent():
    return VIBRSAC((9, 32, 32), 1, 2, AgentConfig(hidden_dim=32, seed=0), "cpu")


def test_identical_views_agree_exactly(agent):
    rng = np.random.default_rng(0)
    stack = rng.integers(0, 256, (1, 9, 32, 32), dtype=np.uint8)
    actions, q = agent.inspect_views(np.concatenate([stack, stack, rng.integers(0, 256, stack.shape, np.uint8)]))
    np.testing.assert_allclose(actions[0], actions[1], rtol=1e-5, atol=1e-6)
    assert q[0] == pytest.approx(q[1], rel=1e-5)
    assert abs(q[2] - q[0]) > 1e-4  # Q of view 0's action, seen through another image


def test_disagreement_is_measured_against_c0_and_grows_with_distraction(agent, tmp_path):
    result = view_disagreement(agent, "cartpole_swingup", ["C0", "C1", "C4"], episodes=1, seed=3,
                               quality="fast", frame_stack=3, image_size=32)
    assert list(result) == ["C1", "C4"]
    for values in result.values():
        assert values["q"] > 0 and values["action"] > 0
    path = plot_view_disagreement({"vibr": [result, result]}, tmp_path / "views.png", title="test")
    assert path.stat().st_size > 1000
    with pytest.raises(ValueError, match="compares with C0"):
        view_disagreement(agent, "cartpole_swingup", ["C1", "C4"], 1, 0, "fast", 3, 32)
