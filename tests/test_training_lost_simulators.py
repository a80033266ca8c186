"""The training loop when a simulator goes away, without ROS: lost at its first failure while the
others train on, taken back at an episode start, the run's wait with none left
(``sim_patience_s``), and a simulator that cannot come back (``SimulatorGone``).

The environments are tiny fakes of a remote simulator (``parallel_steps``: their steps are awaited
in worker threads, as the ROS environment's are) whose link a test cuts and restores."""

from __future__ import annotations

import json
import threading
import time
from dataclasses import dataclass

import numpy as np
import pytest

from vibr_learner.training.collection import SimulatorGone
from vibr_learner.training import loop
from vibr_learner.training.config import from_mapping
from vibr_learner.training.loop import StepTimeout, Trainer
from vibr_learner.training.run_dir import RunDir

IMAGE = 16
EPISODE = 10  # steps of an episode
FAIL_AFTER_S = 0.05  # how long a wait on a cut link takes to fail (step_timeout_s, shortened)


@dataclass
class FakeStep:
    images: list
    reward: float
    discount: float
    last: bool


class Link:
    """A fake simulator behind a link: ``cut()`` makes its resets and steps time out, as a host that
    dropped off does, until ``restore()``; ``gone`` makes a try to take it back raise SimulatorGone."""

    parallel_steps = True
    num_views, action_dim, action_repeat, control_period_s = 2, 1, 1, 0.01
    action_low, action_high = np.array([-1.0]), np.array([1.0])

    def __init__(self, name: str) -> None:
        self.name = name
        self.up = threading.Event()
        self.up.set()
        self.gone: str | None = None
        self.resets = self.steps = 0
        self.cut_at_step: int | None = None  # cut itself when its step count reaches this
        self._index = 0

    def cut(self) -> None:
        self.up.clear()

    def restore(self) -> None:
        self.up.set()

    def _answer(self, last: bool) -> FakeStep:
        if not self.up.is_set():
            time.sleep(FAIL_AFTER_S)
            raise StepTimeout(f"{self.name}: nothing arrived")
        time.sleep(0.002)  # a simulator takes a moment
        images = [np.full((IMAGE, IMAGE, 3), self._index % 256, np.uint8) for _ in range(self.num_views)]
        return FakeStep(images, 1.0, 1.0, last)

    def recover(self) -> None:
        if self.gone:
            raise SimulatorGone(self.gone)

    def reset(self, **_) -> FakeStep:
        step = self._answer(False)
        self.resets += 1
        self._index = 0
        return step

    def step_async(self, action) -> None:
        pass

    def step_wait(self) -> FakeStep:
        if self.cut_at_step is not None and self.steps >= self.cut_at_step:
            self.cut_at_step = None
            self.cut()
        step = self._answer(self._index + 1 >= EPISODE)
        self._index += 1
        self.steps += 1
        return step


@pytest.fixture(autouse=True)
def quick_retries(monkeypatch):
    """Tries to take a lost simulator back every 20 ms (1 s in a run), to match the fakes' pace."""
    monkeypatch.setattr(loop, "RETRY_S", 0.02)


def config(**overrides):
    base = dict(steps=120, initial_steps=120, updates_per_step=0.0, batch_size=8, replay_capacity=1000,
                eval_every=0, eval_episodes=1, checkpoint_every=0, eval_domains=[], final_eval_domains=[],
                image_size=IMAGE,
                progress=False, device="cpu", agent={"hidden_dim": 32, "num_filters": 8, "feature_dim": 8})
    base.update(overrides)
    return from_mapping(base).resolve(cuda_available=False)


def train_in_thread(trainer: Trainer) -> tuple[threading.Thread, dict]:
    out: dict = {}
    thread = threading.Thread(target=lambda: out.update(trainer.train()), daemon=True)
    thread.start()
    return thread, out


def wait_until(predicate, timeout: float = 30.0) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.005)


def test_a_cut_link_loses_its_simulator_at_once_and_it_is_taken_back_at_an_episode_start(tmp_path):
    a, b = Link("a"), Link("b")
    b.cut_at_step = 15  # mid-episode 2
    logs: list[str] = []
    trainer = Trainer(config(steps=200, initial_steps=200), [a, b], RunDir(tmp_path / "run"), log=logs.append)
    thread, summary = train_in_thread(trainer)
    wait_until(lambda: trainer.streams[1].lost_at_step is not None)
    lost_at = trainer.streams[1].lost_at_step
    a_steps = a.steps
    wait_until(lambda: a.steps >= a_steps + 30)  # the other trains on, not waiting for b
    assert trainer.streams[1].lost_at_step == lost_at and b.steps == 15
    b.restore()
    thread.join(60)
    assert not thread.is_alive()
    envs = summary["environments"]
    assert summary["steps"] == 200 and envs[0]["steps"] + envs[1]["steps"] == 200
    [loss] = envs[1]["losses"]
    assert loss["lost_at_step"] == lost_at and loss["regained_at_step"] is not None
    assert loss["regained_at_s"] >= loss["lost_at_s"] and "nothing arrived" in loss["reason"]
    assert envs[1]["lost_at_step"] is None and envs[1]["steps"] > 15  # used again after the loss
    assert summary["failed_episodes"] == 1 and not summary["no_simulator_left"]
    assert len(trainer.replay) == 200  # every step it collected, those of the cut episode too
    assert any(f"b lost at step {lost_at}" in m for m in logs) and any("b taken back at step" in m for m in logs)
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["environments"][1]["losses"] == [loss]


def test_with_no_simulator_left_the_run_waits_and_goes_on_when_one_comes_back(tmp_path):
    a = Link("a")
    a.cut_at_step = 25
    logs: list[str] = []
    trainer = Trainer(config(sim_patience_s=30.0), [a], RunDir(tmp_path / "run"), log=logs.append)
    thread, summary = train_in_thread(trainer)
    wait_until(lambda: trainer.streams[0].lost_at_step is not None)
    wait_until(lambda: any("no simulator left: waiting up to 30 s" in m for m in logs))
    time.sleep(0.3)  # several tries to take it back fail meanwhile
    assert a.steps == 25 and trainer.state.step == 25
    a.restore()
    thread.join(60)
    assert summary["steps"] == 120 and not summary["no_simulator_left"] and not summary["stopped"]
    assert summary["environments"][0]["losses"][0]["regained_at_step"] == 25
    assert len(trainer.replay) == 120


def test_a_run_whose_simulators_stay_away_past_its_patience_ends_with_a_checkpoint_and_resumes(tmp_path):
    a = Link("a")
    a.cut_at_step = 25
    logs: list[str] = []
    run = RunDir(tmp_path / "run")
    started = time.monotonic()
    summary = Trainer(config(sim_patience_s=0.5), [a], run, log=logs.append).train()
    assert time.monotonic() - started < 20
    assert summary["no_simulator_left"] and summary["steps"] == 25 and summary["environments"][0]["lost_at_step"] == 25
    assert any(f"train --resume {run.path} continues it" in m for m in logs), logs
    assert run.checkpoint_steps() == [25] and run.policy_path.exists() and (run.path / "summary.json").exists()
    run.close()
    a.restore()
    resumed = Trainer(config(), [a], RunDir(tmp_path / "run"))
    assert resumed.restore() == 25
    summary = resumed.train()
    assert summary["steps"] == 120 and len(resumed.replay) == 120


def test_a_simulator_that_cannot_come_back_is_given_up_for_good_and_the_others_go_on(tmp_path):
    a, b = Link("a"), Link("b")
    b.cut_at_step = 5
    b.gone = "b: its process exited again after 3 restarts (exit code -9)"
    logs: list[str] = []
    summary = Trainer(config(), [a, b], RunDir(tmp_path / "run"), log=logs.append).train()
    b_env = summary["environments"][1]
    assert summary["steps"] == 120 and b_env["gone"] and b_env["lost_at_step"] is not None
    assert b_env["steps"] == 5 and b_env["losses"][0]["regained_at_step"] is None
    assert any("b given up for good" in m and "exit code -9" in m for m in logs), logs


@pytest.mark.parametrize("gone", [False, True])
def test_when_every_simulator_is_given_up_the_run_ends_at_once_or_after_its_patience(tmp_path, gone):
    a = Link("a")
    a.cut_at_step = 12
    a.gone = "a: gone" if gone else None
    started = time.monotonic()
    summary = Trainer(config(sim_patience_s=0.0 if not gone else 300.0), [a], RunDir(tmp_path / "run"),
                      log=lambda m: None).train()
    assert summary["no_simulator_left"] and summary["steps"] == 12
    assert summary["environments"][0]["gone"] is gone and time.monotonic() - started < 20
