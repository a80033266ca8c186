"""The grid runner's settings reach ``train`` as they mean, its command lines run the runs it
lists, and it knows which runs an earlier evaluation holds (the runs themselves are hours)."""

import json
import os
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from experiments import paper_grid
from vibr_learner.config import load_yaml, parse_args


def _args(*argv: str):
    args = paper_grid.build_parser().parse_args(list(argv))
    args.threads = args.threads or 2
    return args


def test_the_settings_are_the_papers_and_parse_back_into_train():
    args = _args("--runs", "/tmp/grid-test")
    values = paper_grid.train_values(args, "cartpole_swingup")
    config = parse_args(["--config", "/dev/null"] + [])  # defaults
    assert (values["agent.lr"], values["agent.tau"], values["agent.hidden_dim"], values["batch_size"]) == (
        3e-4, 5e-3, 512, 128)
    assert (values["updates_per_step"], values["agent.beta"], values["agent.critic_grad_clip"]) == (1.0, -1.0, 0.0)
    assert values["steps"] == 100_000 // 8 and values["initial_steps"] == 1000  # 25k > 12.5k steps
    assert paper_grid.train_values(_args("--frames", "500000"), "cartpole_swingup")["initial_steps"] == 25_000
    # the train defaults already are table F: the grid sets the same values
    agent = config.agent
    assert (agent.lr, agent.tau, agent.hidden_dim, agent.beta, agent.critic_grad_clip, agent.target_encoder,
            agent.precision) == tuple(values[f"agent.{name}"] for name in (
                "lr", "tau", "hidden_dim", "beta", "critic_grad_clip", "target_encoder", "precision"))


def test_print_commands_writes_configs_train_reads_back(tmp_path, capsys):
    args = ["--runs", str(tmp_path), "--seeds", "0", "1", "--algos", "vibr", "drq", "--print-commands"]
    assert paper_grid.main(args) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 4
    domains = set()
    for line in lines:
        words = shlex.split(line)
        assert "ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST" in words
        domains.add(next(w for w in words if w.startswith("ROS_DOMAIN_ID=")))
        config_file = words[words.index("--config") + 1]
        config = parse_args(["--config", config_file, "--run-dir", words[words.index("--run-dir") + 1]])
        assert (config.task, config.observers, config.steps) == ("cartpole_swingup", ["C0", "C2"], 12_500)
        assert config.agent.algo in ("vibr", "drq") and config.seed in (0, 1)
        assert set(load_yaml(config_file)) >= {"agent.lr", "agent.tau", "batch_size", "agent.algo", "seed"}
        assert "agent:" in open(config_file).read()  # nested, as the ROS params file nests it
    assert len(domains) == 4  # every run on a DDS domain of its own


def test_a_plug_in_task_takes_its_factorys_action_repeat_and_a_folder_named_by_its_label(tmp_path):
    task = "examples.two_link_rig.task:make_task"
    args = _args("--runs", str(tmp_path), "--tasks", task, "cartpole_balance", "--seeds", "0", "--algos", "vibr")
    assert paper_grid.train_values(args, task)["steps"] == 100_000 // 4  # the factory's action repeat 4
    assert paper_grid.train_values(args, "cartpole_balance")["steps"] == 100_000 // 8  # the cartpole domain's
    assert [run.path for run in paper_grid.grid(args)] == [tmp_path / "examples.two_link_rig.task-make_task" /
                                                           "vibr-seed0", tmp_path / "cartpole_balance" / "vibr-seed0"]


def test_a_finished_run_is_skipped_and_a_started_one_resumed(tmp_path, capsys):
    args = _args("--runs", str(tmp_path), "--seeds", "0", "--algos", "vibr", "erm")
    done, started = paper_grid.grid(args)
    done.path.mkdir(parents=True)
    (done.path / "summary.json").write_text(json.dumps({"steps": 12_500}))
    (started.path / "checkpoints").mkdir(parents=True)
    (started.path / "checkpoints" / "step_300.pt").write_bytes(b"")
    assert paper_grid.main(["--runs", str(tmp_path), "--seeds", "0", "--algos", "vibr", "erm", "--print-commands"]) == 0
    (line,) = capsys.readouterr().out.strip().splitlines()
    assert f"--resume {started.path}" in line
    assert paper_grid.main(["--runs", str(tmp_path), "--seeds", "0", "--algos", "vibr", "erm", "--status"]) == 0
    out = capsys.readouterr().out
    assert "vibr-seed0" in out and "done" in out and "300/12500 steps" in out


def test_the_deviations_name_what_departs_from_table_f():
    rows = {row[0]: row for row in paper_grid.deviations(_args(), "cartpole_swingup")}
    assert rows["random steps first"][1:3] == ("25000", "1000")
    assert "100k frames" in rows["budget"][2]
    assert "budget" not in {r[0] for r in paper_grid.deviations(_args("--frames", "500000"), "cartpole_swingup")}


def test_evaluated_names_the_runs_an_earlier_evaluation_holds_at_their_final_step(tmp_path):
    runs = [tmp_path / name for name in ("vibr-seed0", "drq-seed0")]
    for run_dir in runs:
        run_dir.mkdir()
        (run_dir / "summary.json").write_text(json.dumps({"steps": 12500}))
    episodes = tmp_path / "episodes.json"

    def write(held, episodes_per_domain=10, quality="standard"):
        episodes.write_text(json.dumps({"settings": {"episodes": episodes_per_domain, "quality": quality},
                                        "runs": [{"source": str(run_dir), "step": step} for run_dir, step in held]}))

    assert paper_grid.evaluated(episodes, runs, 10, "standard") == set()  # nothing evaluated yet
    write([(runs[0], 12500)])  # vibr evaluated, drq trained since: only drq is left to evaluate
    assert paper_grid.evaluated(episodes, runs, 10, "standard") == {runs[0]}
    write([(runs[0], 12500), (runs[1], 4000)])  # drq evaluated before its last step: again
    assert paper_grid.evaluated(episodes, runs, 10, "standard") == {runs[0]}
    write([(runs[0], 12500), (runs[1], 12500)])
    assert paper_grid.evaluated(episodes, runs, 10, "standard") == set(runs)
    assert paper_grid.evaluated(episodes, runs, 5, "standard") == set()  # other settings: all again
    write([(runs[0], 12500), (tmp_path / "other-run", 12500)])  # a run not in this grid: all again
    assert paper_grid.evaluated(episodes, runs, 10, "standard") == set()


def test_a_niced_grid_in_a_session_of_its_own_gives_its_session_the_niceness():
    """Linux's autogroup: without this, nice -n 19 orders nothing against other sessions."""
    if not Path("/proc/self/autogroup").exists():
        pytest.skip("this kernel has no autogroup scheduling (nice alone orders all processes)")
    # A process of init's own session (a service, a CI runner) is in no autogroup: the file is empty.
    code = ("from pathlib import Path; from experiments import paper_grid; "
            "nice = lambda: (Path('/proc/self/autogroup').read_text().split() or ['none'])[-1]; "
            "print(nice()); paper_grid.yield_to_other_sessions(); print(nice())")
    def autogroup_nice(*launch: str) -> list[str]:
        """The autogroup's nice before and after, in a grid process started by ``launch``."""
        done = subprocess.run([*launch, "nice", "-n", "19", sys.executable, "-c", code], capture_output=True,
                              text=True, cwd=Path(paper_grid.__file__).parents[1], env=os.environ)
        assert done.returncode == 0, done.stderr
        return done.stdout.split()

    assert autogroup_nice("setsid") == ["0", "19"]
    # Not its own session (a user's shell): the shell's whole session is left alone.
    first, second = autogroup_nice()
    assert first == second
