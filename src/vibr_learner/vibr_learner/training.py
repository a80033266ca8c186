"""The training loop of VIBR-SAC, without ROS: a Trainer over environments with the World shape.

The learner node hands it ROS-backed environments, tests and benchmarks hand it in-process
``World`` objects; the loop is the same. Several environments feed one replay, an episode on
each in turn. Random actions for the initial collection, then ensembled acting and updates at
``updates_per_step``; deterministic single-view evaluation on the eval split; checkpoints
(agent, loop state, replay snapshot) that a run killed with ``kill -9`` resumes from.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np
import torch
from tqdm import tqdm

from vibr_learner.agent.config import task_defaults
from vibr_learner.agent.sac import VIBRSAC
from vibr_learner.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from vibr_learner.config import TrainConfig
from vibr_learner.export import export_policy
from vibr_learner.replay import MultiViewReplay
from vibr_learner.rollout import Environment, EpisodeResult, run_episode
from vibr_learner.run_dir import RunDir

EVAL_SEED_BASE = 1_000_000_000  # evaluation episodes use seeds disjoint from training episodes
UPDATE_LOG_EVERY = 25  # updates averaged per row of updates.csv


class StepTimeout(RuntimeError):
    """An environment did not deliver the next step in time; the episode is given up."""


class TrainingError(RuntimeError):
    """Training cannot go on (e.g. too many consecutive failed episodes)."""


def resolve_device(name: str) -> torch.device:
    """``auto``: CUDA when available, else CPU."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


@dataclass
class LoopState:
    """Counters of the loop, saved in every checkpoint."""

    step: int = 0  # agent steps taken in training episodes
    episode: int = 0  # training episodes started
    updates: int = 0
    update_debt: float = 0.0  # fractional updates owed at updates_per_step (< 0 after a lost step had its updates)
    failures: int = 0  # consecutive episodes given up
    failed_episodes: int = 0  # episodes given up in total
    next_eval: int = 0
    next_checkpoint: int = 0
    prefilled: int = 0  # transitions loaded from MCAP episodes; they count towards the initial collection


class Trainer:
    """Trains one agent from ``envs`` into ``run``; ``train()`` returns the summary dict."""

    def __init__(self, config: TrainConfig, envs: Sequence[Environment], run: RunDir,
                 log: Callable[[str], None] = print) -> None:
        if not envs:
            raise ValueError("at least one environment is needed")
        self.config = config
        self.envs = list(envs)
        self.run = run
        self.log = log
        first = self.envs[0]
        for i, env in enumerate(self.envs[1:], 1):
            if env.num_views != first.num_views or env.action_dim != first.action_dim:
                raise ValueError(f"environment {i} has {env.num_views} views and {env.action_dim} actions; "
                                 f"environment 0 has {first.num_views} and {first.action_dim}")
        if first.num_views != len(config.observers):
            raise ValueError(f"the environment renders {first.num_views} views but {len(config.observers)} "
                             f"observers are configured ({' '.join(config.observers)})")
        self.num_views = first.num_views
        self.action_low = np.asarray(first.action_low, dtype=np.float64)
        self.action_high = np.asarray(first.action_high, dtype=np.float64)
        self.action_repeat = int(first.action_repeat)
        self.device = resolve_device(config.device)
        if config.threads:
            torch.set_num_threads(config.threads)  # process-wide: the loop owns the process's compute
        self.agent_config = task_defaults(config.task, algo=config.algo, seed=config.seed,
                                          precision=config.precision, actor_lr=config.lr,
                                          critic_lr=config.lr, alpha_lr=config.lr, hidden_dim=config.hidden_dim,
                                          critic_grad_clip=config.critic_grad_clip,
                                          target_encoder=config.target_encoder, tau=config.tau,
                                          **({"beta": config.beta} if config.beta >= 0 else {}))
        obs_shape = (3 * config.frame_stack, config.image_size, config.image_size)
        self.agent = VIBRSAC(obs_shape=obs_shape, action_dim=first.action_dim, num_views=self.num_views,
                             config=self.agent_config, device=self.device)
        self.replay = MultiViewReplay(capacity=config.replay_capacity, num_views=self.num_views,
                                      frame_shape=(config.image_size, config.image_size, 3),
                                      action_dim=first.action_dim, frame_stack=config.frame_stack)
        self.state = LoopState(next_eval=config.eval_every or config.steps, next_checkpoint=config.checkpoint_every)
        self.rng = np.random.default_rng(config.seed)
        self._stop = False
        self._time_up = False
        self._last_unit_action = np.zeros(first.action_dim, dtype=np.float32)
        self._step_owes_updates = False  # _learn charged the step in flight, which has not arrived yet
        self._update_sums: dict[str, float] = {}
        self._update_count = 0
        self._bar: tqdm | None = None
        self._started = time.monotonic()
        self._started_updates = 0  # updates done before this train() call (a resumed run's)
        self._resumed_from: int | None = None
        self.last_eval: dict[str, float] = {}

    # --- control -------------------------------------------------------------------------
    def request_stop(self) -> None:
        """Ends training at the next step: checkpoint, export, summary (safe from a signal handler)."""
        self._stop = True

    @property
    def stopping(self) -> bool:
        return self._stop

    def _finished(self) -> bool:
        return self._stop or self.state.step >= self.config.steps or self._out_of_time()

    def _out_of_time(self) -> bool:
        limit = self.config.time_limit_s
        if limit and not self._time_up and time.monotonic() - self._started >= limit:
            self._time_up = True
            self.log(f"time limit of {limit:.0f} s reached at step {self.state.step}: finishing")
        return self._time_up

    # --- actions -------------------------------------------------------------------------
    def to_task_units(self, unit_action: np.ndarray) -> np.ndarray:
        """[-1, 1] -> the task's action bounds."""
        return self.action_low + (np.asarray(unit_action, dtype=np.float64) + 1.0) * 0.5 * (
            self.action_high - self.action_low)

    def _learning(self) -> bool:
        """Past the initial collection (random steps plus transitions loaded from a dataset)."""
        return self.state.step + self.state.prefilled >= self.config.initial_steps

    def _explore(self, stacks: np.ndarray) -> np.ndarray:
        if not self._learning():
            unit = self.rng.uniform(-1.0, 1.0, size=self._last_unit_action.shape)
        else:
            unit = self.agent.act(stacks, explore=True)
        self._last_unit_action = np.asarray(unit, dtype=np.float32)
        return self.to_task_units(unit)

    def _deterministic(self, stacks: np.ndarray) -> np.ndarray:
        return self.to_task_units(self.agent.act(stacks, explore=False))

    # --- the loop ------------------------------------------------------------------------
    def _on_train_step(self, step: Any, action: np.ndarray | None) -> bool:
        views = np.stack(step.images)
        self.replay.add(views, self._last_unit_action, float(step.reward), float(step.discount), bool(step.first))
        if action is None:
            return self._finished()
        self._step_owes_updates = False
        self.state.step += 1
        if self._bar is not None:
            self._bar.update(1)
        if self.config.checkpoint_every and self.state.step >= self.state.next_checkpoint:
            self.checkpoint()
        return self._finished()

    def _learn(self) -> None:
        """The updates owed for the step being taken, run while the simulator computes it."""
        if self._learning():  # a learned action is on its way
            self.state.update_debt += self.config.updates_per_step
            self._step_owes_updates = True
            while self.state.update_debt >= 1.0 - 1e-9 and not self._stop:  # 10 x 0.1 is one update
                self._update()
                self.state.update_debt -= 1.0

    def _uncharge_lost_step(self) -> None:
        """A step that never arrived (a timeout, or a stop request while it was computed) is
        taken again, and charged again: take back its first charge. Updates already run for it
        count against the next steps, so a run stopped mid-step and resumed does exactly
        updates_per_step per counted step."""
        if self._step_owes_updates:
            self.state.update_debt -= self.config.updates_per_step
            self._step_owes_updates = False

    def _update(self) -> None:
        batch = self.replay.sample(self.config.batch_size, self.device, self.config.n_step, self.agent.config.gamma)
        metrics = self.agent.update(batch)
        self.state.updates += 1
        for key, value in metrics.items():
            self._update_sums[key] = self._update_sums.get(key, 0.0) + float(value)
        self._update_count += 1
        if self._update_count >= UPDATE_LOG_EVERY:
            self._flush_updates()

    def _flush_updates(self) -> None:
        if self._update_count:
            self.run.log_updates(self.state.step, {k: v / self._update_count for k, v in self._update_sums.items()})
        self._update_sums, self._update_count = {}, 0

    def _train_reset(self) -> dict[str, Any]:
        return {"seed": self.config.seed * 1_000_000 + self.state.episode, "domains": list(self.config.observers),
                "split": self.config.split}

    def train(self) -> dict[str, Any]:
        """Runs until ``steps`` agent steps (or a stop request); returns the summary.

        ``steps_per_s`` and ``updates_per_s`` cover the loop (training episodes, updates and
        periodic evaluations and checkpoints), not the final evaluation, checkpoint and export."""
        cfg = self.config
        self._started = time.monotonic()
        start_step, self._started_updates = self.state.step, self.state.updates
        self._bar = tqdm(total=cfg.steps, initial=self.state.step, unit="step", dynamic_ncols=True,
                         disable=not cfg.progress, desc=f"{cfg.algo} {cfg.task}")
        try:
            while not self._finished():
                env_index = self.state.episode % len(self.envs)
                reset = self._train_reset()
                self.state.episode += 1
                try:
                    result = run_episode(self.envs[env_index], self._explore, cfg.frame_stack,
                                         reset_kwargs=reset, on_step=self._on_train_step,
                                         while_stepping=self._learn)
                except StepTimeout as err:
                    self._uncharge_lost_step()
                    self._episode_failed(env_index, err)
                    continue
                self.state.failures = 0
                self._log_episode(env_index, result)
                if self.state.step >= self.state.next_eval and not self._finished():
                    self.evaluate()
                    self.state.next_eval = self.state.step + (cfg.eval_every or cfg.steps)
            loop_s = time.monotonic() - self._started
            self._flush_updates()
            if not self._stop and self._needs_final_eval():
                self.evaluate()
            if not self.run.checkpoint_path(self.state.step).exists():
                self.checkpoint()
            self.export()
        finally:
            self._bar.close()
            self._bar = None
        elapsed = time.monotonic() - self._started
        summary = {
            "run_dir": str(self.run.path), "task": cfg.task, "algo": cfg.algo, "steps": self.state.step,
            "frames": self.state.step * self.action_repeat, "episodes": self.state.episode,
            "updates": self.state.updates, "failed_episodes": self.state.failed_episodes,
            "wall_s": round(elapsed, 2), "loop_s": round(loop_s, 2),
            "steps_per_s": round((self.state.step - start_step) / max(loop_s, 1e-9), 3),
            "updates_per_s": round((self.state.updates - self._started_updates) / max(loop_s, 1e-9), 3),
            "eval": self.last_eval, "stopped": self._stop, "time_limited": self._time_up,
            "resumed_from": self._resumed_from,
            "drops": [env.drop_stats() for env in self.envs if hasattr(env, "drop_stats")],
        }
        self.run.write_summary(summary)
        self.run.plot_curve(f"{cfg.algo} on {cfg.task}, K={self.num_views} ({' + '.join(cfg.observers)})")
        self.run.flush()
        return summary

    def _needs_final_eval(self) -> bool:
        return bool(self.config.eval_domains) and self._last_eval_step() != self.state.step

    def _last_eval_step(self) -> int | None:
        """The step of the newest evaluation in the log (None before the first)."""
        rows = self.run.eval_log.rows()
        return int(rows[-1]["step"]) if rows else None

    def _episode_failed(self, env_index: int, err: Exception) -> None:
        if self._stop:
            return  # interrupted by the stop request, not a failure
        self.state.failures += 1
        self.state.failed_episodes += 1
        self.log(f"warning: episode on environment {env_index} given up "
                 f"({self.state.failures}/{self.config.max_failures} in a row): {err}")
        if self.state.failures >= self.config.max_failures:
            raise TrainingError(f"{self.state.failures} consecutive episodes failed; last error: {err}")

    def _log_episode(self, env_index: int, result: EpisodeResult) -> None:
        row = {"step": self.state.step, "frames": self.state.step * self.action_repeat,
               "episode": self.state.episode, "env": env_index, "return": result.return_,
               "length": result.length, "updates": self.state.updates,
               "wall_s": time.monotonic() - self._started}
        self.run.train_log.append(row)
        self.run.scalars(self.state.step, {"train/return": result.return_, "train/length": result.length})
        if self._bar is not None:
            elapsed = max(time.monotonic() - self._started, 1e-9)
            self._bar.set_postfix(ret=f"{result.return_:.1f}", upd=self.state.updates,
                                  upd_s=f"{(self.state.updates - self._started_updates) / elapsed:.2f}",
                                  refresh=False)

    # --- evaluation ----------------------------------------------------------------------
    def evaluate(self) -> dict[str, float]:
        """Deterministic episodes from view 0 on the eval split of each ``eval_domains`` entry."""
        cfg = self.config
        means: dict[str, float] = {}
        for domain in cfg.eval_domains:
            returns = []
            for i in range(cfg.eval_episodes):
                reset = {"seed": EVAL_SEED_BASE + i, "domains": [domain] * self.num_views, "split": "eval"}
                try:
                    result = run_episode(self.envs[0], self._deterministic, cfg.frame_stack, views=[0],
                                         reset_kwargs=reset, on_step=lambda step, action: self._stop)
                except StepTimeout as err:
                    self.log(f"warning: evaluation episode on {domain} given up: {err}")
                    continue
                if not result.completed:
                    break
                returns.append(result.return_)
                self.run.eval_log.append({"step": self.state.step, "frames": self.state.step * self.action_repeat,
                                          "domain": domain, "episode": i, "return": result.return_,
                                          "length": result.length})
            if returns:
                means[domain] = float(np.mean(returns))
        if means:
            self.last_eval = means
            self.run.scalars(self.state.step, {f"eval/{d}": v for d, v in means.items()})
            self.log(f"eval at step {self.state.step}: "
                     + ", ".join(f"{d} {v:.1f}" for d, v in means.items()))
            self.run.plot_curve(f"{cfg.algo} on {cfg.task}")
        return means

    def load_dataset(self, paths: Sequence[str]) -> int:
        """Fills the replay with the MCAP episodes of ``paths``; returns the transitions added."""
        from vibr_learner.episodes import McapError, fill_replay, iter_episodes

        try:
            added = fill_replay(iter_episodes(paths, num_views=self.num_views,
                                                      salvage=self.config.salvage), self.replay,
                                action_low=self.action_low, action_high=self.action_high,
                                frame_size=(self.config.image_size, self.config.image_size))
        except (McapError, OSError) as err:
            raise TrainingError(f"cannot read the dataset: {err}") from err
        if added == 0:
            raise TrainingError(f"no transitions in the dataset {' '.join(map(str, paths))}")
        self.state.prefilled += added
        self.log(f"replay filled with {added} transitions from {len(paths)} dataset path(s)")
        return added

    # --- persistence ---------------------------------------------------------------------
    def checkpoint(self) -> None:
        """Replay snapshot, then the checkpoint naming it (both atomic); keeps the last two."""
        step = self.state.step
        self._flush_updates()
        self.replay.save(self.run.replay_path(step))
        self.state.next_checkpoint = step + self.config.checkpoint_every
        save_checkpoint(self.run.checkpoint_path(step), {
            "loop": dataclasses.asdict(self.state), "agent": self.agent.state_dict(),
            "agent_config": self.agent_config.to_dict(), "config": self.config.to_dict(),
            "rng": self.rng.bit_generator.state, "replay": self.run.replay_path(step).name,
            "last_eval": self.last_eval,
        })
        self.run.prune_checkpoints()
        self.run.flush()

    def restore(self) -> int:
        """Loads the newest readable checkpoint of the run; returns its step. Older ones are the fallback."""
        steps = self.run.checkpoint_steps()
        if not steps:
            raise TrainingError(f"{self.run.path} has no checkpoint to resume from")
        errors = []
        for step in steps:
            try:
                state = load_checkpoint(self.run.checkpoint_path(step))
                replay = MultiViewReplay.load(self.run.checkpoints / state["replay"])
            except (CheckpointError, OSError, ValueError, KeyError) as err:
                errors.append(f"step {step}: {err}")
                self.log(f"warning: cannot resume from checkpoint of step {step}: {err}")
                continue
            self.agent.load_state_dict(state["agent"])
            self.replay = replay
            self.state = LoopState(**state["loop"])
            self.state.failures = 0
            self.rng.bit_generator.state = state["rng"]
            self.last_eval = dict(state.get("last_eval", {}))
            self.run.rewind(step)
            # An evaluation logged after this checkpoint at its step (the final one of a finished
            # run, or one at a step that was also a checkpoint's) is not run again.
            last_eval = self._last_eval_step()
            if last_eval is not None and last_eval >= self.state.next_eval:
                self.state.next_eval = last_eval + (self.config.eval_every or self.config.steps)
            self._resumed_from = step
            self.log(f"resumed from step {step} ({self.state.updates} updates, replay {len(replay)} transitions)")
            return step
        raise TrainingError(f"no usable checkpoint in {self.run.checkpoints}: " + "; ".join(errors))

    def export(self) -> None:
        """The single-view policy of view 0, as the policy node loads it, with the control period
        it was trained at when the environment knows it (the policy node acts at that period)."""
        period = getattr(self.envs[0], "control_period_s", None)
        export_policy(self.agent, self.run.policy_path, {
            "task": self.config.task, "action_low": self.action_low.tolist(),
            "action_high": self.action_high.tolist(), "image_size": self.config.image_size,
            "frame_stack": self.config.frame_stack, "observer": self.config.observers[0],
            "algo": self.config.algo, "step": self.state.step,
            **({"control_period_s": float(period)} if period else {}),
        })


def budget_text(config: TrainConfig, action_repeat: int) -> str:
    """One line describing the budget, for the start-up log."""
    updates = max(0, config.steps - config.initial_steps) * config.updates_per_step
    return (f"{config.steps} steps ({config.steps * action_repeat} frames), {config.initial_steps} random, "
            f"~{math.floor(updates)} updates of batch {config.batch_size} (preset {config.preset})")
