"""The ROS-free training loop on a real in-process World: rollout, run directory, resume,
and the one configuration that flags, YAML files and ROS parameters share."""

from __future__ import annotations

import csv
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from vibr_learner.training.export import load_policy
import vibr_params
from vibr_learner.training.config import (CPU_SCALE, FIELD_NAMES, PRESETS, TrainConfig, build_parser, from_mapping,
                                          load_yaml, parse_args)
from vibr_learner.training.run_dir import CsvLog, RunDir, RunDirBusy, holder
from vibr_learner.training.loop import StepTimeout, Trainer, TrainingError

REPO = Path(__file__).resolve().parents[1]
IMAGE = 48  # small frames keep the agent's updates cheap


@pytest.fixture(scope="module")
def world():
    from vibr_sim.world import World

    w = World("cartpole_swingup", ["C0", "C2"], image_size=IMAGE, seed=3)
    yield w
    w.close()


def tiny(**overrides) -> TrainConfig:
    base = dict(task="cartpole_swingup",
                steps=160, initial_steps=100, updates_per_step=0.1, batch_size=8, replay_capacity=600,
                eval_every=0, eval_episodes=1, checkpoint_every=60, eval_domains=["C0"], final_eval_domains=[],
                image_size=IMAGE,
                progress=False, device="cpu")
    base.update(overrides)
    return from_mapping(base).resolve(cuda_available=False)


# --- rollout -----------------------------------------------------------------------------
def test_run_episode_feeds_chosen_views_and_reports_every_step(world):
    from vibr_learner.training.rollout import run_episode

    shapes, seen = [], []
    result = run_episode(world, lambda stacks: (shapes.append(stacks.shape), np.zeros(1))[1], frame_stack=3,
                         views=[1], reset_kwargs={"seed": 5}, on_step=lambda step, a: seen.append(a is None) and False)
    assert result.completed and result.length == 1000 // world.action_repeat
    assert set(shapes) == {(1, 9, IMAGE, IMAGE)}
    assert seen[0] is True and not any(seen[1:]) and len(seen) == result.length + 1

    stopped = run_episode(world, lambda s: np.zeros(1), 3, on_step=lambda step, a: step.step_index >= 7)
    assert not stopped.completed and stopped.length == 7


class SplitStepWorld:
    """A World stepped in two halves, as the learner node's simulators are (``step_async`` sends,
    ``step_wait`` receives); records the order of calls."""

    def __init__(self, world, calls: list[str], name: str) -> None:
        self.world, self.calls, self.name, self._action = world, calls, name, None

    def __getattr__(self, name):
        return getattr(self.world, name)

    @property
    def control_period_s(self) -> float:
        return self.world.action_repeat * self.world.control_timestep

    def step(self, action):
        raise AssertionError("an environment with step_async is stepped in two halves")

    def step_async(self, action) -> None:
        self.calls.append(f"send {self.name}")
        self._action = action

    def step_wait(self):
        self.calls.append(f"receive {self.name}")
        return self.world.step(self._action)


def test_the_loop_acts_for_every_environment_then_updates_while_they_step(world, tmp_path):
    from vibr_sim.world import World

    calls: list[str] = []
    with World("cartpole_swingup", ["C0", "C2"], image_size=IMAGE, seed=4) as other:
        envs = [SplitStepWorld(world, calls, "a"), SplitStepWorld(other, calls, "b")]
        config = tiny(steps=40, initial_steps=20, updates_per_step=0.5, agent={"hidden_dim": 64}, checkpoint_every=0,
                      eval_domains=[])
        trainer = Trainer(config, envs, RunDir(tmp_path / "run"))
        update = trainer.agent.update
        trainer.agent.update = lambda batch: calls.append("update") or update(batch)
        summary = trainer.train()
    rounds = [calls[i:i + 4] for i in range(0, len(calls), 4) if calls[i] != "update"]
    learning = [c for c in (calls[i:i + 5] for i in range(0, len(calls), 5)) if "update" in c]
    assert calls[:4] == ["send a", "send b", "receive a", "receive b"]  # random steps: no update
    assert len(rounds) >= 10 and learning  # 10 random rounds, then 10 rounds of one update each
    assert calls[-5:] == ["send a", "send b", "update", "receive a", "receive b"]  # act, update, step
    assert summary["steps"] == 40 and summary["updates"] == 10  # 0.5 per step of either environment
    assert [e["steps"] for e in summary["environments"]] == [20, 20]


def test_replay_feed_keeps_each_of_interleaved_episodes_in_one_piece():
    from vibr_learner.training.collection import ReplayFeed
    from vibr_learner.training.replay import MultiViewReplay

    replay = MultiViewReplay(capacity=500, num_views=1, frame_shape=(4, 4, 3), action_dim=1, frame_stack=3)
    feed = ReplayFeed(replay, streams=3)
    lengths = {0: [7, 5], 1: [4, 9, 3], 2: [12]}  # episodes of each stream, of different lengths
    plan = {s: [t for n in episodes for t in range(n + 1)] for s, episodes in lengths.items()}
    tick = 0
    while any(plan.values()):
        for stream in (0, 1, 2):
            if not plan[stream] or (stream == 2 and tick % 2):  # stream 2 is slower
                continue
            t = plan[stream].pop(0)
            frame = np.full((1, 4, 4, 3), 10 * stream + 1, np.uint8)
            frame[0, 0, 0, 1] = t  # which stream and step this frame is
            feed.add(stream, frame, None if t == 0 else np.array([stream + t / 100], np.float32), float(t), 1.0,
                     first=t == 0)
            if plan[stream] and plan[stream][0] == 0 or not plan[stream]:
                feed.end(stream)
        tick += 1
    feed.flush()
    index = replay.transitions()
    assert len(index) == sum(sum(e) for e in lengths.values())  # every transition, none twice
    batch = replay.batch(index)
    obs, nxt = batch["obs"].numpy()[:, 0], batch["next_obs"].numpy()[:, 0]  # [N, 3 * 3, 4, 4]
    stream, step = (nxt[:, 6, 0, 0].astype(int) - 1) // 10, nxt[:, 7, 0, 0].astype(int)
    assert np.array_equal(batch["reward"].numpy(), step) and step.min() >= 1
    assert np.allclose(batch["action"].numpy()[:, 0], stream + step / 100)  # the action that led there
    for k in range(3):  # obs stacks end one step earlier, in the same stream, clipped at the start
        assert np.array_equal((obs[:, 3 * k, 0, 0].astype(int) - 1) // 10, stream)
        assert np.array_equal(obs[:, 3 * k + 1, 0, 0], np.maximum(step - 3 + k, 0))


def test_a_streams_stacks_built_late_are_those_built_at_every_step():
    from vibr_learner.training.collection import Stream
    from vibr_learner.observations.frames import FrameStack

    views = [np.full((2, 4, 4, 3), t, np.uint8) for t in range(6)]
    for late in range(6):  # the first stacks() call after step `late`
        stream, eager = Stream(0, None, "s", frame_stack=3), FrameStack(3)
        for t, v in enumerate(views):
            stream.observe(v, first=t == 0)
            expected = eager.reset(v) if t == 0 else eager.push(v)
            if t >= late:
                assert np.array_equal(stream.stacks(), expected), (late, t)


def test_batched_acting_is_the_agents_acting_rule_per_observation(world, tmp_path):
    agent = Trainer(tiny(agent={"hidden_dim": 64}), [world], RunDir(tmp_path / "run")).agent
    stacks = np.random.default_rng(0).integers(0, 255, size=(3, 2, 9, IMAGE, IMAGE), dtype=np.uint8)
    deterministic = agent.act_batch(stacks, explore=False)
    assert deterministic.shape == (3, 1)
    for n in range(3):
        assert np.allclose(deterministic[n], agent.act(stacks[n], explore=False), atol=1e-6)
    state = agent.generator.get_state()
    batched = agent.act_batch(stacks, explore=True)  # one noise draw for all 3 x 2 candidates
    agent.generator.set_state(state)  # the same noise, drawn per observation (equal for so few)
    for n in range(3):
        assert np.allclose(batched[n], agent.act(stacks[n], explore=True), atol=1e-6)


def test_the_runs_seed_seeds_the_replays_sampling(world, tmp_path):
    """Seeds of a grid differ in which transitions their updates sample, not only in their nets."""
    states = [Trainer(tiny(seed=seed), [world], RunDir(tmp_path / f"run{seed}")).replay.rng.bit_generator.state
              for seed in (0, 1, 1)]
    assert states[0] != states[1] and states[1] == states[2]


# --- training, run directory, resume -----------------------------------------------------
def test_trainer_leaves_results_and_resumes_after_a_crash(world, tmp_path):
    from vibr_learner.training.export import load_policy

    run = RunDir(tmp_path / "run")
    logs: list[str] = []
    summary = Trainer(tiny(), [world], run, log=logs.append).train()
    assert summary["steps"] == 160 and summary["updates"] == 6
    for name in ("train.csv", "eval.csv", "updates.csv", "curve.png", "policy.pt", "summary.json"):
        assert (run.path / name).stat().st_size > 0, name
    assert run.checkpoint_steps() == [160, 120]  # the last two are kept
    assert any((run.path / "tb").iterdir())
    eval_rows = run.eval_log.rows()
    assert [r["domain"] for r in eval_rows] == ["C0"] and int(eval_rows[0]["step"]) == 160
    policy = load_policy(run.policy_path, device="cpu")
    assert policy.metadata["task"] == "cartpole_swingup" and policy.metadata["step"] == 160
    action = policy.act(np.zeros((1, 9, IMAGE, IMAGE), np.uint8))
    assert action.shape == (1,) and -1.0 <= action[0] <= 1.0

    # A crash after the checkpoint of step 120: the newest checkpoint never landed, a metrics
    # row was logged after the checkpoint and the last row was cut in half.
    run.checkpoint_path(160).unlink()
    run.replay_path(160).unlink()
    with open(run.path / "train.csv", "a") as f:
        f.write("170,1360,9,0,12.")
    run.close()

    run2 = RunDir(tmp_path / "run")
    trainer = Trainer(tiny(steps=200), [world], run2, log=logs.append)
    assert trainer.restore() == 120
    assert trainer.state.step == 120 and trainer.state.updates == 2 and len(trainer.replay) > 0
    summary = trainer.train()
    assert summary["resumed_from"] == 120 and summary["steps"] == 200 and summary["updates"] == 10
    steps = [int(r["step"]) for r in run2.train_log.rows()]
    assert steps == sorted(steps) and len(set(steps)) == len(steps) and steps[-1] == 200
    with open(run2.path / "train.csv") as f:
        assert all(len(row) == 8 for row in csv.reader(f))  # no cut row left


def test_a_finished_run_continued_for_more_steps_does_not_evaluate_its_last_step_twice(world, tmp_path):
    run = RunDir(tmp_path / "run")
    # A checkpoint, then the final evaluation, at 160.
    Trainer(tiny(eval_every=160, agent={"hidden_dim": 64}), [world], run).train()
    run.close()
    run2 = RunDir(tmp_path / "run")
    trainer = Trainer(tiny(steps=300, eval_every=160, agent={"hidden_dim": 64}), [world], run2)
    assert trainer.agent.critic.q1[0].out_features == 64  # hidden_dim reaches the agent's heads
    assert trainer.restore() == 160
    trainer.train()  # its first episode ends at 285: past the checkpoint's next_eval (160), not a new one's
    assert sorted({int(r["step"]) for r in run2.eval_log.rows()}) == [160, 300]


def test_a_finished_run_continued_evaluates_a_whole_interval_after_its_final_evaluation(world, tmp_path):
    """Its last periodic evaluation (250) left the next due at 380; the final one (260) moves it to 390."""
    config = dict(eval_every=130, checkpoint_every=130, agent={"hidden_dim": 64})
    first = RunDir(tmp_path / "run")
    Trainer(tiny(steps=260, **config), [world], first).train()
    first.close()
    run = RunDir(tmp_path / "run")
    trainer = Trainer(tiny(steps=600, **config), [world], run)
    assert trainer.restore() == 260
    trainer.train()  # episodes end at 385 (< 390: no evaluation), 510, 600
    assert sorted({int(r["step"]) for r in run.eval_log.rows()}) == [250, 260, 510, 600]


def test_the_final_evaluation_runs_the_curriculum_once_after_the_periodic_domains(world, tmp_path):
    config = tiny(steps=130, eval_every=125, eval_domains=["C0"], final_eval_domains=["C0", "C1", "C4"])
    run = RunDir(tmp_path / "run")
    summary = Trainer(config, [world], run).train()
    run.close()
    rows = [(int(r["step"]), r["domain"]) for r in run.eval_log.rows()]
    assert rows == [(125, "C0"), (130, "C0"), (130, "C1"), (130, "C4")]
    assert list(summary["eval"]) == ["C0", "C1", "C4"]
    again = RunDir(tmp_path / "run")  # a finished run resumed: nothing owed, the same means
    trainer = Trainer(config, [world], again)
    assert trainer.restore() == 130
    assert trainer.train()["eval"] == summary["eval"] and len(again.eval_log.rows()) == len(rows)


class StopDuringEvaluation:
    """The world, except that the trainer is asked to stop once evaluation episode ``at`` has
    begun (SIGINT while the curriculum runs, as the grid's pause for CI does)."""

    def __init__(self, world, at: int) -> None:
        self.world, self.at, self.evaluations, self.trainer = world, at, 0, None

    def __getattr__(self, name):
        return getattr(self.world, name)

    def reset(self, **kwargs):
        step = self.world.reset(**kwargs)
        if kwargs.get("split") == "eval":
            self.evaluations += 1
            if self.evaluations == self.at:
                self.trainer.request_stop()
        return step


def test_an_evaluation_cut_by_a_stop_runs_again_whole_after_the_resume(world, tmp_path):
    # The stop comes in the second C0 episode of the evaluation at 125: one C0 episode is logged,
    # none of C2. Resumed, that evaluation runs again whole at the next episode's end, and the
    # cut episode is not counted.
    config = dict(steps=260, eval_every=125, eval_episodes=2, eval_domains=["C0", "C2"], checkpoint_every=500)
    cut = StopDuringEvaluation(world, at=2)
    trainer = Trainer(tiny(**config), [cut], RunDir(tmp_path / "run"))
    cut.trainer = trainer
    assert trainer.train()["stopped"]
    trainer.run.close()
    assert [(int(r["step"]), r["domain"]) for r in trainer.run.eval_log.rows()] == [(125, "C0")]

    run = RunDir(tmp_path / "run")
    resumed = Trainer(tiny(**config), [world], run)
    assert resumed.restore() == 125
    assert run.eval_log.rows() == []  # the cut evaluation left the log
    resumed.train()
    run.close()
    rows = [(int(r["step"]), r["domain"], int(r["episode"])) for r in run.eval_log.rows()]
    first = rows[0][0]
    assert first > 125  # the next episode's end after the resume
    assert rows == [(first, "C0", 0), (first, "C0", 1), (first, "C2", 0), (first, "C2", 1),
                    (260, "C0", 0), (260, "C0", 1), (260, "C2", 0), (260, "C2", 1)]


def test_a_final_evaluation_cut_by_a_stop_owes_its_cut_domain_again(world, tmp_path):
    config = dict(steps=130, eval_every=0, eval_episodes=2, eval_domains=["C0"], final_eval_domains=["C0", "C1"],
                  checkpoint_every=500)
    cut = StopDuringEvaluation(world, at=4)  # the second C1 episode of the final evaluation
    trainer = Trainer(tiny(**config), [cut], RunDir(tmp_path / "run"))
    cut.trainer = trainer
    trainer.train()
    trainer.run.close()
    run = RunDir(tmp_path / "run")
    resumed = Trainer(tiny(**config), [world], run)
    assert resumed.restore() == 130
    summary = resumed.train()
    run.close()
    rows = [(int(r["step"]), r["domain"], int(r["episode"])) for r in run.eval_log.rows()]
    assert rows == [(130, "C0", 0), (130, "C0", 1), (130, "C1", 0), (130, "C1", 1)]  # C1 once, whole
    assert set(summary["eval"]) == {"C0", "C1"}


class StopDuringStep:
    """The world, except that its step call number ``at`` never answers: the trainer is asked to
    stop while that step is computed and the step times out, as under SIGTERM over ROS."""

    def __init__(self, world, at: int) -> None:
        self.world, self.at, self.calls, self.trainer = world, at, 0, None

    def __getattr__(self, name):
        return getattr(self.world, name)

    def step(self, action):
        self.calls += 1
        if self.calls == self.at:
            self.trainer.request_stop()
            raise StepTimeout("no step: stopping")
        return self.world.step(action)


@pytest.mark.parametrize("updates_per_step", [2.0, 0.5])
def test_a_run_stopped_during_a_step_resumes_with_exactly_its_updates(world, tmp_path, updates_per_step):
    config = dict(steps=60, initial_steps=20, agent={"hidden_dim": 64}, updates_per_step=updates_per_step)
    env = StopDuringStep(world, at=31)  # learning starts after step 20; step 31 never arrives
    trainer = env.trainer = Trainer(tiny(**config), [env], RunDir(tmp_path / "run"))
    summary = trainer.train()
    assert summary["stopped"] and summary["steps"] == 30 and summary["failed_episodes"] == 0
    trainer.run.close()
    resumed = Trainer(tiny(**config), [world], RunDir(tmp_path / "run"))
    assert resumed.restore() == 30
    summary = resumed.train()
    assert summary["steps"] == 60 and summary["updates"] == int((60 - 20) * updates_per_step)


def test_spr_trains_on_the_replays_sequences_and_its_learner_resumes_from_the_checkpoint(world, tmp_path):
    import torch

    run = RunDir(tmp_path / "run")
    trainer = Trainer(tiny(agent={"algo": "spr"}), [world], run)
    summary = trainer.train()
    assert summary["updates"] == 6
    with open(run.path / "updates.csv") as f:
        assert "spr_loss" in f.readline().split(",")
    run.close()
    resumed = Trainer(tiny(agent={"algo": "spr"}), [world], RunDir(tmp_path / "run"))
    assert resumed.restore() == 160
    mine, theirs = resumed.agent.representation.state_dict(), trainer.agent.representation.state_dict()
    assert all(torch.equal(a, b) for a, b in zip(mine["nets"].values(), theirs["nets"].values()))
    assert mine["opt"]["state"][0]["step"] == theirs["opt"]["state"][0]["step"] == 6


def test_a_corrupt_checkpoint_falls_back_to_the_previous_one(world, tmp_path):
    run = RunDir(tmp_path / "run")
    Trainer(tiny(steps=120, checkpoint_every=60, initial_steps=200), [world], run).train()
    newest = run.checkpoint_path(120)
    newest.write_bytes(newest.read_bytes()[:100])
    logs: list[str] = []
    assert Trainer(tiny(steps=180), [world], run, log=logs.append).restore() == 60
    assert any("step 120" in m and str(newest) in m for m in logs)

    for step in run.checkpoint_steps():
        run.checkpoint_path(step).write_bytes(b"garbage")
    with pytest.raises(TrainingError, match="no usable checkpoint"):
        Trainer(tiny(), [world], run).restore()


def test_views_must_match_the_configured_observers(world, tmp_path):
    with pytest.raises(ValueError, match="3 observers"):
        Trainer(tiny(observers=["C0", "C1", "C2"]), [world], RunDir(tmp_path))


def test_the_agent_takes_its_hyperparameters_from_the_train_config(world, tmp_path):
    overrides = dict(algo="drq", beta=0.1, lr=1e-3, tau=0.01, hidden_dim=64, critic_grad_clip=5.0, target_encoder=True)
    trainer = Trainer(tiny(agent=overrides, seed=7), [world], RunDir(tmp_path / "run"))
    agent = trainer.agent.config
    assert (agent.algo, agent.beta, agent.lr, agent.tau, agent.hidden_dim, agent.critic_grad_clip,
            agent.target_encoder, agent.seed) == ("drq", 0.1, 1e-3, 0.01, 64, 5.0, True, 7)
    assert {group["lr"] for opt in (trainer.agent.actor_opt, trainer.agent.critic_opt, trainer.agent.alpha_opt)
            for group in opt.param_groups} == {1e-3}
    assert Trainer(tiny(), [world], RunDir(tmp_path / "run2")).agent.config.beta == 1.0  # cartpole: the paper's default
    with pytest.raises(ValueError, match="agent.tau=0"):
        tiny(agent={"tau": 0.0})


def test_csv_log_truncates_to_a_step(tmp_path):
    log = CsvLog(tmp_path / "m.csv", ("step", "value"))
    for step in (1, 2, 3):
        log.append({"step": step, "value": step / 3})
    log.truncate(2)
    assert [r["step"] for r in log.rows()] == ["1", "2"]
    log.append({"step": 3, "value": 0.5})
    assert [r["step"] for r in log.rows()] == ["1", "2", "3"]


# --- configuration -----------------------------------------------------------------------
def test_a_run_dir_has_one_writer_and_is_free_once_it_closes(tmp_path):
    # A second train of the same run (a resume typed twice, two grids) is refused with the pid
    # of the one that holds it, whether it is another process or this one.
    run = RunDir(tmp_path / "run")
    run.hold()
    assert holder(run.path) == os.getpid()
    other = subprocess.run([sys.executable, "-c", "import sys; from vibr_learner.training.run_dir import RunDir; "
                            "RunDir(sys.argv[1]).hold()", str(run.path)], capture_output=True, text=True)
    assert other.returncode != 0
    assert f"is being trained by another process (pid {os.getpid()})" in other.stderr
    with pytest.raises(RunDirBusy, match=str(os.getpid())):
        RunDir(run.path).hold()
    run.close()
    assert holder(run.path) is None
    again = RunDir(run.path)
    again.hold()  # free again: a resume after the run ended
    again.close()


def test_flags_override_yaml_and_presets_fill_the_budget(tmp_path):
    cfg_file = tmp_path / "c.yaml"
    cfg_file.write_text("steps: 50\nagent: {algo: drq, lr: 0.001}\nobservers: [C0, C3]\n")
    config = parse_args(["--config", str(cfg_file), "--steps", "70", "--preset", "cpu", "--no-progress",
                         "--agent.lr", "0.002"])
    assert (config.steps, config.agent.algo, config.observers, config.progress) == (70, "drq", ["C0", "C3"], False)
    assert config.agent.lr == 0.002  # the flag over the file, the file's algo kept
    resolved = config.resolve(cuda_available=False)
    assert resolved.steps == 70 and resolved.batch_size == PRESETS["cpu"]["batch_size"]
    assert TrainConfig().resolve(cuda_available=True).preset == "paper"
    assert TrainConfig().resolve(cuda_available=True).updates_per_step == 1.0


def test_the_cpu_preset_sets_its_scale_where_no_parameter_is_given(tmp_path):
    from vibr_learner.training.run_dir import RunDir

    cpu = TrainConfig().resolve(cuda_available=False)
    assert cpu.preset == "cpu" and {n: vibr_params.value(cpu, n) for n in CPU_SCALE} == CPU_SCALE
    paper = TrainConfig().resolve(cuda_available=True)
    assert (paper.image_size, paper.agent.num_filters, paper.agent.lr, paper.n_step) == (84, 32, 3e-4, 1)
    # The paper's values given explicitly are kept, though they equal the defaults.
    given = parse_args(["--image-size", "84", "--agent.lr", "3e-4"]).resolve(cuda_available=False)
    assert (given.image_size, given.agent.lr, given.agent.num_filters, given.n_step) == (84, 3e-4, 16, 3)
    run = RunDir(tmp_path / "run")
    run.save_config(TrainConfig(preset="paper").resolve(cuda_available=False))
    run.close()
    again = run.load_config()  # a run's config is whole: resolving it again changes nothing
    assert again.resolve(cuda_available=False).to_dict() == again.to_dict()
    smoke = TrainConfig(preset="smoke").resolve(cuda_available=False)
    assert smoke.steps < cpu.steps and smoke.image_size == CPU_SCALE["image_size"]


def test_the_cpu_budget_is_100k_frames_of_the_task_and_the_default_task_ends_within_45_minutes():
    from vibr_learner.training.presets import CPU_FRAMES, DEFAULT_TASK
    from vibr_sim.tasks import TASKS

    default = TrainConfig().resolve(cuda_available=False)
    assert default.task == DEFAULT_TASK == "finger_spin"
    # finger_spin (action repeat 2): 100k frames, or 40 minutes of training if they come first.
    assert (default.steps, default.eval_every, default.checkpoint_every, default.time_limit_s) == (
        50_000, 10_000, 5000, 2400.0)
    assert default.final_eval_domains == ["C0", "C1", "C2", "C3", "C4"]
    for task, spec in TASKS.items():
        config = TrainConfig(task=task).resolve(cuda_available=False)
        assert config.steps * spec.action_repeat == CPU_FRAMES and config.eval_every * spec.action_repeat == 20_000
        assert config.time_limit_s == (2400.0 if task == DEFAULT_TASK else 0.0)
    assert TrainConfig(task="cartpole_swingup").resolve(False).steps == 12_500  # the comparison's budget
    # A suite task outside DCS keeps the table's budget; a flag wins over the task's.
    assert TrainConfig(task="hopper_stand").resolve(False).steps == PRESETS["cpu"]["steps"]
    assert parse_args(["--task", "walker_walk", "--steps", "99"]).resolve(False).steps == 99
    assert TrainConfig(task="walker_walk", preset="paper").resolve(False).steps == PRESETS["paper"]["steps"]


def test_bad_parameters_are_named(tmp_path):
    with pytest.raises(ValueError, match="unknown parameter 'stepz'"):
        from_mapping({"stepz": 3})
    with pytest.raises(ValueError, match="'steps'.*int"):
        from_mapping({"steps": "many"})
    with pytest.raises(ValueError, match="batch_size=0"):
        TrainConfig(batch_size=0).resolve(False)
    bad = tmp_path / "bad.yaml"
    bad.write_text("steps: [1\n")
    with pytest.raises(ValueError, match="cannot read config file"):
        load_yaml(bad)


def test_help_lists_every_parameter_with_its_default():
    text = build_parser().format_help()
    for name in FIELD_NAMES:
        assert "--" + name.replace("_", "-") in text
    n_step = "(paper: 1; DrQ-v2 uses 3) (default: 1; presets cpu and smoke: 3)"  # --n-step
    assert n_step in " ".join(text.split())
    assert "cpu: 12500, smoke: 1000, paper: 525000" in " ".join(text.split())
    assert "cpu: 0.0, smoke: 300.0, paper: 0.0" in " ".join(text.split())  # the training time limits


def test_the_time_limit_ends_training_with_its_results(world, tmp_path):
    run = RunDir(tmp_path / "run")
    summary = Trainer(tiny(steps=100_000, initial_steps=100_000, time_limit_s=2.0), [world], run).train()
    assert summary["time_limited"] and not summary["stopped"] and 0 < summary["steps"] < 100_000
    assert run.checkpoint_steps()[0] == summary["steps"] and run.policy_path.exists()
    assert int(run.eval_log.rows()[-1]["step"]) == summary["steps"]
    # The policy records the period it was trained at: cartpole's action repeat 8 x its 10 ms control timestep.
    assert load_policy(run.policy_path, "cpu").control_period_s == pytest.approx(0.08)


def test_the_exported_policy_names_the_environments_actuators_in_the_action_order(world, tmp_path):
    """An environment that names its actuators (a simulator's reset response) has them recorded in
    the policy, which the policy node matches a controller's joints to; one that does not, none."""
    named = SplitStepWorld(world, [], "named")
    named.actuator_names = ["cart_force"]
    config = tiny(steps=20, initial_steps=20, checkpoint_every=0, eval_domains=[])
    Trainer(config, [named], RunDir(tmp_path / "named")).train()
    assert load_policy(tmp_path / "named" / "policy.pt", "cpu").actuator_names == ["cart_force"]
    Trainer(config, [world], RunDir(tmp_path / "world")).train()  # a World names its model's actuators
    assert load_policy(tmp_path / "world" / "policy.pt", "cpu").actuator_names == ["slide"]
    unnamed = SplitStepWorld(world, [], "unnamed")
    unnamed.actuator_names = []  # a simulator that does not say
    Trainer(config, [unnamed], RunDir(tmp_path / "unnamed")).train()
    assert "actuator_names" not in load_policy(tmp_path / "unnamed" / "policy.pt", "cpu").metadata


def test_recorded_episodes_fill_the_replay_and_count_as_initial_collection(world, tmp_path):
    from vibr_learner.episodes import EpisodeWriter, episode_metadata

    rng = np.random.default_rng(0)
    step = world.reset(seed=11)
    meta = episode_metadata(task="cartpole_swingup", observers=world.observer_names, seed=11, num_views=2,
                            namespace="", episode_index=step.episode_index, action_repeat=world.action_repeat)
    with EpisodeWriter(tmp_path / "episode", meta, chunk_size=32 * 1024) as writer:  # several chunks to salvage
        for t in range(61):
            stamp = 1_000_000_000 + t * 1_000_000
            writer.write_step(step, stamp, task="cartpole_swingup", action_repeat=world.action_repeat)
            action = rng.uniform(-1, 1, size=1)
            writer.write_action(stamp, step.episode_index, step.step_index, action)
            step = world.step(action)
    trainer = Trainer(tiny(steps=20, initial_steps=50, checkpoint_every=0), [world], RunDir(tmp_path / "run"))
    assert trainer.load_dataset([str(writer.path)]) == 60  # 61 steps: 60 transitions
    summary = trainer.train()
    assert summary["updates"] == 2  # learning started at once: the dataset covered the initial 50

    broken = tmp_path / "broken.mcap"
    broken.write_bytes(writer.path.read_bytes()[:500])
    with pytest.raises(TrainingError, match="cannot read the dataset.*broken.mcap"):
        Trainer(tiny(), [world], RunDir(tmp_path / "run2")).load_dataset([str(broken)])

    half = tmp_path / "half.mcap"
    half.write_bytes(writer.path.read_bytes()[: writer.path.stat().st_size // 2])
    with pytest.raises(TrainingError, match="half.mcap.*--salvage"):
        Trainer(tiny(), [world], RunDir(tmp_path / "run3")).load_dataset([str(half)])
    salvaged = Trainer(tiny(salvage=True), [world], RunDir(tmp_path / "run4")).load_dataset([str(half)])
    assert 0 < salvaged < 60  # the complete messages before the cut, no more


@pytest.mark.parametrize("native", [True, False])
def test_cpu_presets_take_bf16_where_the_cpu_has_it_unless_given(native, monkeypatch):
    from vibr_learner.training import config as train_config

    monkeypatch.setattr(train_config, "native_bf16", lambda: native)
    for preset in ("cpu", "smoke"):
        resolved = from_mapping({"preset": preset}).resolve(cuda_available=False)
        assert resolved.agent.precision == ("bf16" if native else "fp32")
    assert from_mapping({"agent.precision": "fp32"}).resolve(cuda_available=False).agent.precision == "fp32"
    assert from_mapping({}).resolve(cuda_available=True).agent.precision == "fp32"  # paper, on CUDA
    assert from_mapping({"device": "cuda", "preset": "cpu"}).resolve(cuda_available=True).agent.precision == "fp32"
