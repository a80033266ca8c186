"""The cartpole_swingup experiment's budget reaches ``train`` as it means: every value it sets
is a train parameter and parses back unchanged (the run itself is hours; ``--smoke`` is minutes)."""

import json

from experiments import cartpole_swingup
from vibr_learner.config import parse_args


def test_the_budget_parses_back_into_the_same_train_config():
    args = cartpole_swingup.build_parser().parse_args(
        ["--beta", "0.5", "--tau", "0.02", "--target-encoder", "--updates-per-step", "0.5"])
    values = cartpole_swingup.budget(args)
    config = parse_args(cartpole_swingup.flags({**values, "algo": "drq", "seed": 3}) + ["--run-dir", "x"])
    assert {name: getattr(config, name) for name in values} == values
    assert (config.algo, config.seed, config.beta, config.tau, config.target_encoder) == ("drq", 3, 0.5, 0.02, True)
    assert config.updates_per_step == 0.5
    assert config.steps == 100_000 // cartpole_swingup.ACTION_REPEAT and config.observers == ["C0", "C2"]


def test_the_default_recipe_is_the_eighth_run():
    values = cartpole_swingup.budget(cartpole_swingup.build_parser().parse_args([]))
    assert (values["tau"], values["beta"], values["target_encoder"], values["quality"]) == (0.01, 0.1, False, "standard")
    assert (values["batch_size"], values["updates_per_step"]) == (128, 2.0)
    assert (values["hidden_dim"], values["lr"], values["critic_grad_clip"]) == (1024, 1e-3, 100.0)


def test_evaluated_names_the_runs_an_earlier_evaluation_holds_at_their_final_step(tmp_path):
    runs = [tmp_path / name for name in ("vibr-seed0", "drq-seed0")]
    for run_dir, steps in zip(runs, (12500, 12500)):
        run_dir.mkdir()
        (run_dir / "summary.json").write_text(json.dumps({"steps": steps}))
    episodes = tmp_path / "episodes.json"

    def write(held, episodes_per_domain=10, quality="standard"):
        episodes.write_text(json.dumps({"settings": {"episodes": episodes_per_domain, "quality": quality},
                                        "runs": [{"source": str(run_dir), "step": step} for run_dir, step in held]}))

    assert cartpole_swingup.evaluated(episodes, runs, 10, "standard") == set()  # nothing evaluated yet
    write([(runs[0], 12500)])  # vibr evaluated, drq trained since: only drq is left to evaluate
    assert cartpole_swingup.evaluated(episodes, runs, 10, "standard") == {runs[0]}
    write([(runs[0], 12500), (runs[1], 4000)])  # drq evaluated before its last step: again
    assert cartpole_swingup.evaluated(episodes, runs, 10, "standard") == {runs[0]}
    write([(runs[0], 12500), (runs[1], 12500)])
    assert cartpole_swingup.evaluated(episodes, runs, 10, "standard") == set(runs)
    assert cartpole_swingup.evaluated(episodes, runs, 5, "standard") == set()  # other settings: all again
    assert cartpole_swingup.evaluated(episodes, runs, 10, "fast") == set()
    write([(runs[0], 12500), (tmp_path / "other-run", 12500)])  # a run not in this experiment: all again
    assert cartpole_swingup.evaluated(episodes, runs, 10, "standard") == set()
