"""The grid runner's settings reach ``train`` as they mean, its command lines run the runs it
lists, it never trains or overwrites a recorded run, and its results section comes from the
recorded files alone (the runs themselves are half an hour to hours)."""

import json
import os
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

import yaml

from experiments import paper_grid
from vibr_learner.training.config import CPU_SCALE, TrainConfig, load_yaml, parse_args
from vibr_learner.training.run_dir import RunDir
import vibr_params
from vibr_params import nest


def _args(*argv: str):
    args = paper_grid.build_parser().parse_args(list(argv))
    args.threads = args.threads or 2
    return args


def test_the_paper_scale_is_table_f_and_parses_back_into_train():
    args = _args("--scale", "paper", "--runs", "/tmp/grid-test")
    values = paper_grid.train_values(args, "cartpole_swingup")
    config = parse_args(["--config", "/dev/null"] + [])  # defaults
    assert (values["agent.lr"], values["agent.tau"], values["agent.hidden_dim"], values["batch_size"]) == (
        3e-4, 5e-3, 512, 128)
    assert (values["image_size"], values["agent.num_filters"], values["n_step"], values["preset"]) == (
        84, 32, 1, "paper")
    assert (values["updates_per_step"], values["agent.beta"], values["agent.critic_grad_clip"]) == (1.0, -1.0, 0.0)
    assert values["steps"] == 100_000 // 8 and values["initial_steps"] == 1000  # 25k > 12.5k steps
    assert paper_grid.train_values(_args("--scale", "paper", "--frames", "500000"),
                                   "cartpole_swingup")["initial_steps"] == 25_000
    # the train defaults already are table F: the grid sets the same values
    agent = config.agent
    assert (agent.lr, agent.tau, agent.hidden_dim, agent.beta, agent.critic_grad_clip, agent.target_encoder,
            agent.precision, agent.num_filters, config.image_size, config.n_step) == tuple(values[name] for name in (
                "agent.lr", "agent.tau", "agent.hidden_dim", "agent.beta", "agent.critic_grad_clip",
                "agent.target_encoder", "agent.precision", "agent.num_filters", "image_size", "n_step"))


def test_the_cpu_scale_is_the_cpu_preset_of_train(tmp_path):
    """One place for the scale: the grid's cpu runs are what ``train --preset cpu`` runs."""
    for task in ("cartpole_swingup", "ball_in_cup_catch", "walker_walk"):  # 100k frames: 12 500, 25 000, 50 000
        values = paper_grid.train_values(_args(), task)  # --scale cpu is the default
        preset = TrainConfig(preset="cpu", task=task).resolve(cuda_available=False)
        for name in (*CPU_SCALE, "batch_size", "initial_steps", "updates_per_step", "steps", "replay_capacity",
                     "eval_every"):
            assert values[name] == vibr_params.value(preset, name), (task, name)
    # train's default task also stops at 40 minutes of training; the grid's runs train all 100k frames.
    assert paper_grid.train_values(_args(), "finger_spin")["time_limit_s"] == 0.0
    assert TrainConfig(preset="cpu", task="finger_spin").resolve(cuda_available=False).time_limit_s == 2400.0
    values = paper_grid.train_values(_args(), "cartpole_swingup")
    config_file = tmp_path / "run.yaml"
    config_file.write_text(yaml.safe_dump(nest(values)))
    config = parse_args(["--config", str(config_file)]).resolve(cuda_available=False)
    assert (config.image_size, config.agent.num_filters, config.agent.lr, config.n_step, config.quality) == (
        64, 16, 1e-3, 3, "standard")


def test_print_commands_writes_configs_train_reads_back(tmp_path, capsys):
    args = ["--runs", str(tmp_path), "--seeds", "0", "1", "--algos", "vibr", "drq", "--print-commands",
            "--results-repo", str(tmp_path)]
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
    assert paper_grid.results_dir(args, task).name == "examples.two_link_rig.task-make_task"


def test_a_recorded_run_is_skipped_a_trained_one_recorded_and_a_started_one_resumed(tmp_path, capsys):
    grid = ["--runs", str(tmp_path / "runs"), "--results-repo", str(tmp_path), "--seeds", "0", "--algos",
            "vibr", "erm", "drq"]
    args = _args(*grid)
    done, trained, started = paper_grid.grid(args)
    write_result(args, done, {"C0": [700.0]})
    trained.path.mkdir(parents=True)
    (trained.path / "summary.json").write_text(json.dumps({"steps": 12_500}))
    (started.path / "checkpoints").mkdir(parents=True)
    (started.path / "checkpoints" / "step_300.pt").write_bytes(b"")
    assert paper_grid.main([*grid, "--print-commands"]) == 0
    (line,) = capsys.readouterr().out.strip().splitlines()  # the recorded and the trained run need no training
    assert f"--resume {started.path}" in line
    assert paper_grid.main([*grid, "--status"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert [w.split(None, 1)[1] for w in out] == ["recorded", "trained, not recorded", "300/12500 steps"]


def test_a_run_another_process_trains_is_left_to_it(tmp_path, capsys):
    # Two grids over the same runs (or a train started by hand): the one that does not hold the
    # run neither trains nor records it, and carries on with its other runs.
    grid = ["--runs", str(tmp_path / "runs"), "--results-repo", str(tmp_path), "--seeds", "0", "--algos", "vibr"]
    (run,) = paper_grid.grid(_args(*grid))
    (run.path / "checkpoints").mkdir(parents=True)
    (run.path / "checkpoints" / "step_300.pt").write_bytes(b"")
    held = RunDir(run.path)
    held.hold()
    try:
        assert paper_grid.main([*grid, "--print-commands"]) == 0
        assert capsys.readouterr().out.strip() == ""  # nothing to start: it is being trained
        assert paper_grid.main([*grid, "--status"]) == 0
        assert f"300/12500 steps, training now (pid {os.getpid()})" in capsys.readouterr().out
        assert paper_grid.main(grid) == 0  # no train started, nothing recorded
        assert f"by another process (train, pid {os.getpid()}); left to it" in capsys.readouterr().out
        assert (run.path / "checkpoints" / "step_300.pt").exists() and not paper_grid.recorded(_args(*grid), run)
    finally:
        held.close()
    with paper_grid.run_owned(run) as mine:  # another grid evaluating it, its train ended
        assert mine
        assert paper_grid.main(grid) == 0
        assert "(another grid); left to it" in capsys.readouterr().out


def test_a_result_of_other_settings_is_never_overwritten(tmp_path):
    args = _args("--runs", str(tmp_path / "runs"), "--results-repo", str(tmp_path), "--seeds", "0")
    run = paper_grid.grid(args)[0]
    write_result(args, run, {"C0": [700.0]})
    assert paper_grid.recorded(args, run)
    assert paper_grid.recorded(_args("--runs", str(tmp_path / "runs"), "--results-repo", str(tmp_path),
                                     "--seeds", "0", "--threads", "1"), run)  # how it runs is not what it is
    with pytest.raises(SystemExit, match=r"other settings \(steps\)"):
        paper_grid.recorded(_args("--runs", str(tmp_path / "runs"), "--results-repo", str(tmp_path),
                                  "--seeds", "0", "--frames", "50000"), run)
    assert not paper_grid.recorded(_args("--runs", str(tmp_path / "runs"), "--results-repo", str(tmp_path),
                                         "--seeds", "0", "--scale", "paper"), run)  # each scale its own place
    with pytest.raises(SystemExit, match="other settings.*episodes"):
        paper_grid.recorded(_args("--runs", str(tmp_path / "runs"), "--results-repo", str(tmp_path),
                                  "--seeds", "0", "--final-episodes", "5"), run)


def test_the_deviations_name_what_departs_from_table_f():
    rows = {row[0]: row for row in paper_grid.deviations(_args("--scale", "paper"), "cartpole_swingup")}
    assert rows["random steps first"][1:3] == ("25000", "1000")
    assert "100k frames" in rows["budget"][2]
    assert not set(CPU_SCALE) & set(rows)  # the paper scale keeps table F's network and optimizer
    paper_budget = paper_grid.deviations(_args("--scale", "paper", "--frames", "500000"), "cartpole_swingup")
    assert "budget" not in {r[0] for r in paper_budget}
    cpu = {row[0]: row for row in paper_grid.deviations(_args(), "cartpole_swingup")}
    for name in (*CPU_SCALE, "batch_size"):  # each departure of the cpu scale is a row with its reason
        assert cpu[name][1] != cpu[name][2] and cpu[name][3], name
    assert cpu["image_size"][1:3] == ("84", "64") and cpu["agent.lr"][1:3] == ("0.0003", "0.001")


def test_the_section_is_rebuilt_from_the_recorded_files_alone(tmp_path):
    """No run directory, no checkpoint: only each run's result.json and eval.csv."""
    args = _args("--runs", str(tmp_path / "gone"), "--results-repo", str(tmp_path), "--seeds", "0", "1", "2",
                 "--reps", "50")
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "results.md").write_text("# Results\n\nby hand\n")
    good = {d: [900.0 - 50 * i] * 3 for i, d in enumerate(paper_grid.DOMAINS)}
    poor = {d: [800.0 - 150 * i] * 3 for i, d in enumerate(paper_grid.DOMAINS)}
    for run in paper_grid.grid(args):
        returns = {d: [v + run.seed for v in r] for d, r in (good if run.algo == "vibr" else poor).items()}
        write_result(args, run, returns)
    written = paper_grid.report(args, "cartpole_swingup")
    out = paper_grid.results_dir(args, "cartpole_swingup")
    assert {p.name for p in written} >= {"episodes.json", "summary.json", "summary.md", "curriculum.png",
                                         "sample_efficiency.png", "view_disagreement.png", "grid.json", "results.md"}
    summary = json.loads((out / "grid.json").read_text())
    assert summary["runs_per_algo"] == {a: [f"{a}-seed{s}" for s in (0, 1, 2)] for a in ("vibr", "erm", "drq")}
    assert (summary["episodes_per_domain"], summary["domains"]) == (10, list(paper_grid.DOMAINS))
    assert summary["final_return"]["vibr-seed2"]["C4"] == 702.0
    episodes = json.loads((out / "episodes.json").read_text())
    assert {r["source"] for r in episodes["runs"]} == {
        f"docs/results/paper_grid/cpu/cartpole_swingup/runs/{r.key}" for r in paper_grid.grid(args)}
    text = (tmp_path / "docs" / "results.md").read_text()
    assert text.startswith("# Results\n\nby hand\n")  # the rest of the page is kept
    section = text.split("<!-- paper_grid:cpu:cartpole_swingup:begin -->")[1]
    assert "vibr's iqm on C1-C4" in section and "higher than erm's" in section  # the verdict, from the intervals
    assert "| vibr-seed1 | 901.0 | 851.0 |" in section and "in 3 of its 3 recorded runs" in section
    assert "Incomplete" not in section
    (out / "runs" / "drq-seed2" / paper_grid.RESULT).unlink()  # a run not recorded yet: the section says so
    paper_grid.report(args, "cartpole_swingup")
    assert "Incomplete: 8 of the grid's 9 runs" in (tmp_path / "docs" / "results.md").read_text()
    for seed in (1, 2):  # drq with one run: no verdict, though the point intervals would seem to separate
        (out / "runs" / f"drq-seed{seed}" / paper_grid.RESULT).unlink(missing_ok=True)
    paper_grid.report(args, "cartpole_swingup")
    section = (tmp_path / "docs" / "results.md").read_text()
    assert "No verdict against drq: a single recorded run." in section and "than drq's" not in section
    assert "higher than erm's" in section  # erm has its three
    for seed in (1, 2):
        (out / "runs" / f"vibr-seed{seed}" / paper_grid.RESULT).unlink()
    paper_grid.report(args, "cartpole_swingup")
    section = (tmp_path / "docs" / "results.md").read_text()
    assert "Not yet: vibr has a single recorded run" in section and "higher than" not in section


def test_a_grid_of_further_algos_adds_to_the_section_and_keeps_the_comparison(tmp_path):
    """The issue's fm, curl, spr and dbc run as a grid of their own (``--algos fm curl``); the
    section it rebuilds keeps every recorded run of the comparison beside its own."""
    base = ("--runs", str(tmp_path / "gone"), "--results-repo", str(tmp_path), "--reps", "50")
    comparison = _args(*base, "--seeds", "0", "1")
    further = _args(*base, "--seeds", "0", "1", "--algos", "fm", "curl")
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "results.md").write_text("# Results\n")
    for run in paper_grid.grid(comparison) + paper_grid.grid(further)[:1]:  # fm seed 0 only, so far
        write_result(comparison, run, {d: [700.0 - 100 * i + 50 * (run.algo == "vibr") + run.seed] * 3
                                       for i, d in enumerate(paper_grid.DOMAINS)})
    paper_grid.report(further, "cartpole_swingup")
    out = paper_grid.results_dir(further, "cartpole_swingup")
    assert json.loads((out / "grid.json").read_text())["runs_per_algo"] == {
        "fm": ["fm-seed0"], "vibr": ["vibr-seed0", "vibr-seed1"], "erm": ["erm-seed0", "erm-seed1"],
        "drq": ["drq-seed0", "drq-seed1"]}
    section = (tmp_path / "docs" / "results.md").read_text()
    assert "Incomplete: 1 of the grid's 4 runs" in section
    assert "other `--algos` and `--seeds`: vibr seeds 0, 1; erm seeds 0, 1; drq seeds 0, 1." in section
    assert "| vibr-seed1 |" in section and "| fm-seed0 |" in section
    assert "than erm's" in section and "No verdict against fm" in section
    paper_grid.report(comparison, "cartpole_swingup")
    section = (tmp_path / "docs" / "results.md").read_text()
    assert "Incomplete" not in section and "other `--algos` and `--seeds`: fm seed 0." in section


def test_a_beta_variant_is_a_run_of_its_own_and_the_tasks_beta_is_the_plain_vibr_run(tmp_path, capsys):
    """--betas: vibr at each beta under a key of its own, its beta in its train values and its
    recorded settings; cartpole's own beta 1 is the plain vibr run, which stays recorded as it was."""
    grid = ["--runs", str(tmp_path / "runs"), "--results-repo", str(tmp_path), "--seeds", "0", "--algos", "erm",
            "--betas", "0.1", "1", "10"]
    args = _args(*grid)
    runs = paper_grid.grid(args)
    assert [r.key for r in runs] == ["erm-seed0", "vibr-beta0.1-seed0", "vibr-seed0", "vibr-beta10-seed0"]
    erm, low, plain, high = runs
    assert [paper_grid.run_settings(args, r)["agent.beta"] for r in runs] == [-1.0, 0.1, -1.0, 10.0]
    assert low.path == tmp_path / "runs" / "cartpole_swingup" / "vibr-beta0.1-seed0"
    assert paper_grid.main([*grid, "--print-commands"]) == 0
    configs = {}
    for line in capsys.readouterr().out.strip().splitlines():
        words = shlex.split(line)
        config = parse_args(["--config", words[words.index("--config") + 1]])
        configs[Path(words[words.index("--run-dir") + 1]).name] = config.agent
    assert {k: (a.algo, a.beta) for k, a in configs.items()} == {
        "erm-seed0": ("erm", -1.0), "vibr-beta0.1-seed0": ("vibr", 0.1), "vibr-seed0": ("vibr", -1.0),
        "vibr-beta10-seed0": ("vibr", 10.0)}
    write_result(args, plain, {"C0": [700.0]})
    write_result(args, low, {"C0": [600.0]})
    assert paper_grid.recorded(args, plain) and paper_grid.recorded(args, low)
    assert not paper_grid.recorded(args, high)
    assert [r["dir"].name for r in paper_grid.load_results(args, "cartpole_swingup")] == ["vibr-seed0"]
    assert [paper_grid.variant_beta(r) for r in paper_grid.read_results(args, "cartpole_swingup")] == [0.1, None]
    moved = paper_grid.result_path(args, high)  # vibr at beta 0.1 where beta 10 belongs: never taken for it
    moved.parent.mkdir(parents=True)
    moved.write_text(paper_grid.result_path(args, low).read_text())
    with pytest.raises(SystemExit, match=r"other settings \(agent.beta\)"):
        paper_grid.recorded(args, high)
    with pytest.raises(SystemExit):
        _args("--betas", "0")  # erm's


def test_updates_are_thinned_to_window_means_with_the_last_step():
    rows = "".join(f"{25 * (i + 1)},{i},{'' if i == 4 else 2 * i}\n" for i in range(1200))
    text = paper_grid.thin_updates("step,critic_loss,residual_var\n" + rows + "30025,1", rows=500)
    lines = text.strip().splitlines()
    assert lines[0] == "step,critic_loss,residual_var" and len(lines) == 1 + 400  # 3 rows each
    assert lines[1] == "75,1,2" and lines[2] == "150,4,8"  # (6 + 10) / 2: the empty cell is not a zero
    assert lines[-1] == "30000,1198,2396"  # the cut last row is left out
    assert paper_grid.thin_updates("step,x\n25,1\n") == "step,x\n25,1\n"


def test_commit_commits_exactly_the_files_it_is_given(tmp_path):
    def git(*words: str) -> str:
        return subprocess.run(["git", "-C", str(tmp_path), *words], check=True, capture_output=True,
                              text=True).stdout

    git("init", "-q")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-q", "--allow-empty", "-m", "start")
    (tmp_path / "mine.txt").write_text("staged by someone else\n")
    (tmp_path / ".gitignore").write_text("runs/\n")  # run directories, as a checkout ignores them
    git("add", "mine.txt")
    result = tmp_path / "docs" / "runs" / "result.json"  # a result's folder of that name is committed all the same
    result.parent.mkdir(parents=True)
    result.write_text("{}\n")
    env = {"GIT_AUTHOR_NAME": "t", "GIT_AUTHOR_EMAIL": "t@t", "GIT_COMMITTER_NAME": "t", "GIT_COMMITTER_EMAIL": "t@t"}
    with pytest.MonkeyPatch.context() as mp:
        for k, v in env.items():
            mp.setenv(k, v)
        paper_grid.commit(tmp_path, [result], "results: one run")
        paper_grid.commit(tmp_path, [result], "results: nothing new")  # unchanged: no empty commit
    assert git("log", "--format=%s").splitlines() == ["results: one run", "start"]
    assert git("show", "--name-only", "--format=", "HEAD").split() == ["docs/runs/result.json"]
    assert git("diff", "--cached", "--name-only").split() == ["mine.txt"]  # still staged, not committed


def write_result(args, run, returns: dict[str, list[float]]) -> Path:
    """A run's result.json and eval.csv as ``paper_grid.record`` writes them."""
    path = paper_grid.result_path(args, run)
    path.parent.mkdir(parents=True, exist_ok=True)
    settings = {"train": paper_grid.run_settings(args, run), "evaluation": paper_grid.evaluation_settings(args),
                "view_episodes": 2}
    path.write_text(json.dumps({
        "task": run.task, "algo": run.algo, "seed": run.seed, "scale": args.scale, "settings": settings,
        "commit": "abc", "machine": "test cpu", "training": {"wall_s": 60.0, "updates_per_s": 5.0,
                                                            "random_return": 25.0},
        "evaluation": {"algo": run.algo, "task": run.task, "step": 12_500, "camera": 0, "returns": returns},
        "view_disagreement": {d: {"q": 0.1, "action": 0.2} for d in paper_grid.DOMAINS[1:]}}))
    (path.parent / "eval.csv").write_text("step,frames,domain,episode,return,length\n" + "".join(
        f"{s},{s * 8},{d},0,{s / 20 + run.seed},125\n" for s in (2500, 5000) for d in ("C0", "C2")))
    return path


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


def test_results_lock_holds_off_another_grid_writing_the_same_checkout(tmp_path):
    # Two grids that commit to one checkout each rewrite their task's part of docs/results.md:
    # while one holds the lock, another process cannot take it.
    subprocess.run(["git", "init", "-q", str(tmp_path)], check=True)
    lock = tmp_path / ".git" / "paper_grid.lock"
    probe = [sys.executable, "-c", "import fcntl, sys; f = open(sys.argv[1], 'a'); "
             "fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)", str(lock)]
    with paper_grid.results_lock(tmp_path):
        assert subprocess.run(probe, capture_output=True).returncode != 0  # BlockingIOError
    assert subprocess.run(probe, capture_output=True).returncode == 0
