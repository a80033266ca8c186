"""The training loop of VIBR-SAC, without ROS: a Trainer over environments with the World shape.

The learner node hands it ROS-backed environments (one per simulator), tests and benchmarks hand
it in-process ``World`` objects; the loop is the same. Every environment runs its own episodes and
all step at once, in DrQ-v2's order: act (one forward pass for the actions of every environment
whose observation waits), update (the gradient steps owed, while the simulators compute), step
(every step that has come, at least one, into the one replay; the others come at a later turn).
Random actions for the initial collection, then ensembled acting and
``updates_per_step`` updates per step of any environment; deterministic single-view evaluation on
the eval split; checkpoints (agent, loop state, replay snapshot) that a run killed with
``kill -9`` resumes from.

A remote simulator's steps and resets are awaited in worker threads, so the loop never blocks on
one. A simulator that fails (no step or reset within ``step_timeout_s``, or its process exited) is
lost at once: the loop stops waiting for it and trains on from the others, while a worker thread
tries, every ``RETRY_S``, to take it back with a reset (an own simulator whose process exited is
started again first, up to ``sim_restarts`` times); it rejoins at that episode's start. With no
simulator left the loop waits ``sim_patience_s`` for one, then ends as a stop does.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import time
from concurrent import futures
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np
import torch
from tqdm import tqdm

from vibr_learner.agent.sac import VIBRSAC
from vibr_learner.training.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from vibr_learner.training.collection import ReplayFeed, Sent, SimulatorGone, Stream, split_step
from vibr_learner.training.config import TrainConfig
from vibr_learner.cpu_threads import torch_governor
from vibr_learner.training.export import export_policy
from vibr_learner.training.replay import MultiViewReplay
from vibr_learner.training.rollout import Environment, EpisodeResult, run_episode
from vibr_learner.training.run_dir import RunDir

EVAL_SEED_BASE = 1_000_000_000  # evaluation episodes use seeds disjoint from training episodes
UPDATE_LOG_EVERY = 25  # updates averaged per row of updates.csv
RETRY_S = 1.0  # between two tries to take a lost simulator back
IDLE_WAIT_S = 0.1  # the loop's wait when no step is in flight (every simulator lost)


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

    step: int = 0  # agent steps taken in training episodes, over all environments
    episode: int = 0  # training episodes started
    updates: int = 0
    update_debt: float = 0.0  # fractional updates owed at updates_per_step (< 0 after a lost step had its updates)
    failed_episodes: int = 0  # episodes given up in total
    next_eval: int = 0
    next_checkpoint: int = 0
    prefilled: int = 0  # transitions loaded from MCAP episodes; they count towards the initial collection


LOOP_FIELDS = frozenset(f.name for f in dataclasses.fields(LoopState))


class Trainer:
    """Trains one agent from ``envs`` into ``run``; ``train()`` returns the summary dict."""

    def __init__(self, config: TrainConfig, envs: Sequence[Environment], run: RunDir,
                 log: Callable[[str], None] = print) -> None:
        if not envs:
            raise ValueError("at least one environment is needed")
        self.config = config
        self.envs = [split_step(env) for env in envs]
        self.run = run
        self.log = log
        first = self.envs[0]
        for i, env in enumerate(self.envs[1:], 1):
            if (env.num_views, env.action_dim, env.action_repeat) != (first.num_views, first.action_dim,
                                                                       first.action_repeat):
                raise ValueError(f"environment {i} has {env.num_views} views, {env.action_dim} actions and action "
                                 f"repeat {env.action_repeat}; environment 0 has {first.num_views}, "
                                 f"{first.action_dim} and {first.action_repeat}")
        if first.num_views != len(config.observers):
            raise ValueError(f"the environment renders {first.num_views} views but {len(config.observers)} "
                             f"observers are configured ({' '.join(config.observers)})")
        self.num_views = first.num_views
        self.action_dim = int(first.action_dim)
        self.action_low = np.asarray(first.action_low, dtype=np.float64)
        self.action_high = np.asarray(first.action_high, dtype=np.float64)
        self.action_repeat = int(first.action_repeat)
        self.control_period_s = float(first.control_period_s)
        # The training observers as the simulator names them (their cameras among it): the export
        # records view 0's, so evaluate and a user know which of the rig's cameras it was trained on.
        names = list(getattr(first, "observer_names", None) or [])
        self.observer_names = names if len(names) == self.num_views else list(config.observers)
        self.streams = [Stream(i, env, str(getattr(env, "name", f"environment {i}")), config.frame_stack)
                        for i, env in enumerate(self.envs)]
        self.device = resolve_device(config.device)
        # Process-wide: the loop owns the process's compute. On a CPU the count follows the
        # machine's load unless --threads fixes it (cpu_threads).
        self.threads = None
        if self.device.type == "cpu":
            self.threads = torch_governor(config.threads, log=self.log)
        elif config.threads:
            torch.set_num_threads(config.threads)
        self.agent_config = config.agent_config()
        obs_shape = (3 * config.frame_stack, config.image_size, config.image_size)
        self.agent = VIBRSAC(obs_shape=obs_shape, action_dim=self.action_dim, num_views=self.num_views,
                             config=self.agent_config, device=self.device)
        self.replay = MultiViewReplay(capacity=config.replay_capacity, num_views=self.num_views,
                                      frame_shape=(config.image_size, config.image_size, 3),
                                      action_dim=self.action_dim, frame_stack=config.frame_stack,
                                      seed=config.seed)
        self.state = LoopState(next_eval=self._eval_interval, next_checkpoint=config.checkpoint_every)
        self.rng = np.random.default_rng(config.seed)
        self._stop = False
        self._time_up = False
        self._alone_since: float | None = None  # since when no simulator is live
        self._no_simulator = False  # none came back within sim_patience_s: the run ends as a stop does
        self._waiters: ThreadPoolExecutor | None = None
        self._eval_due = False  # the episode evaluations wait for (the first live environment's) ended
        self.feed = ReplayFeed(self.replay, len(self.streams))  # made again by train(), after a restore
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
        return (self._stop or self._no_simulator or self.state.step >= self.config.steps
                or self._out_of_time())

    def _out_of_time(self) -> bool:
        limit = self.config.time_limit_s
        if limit and not self._time_up and time.monotonic() - self._started >= limit:
            self._time_up = True
            self.log(f"time limit of {limit:.0f} s reached at step {self.state.step}: finishing")
        return self._time_up

    @property
    def _eval_interval(self) -> int:
        """Agent steps between evaluations; ``eval_every`` 0 evaluates once, at the end."""
        return self.config.eval_every or self.config.steps

    def _live(self) -> list[Stream]:
        return [s for s in self.streams if s.live]

    # --- the loop ------------------------------------------------------------------------
    def train(self) -> dict[str, Any]:
        """Runs until ``steps`` agent steps (or a stop request); returns the summary.

        ``steps_per_s`` and ``updates_per_s`` cover the loop (training episodes, updates and
        periodic evaluations and checkpoints), not the final evaluation, checkpoint and export."""
        cfg = self.config
        self._started, started_cpu = time.monotonic(), time.process_time()
        start_step, self._started_updates = self.state.step, self.state.updates
        self.feed = ReplayFeed(self.replay, len(self.streams))
        self._bar = tqdm(total=cfg.steps, initial=self.state.step, unit="step", dynamic_ncols=True,
                         disable=not cfg.progress, desc=f"{cfg.agent.algo} {cfg.task}")
        waiters = self._waiters = ThreadPoolExecutor(max_workers=len(self.streams), thread_name_prefix="step-wait")
        try:
            while not self._finished() or self._in_flight():
                self._take_resets()
                finishing = self._finished()  # then only the steps in flight are received
                for stream in [] if finishing else self._live():
                    if not stream.waiting and stream.sent is None and stream.resetting is None:
                        self._start_episode(stream)
                acting = [] if finishing else [s for s in self._live() if s.waiting and s.sent is None][
                    :cfg.steps - self.state.step - len(self._in_flight())]
                ahead = self.state.step + len(self._in_flight())  # the index of the first step sent now
                actions = self._act(acting, self._learning(ahead))  # act: one forward pass for all that wait
                owed = [cfg.updates_per_step if self._learning(ahead + k) else 0.0 for k in range(len(acting))]
                for stream, action, charge in zip(acting, actions, owed):
                    stream.env.step_async(self.to_task_units(action))
                    stream.sent = Sent(action, charge, waiters.submit(stream.env.step_wait)
                                       if getattr(stream.env, "parallel_steps", False) else None)
                self._update(sum(owed))  # update, while the simulators compute their steps
                self._receive()  # step: every step that came (at least one), into the replay
                if cfg.checkpoint_every and self.state.step >= self.state.next_checkpoint:
                    self.checkpoint()
                if self._eval_due and self.state.step >= self.state.next_eval and not self._finished():
                    self.evaluate()
                    self.state.next_eval = self.state.step + self._eval_interval
                self._eval_due = False
            loop_s, loop_cpu_s = time.monotonic() - self._started, time.process_time() - started_cpu
            self._end_resets(interrupt=False)  # an episode start still running: the evaluation resets that env too
            for stream in self._live():  # the episodes cut by the end of training, with what they got
                if stream.waiting and stream.length:
                    self._log_episode(stream, EpisodeResult(stream.return_, stream.length, completed=False))
            self.feed.flush()
            self._flush_updates()
            if not (self._stop or self._no_simulator):
                self.final_evaluation()
            if not self.run.checkpoint_path(self.state.step).exists():
                self.checkpoint()
            self.export()
        finally:
            self._end_resets(interrupt=True)
            waiters.shutdown(wait=False, cancel_futures=True)
            self._bar.close()
            self._bar = None
        elapsed = time.monotonic() - self._started
        summary = {
            "run_dir": str(self.run.path), "task": cfg.task, "algo": cfg.agent.algo, "steps": self.state.step,
            "frames": self.state.step * self.action_repeat, "episodes": self.state.episode,
            "updates": self.state.updates, "failed_episodes": self.state.failed_episodes,
            "wall_s": round(elapsed, 2), "loop_s": round(loop_s, 2), "loop_cpu_s": round(loop_cpu_s, 2),
            "steps_per_s": round((self.state.step - start_step) / max(loop_s, 1e-9), 3),
            "updates_per_s": round((self.state.updates - self._started_updates) / max(loop_s, 1e-9), 3),
            "eval": self.last_eval, "random_return": self.random_return(),
            "stopped": self._stop, "time_limited": self._time_up, "no_simulator_left": self._no_simulator,
            "resumed_from": self._resumed_from,
            "threads": torch.get_num_threads(), "thread_switches": self.threads.switches if self.threads else 0,
            "environments": [{"name": s.name, "steps": s.steps, "lost_at_step": s.lost_at_step, "gone": s.gone,
                              "losses": s.losses, "restarts": int(getattr(s.env, "restarts", 0))}
                             for s in self.streams],
            "drops": [{**s.env.drop_stats(), "lost_at_step": s.lost_at_step} for s in self.streams
                      if hasattr(s.env, "drop_stats")],
        }
        self.run.write_summary(summary)
        self.run.plot_curve(f"{cfg.agent.algo} on {cfg.task}, K={self.num_views} ({' + '.join(cfg.observers)})")
        self.run.flush()
        return summary

    def _reset_kwargs(self) -> dict[str, Any]:
        """The next training episode's reset (seeds distinct over all simulators)."""
        reset = {"seed": self.config.seed * 1_000_000 + self.state.episode, "domains": list(self.config.observers),
                 "split": self.config.split}
        self.state.episode += 1
        return reset

    def _start_episode(self, stream: Stream) -> None:
        """A reset: in a worker thread for a simulator of another process, else here."""
        if getattr(stream.env, "parallel_steps", False) and self._waiters is not None:
            stream.resetting = self._waiters.submit(stream.env.reset, **self._reset_kwargs())
            return
        try:
            step = stream.env.reset(**self._reset_kwargs())
        except StepTimeout as err:
            self._give_up(stream, err)
            return
        except SimulatorGone as err:
            self._gone(stream, str(err))
            return
        self._first_step(stream, step)

    def _first_step(self, stream: Stream, step: Any) -> None:
        views = np.stack(step.images)
        self.feed.add(stream.index, views, None, 0.0, 1.0, first=True)
        stream.observe(views, first=True)

    # --- lost simulators ---------------------------------------------------------------
    def _take_resets(self) -> None:
        """The resets that came back: an episode's start, or a lost simulator back in the loop at
        that episode's start (a failed try: another in RETRY_S). New tries where one is due; with
        none live, the wait of ``sim_patience_s``."""
        now = time.monotonic()
        for stream in self.streams:
            if stream.gone:
                continue
            if stream.resetting is not None:
                if not stream.resetting.done():
                    continue
                future, stream.resetting = stream.resetting, None
                try:
                    step = future.result()
                except StepTimeout as err:
                    if stream.live:
                        self._give_up(stream, err)  # an episode start that failed
                    stream.next_try = now + RETRY_S
                    continue
                except (SimulatorGone, ValueError) as err:
                    if stream.live and isinstance(err, ValueError):
                        raise  # the simulator refused the run's reset: a configuration error
                    self._gone(stream, str(err))  # it cannot come back, or not as this run's
                    continue
                if self._finished():
                    continue  # the episode it began is not taken
                if not stream.live:
                    stream.regain(self.state.step, now - self._started)
                    self.log(f"{stream.name} taken back at step {self.state.step}, "
                             f"{stream.losses[-1]['regained_at_s'] - stream.losses[-1]['lost_at_s']:.1f} s after "
                             f"it was lost; training goes on with {', '.join(s.name for s in self._live())}")
                self._first_step(stream, step)
            elif not stream.live and now >= stream.next_try and not self._finished() and self._waiters is not None:
                stream.resetting = self._waiters.submit(_reconnect, stream.env, self._reset_kwargs())
        self._wait_for_simulators(now)

    def _wait_for_simulators(self, now: float) -> None:
        if self._live() or self._stop:
            self._alone_since = None
            return
        patience = self.config.sim_patience_s
        if all(s.gone for s in self.streams):
            reason = "every simulator is given up for good"
        elif self._alone_since is None:
            self._alone_since = now
            return
        elif now - self._alone_since >= patience:
            reason = f"no simulator came back within {patience:.0f} s (sim_patience_s)"
        else:
            return
        self._no_simulator = True
        self.log(f"warning: {reason}: the run ends at step {self.state.step} with a checkpoint; "
                 f"train --resume {self.run.path} continues it")

    def _lose(self, stream: Stream, reason: str) -> None:
        """Out of the loop now; the others go on while it is tried again in the background."""
        stream.lose(self.state.step, time.monotonic() - self._started, reason)
        stream.next_try = time.monotonic() + RETRY_S
        live = self._live()
        going_on = (f"training goes on with {', '.join(s.name for s in live)}" if live else
                    f"no simulator left: waiting up to {self.config.sim_patience_s:.0f} s (sim_patience_s) "
                    f"for one to come back")
        self.log(f"warning: {stream.name} lost at step {self.state.step} ({reason}); {going_on}; it is taken "
                 f"back at an episode start once it answers again")

    def _gone(self, stream: Stream, reason: str) -> None:
        """Given up for good: never tried again."""
        if stream.live:
            stream.lose(self.state.step, time.monotonic() - self._started, reason)
        stream.gone = True
        live = self._live()
        self.log(f"warning: {stream.name} given up for good at step {self.state.step}: {reason}"
                 + (f"; training goes on with {', '.join(s.name for s in live)}" if live else ""))

    def _end_resets(self, interrupt: bool) -> None:
        """Waits for the resets still running (``interrupt``: of lost simulators too, which are
        interrupted, as the environments close next); their episodes are not taken."""
        resetting = [s for s in self.streams if s.resetting is not None and (interrupt or s.live)]
        for stream in resetting:
            if interrupt and hasattr(stream.env, "interrupt"):
                stream.env.interrupt()
        futures.wait([s.resetting for s in resetting], timeout=self.config.step_timeout_s + 1.0)
        for stream in resetting:
            stream.resetting = None

    def _in_flight(self) -> list[Stream]:
        return [s for s in self.streams if s.sent is not None]

    def _receive(self) -> None:
        """Waits for the steps in flight, at least one, and collects every one that came. A step
        that never comes is given up and its charge of updates taken back: the step is taken
        again, and charged again, so a run stopped mid-step resumes with exactly its updates."""
        sent = self._in_flight()
        resets = [s.resetting for s in self.streams if s.resetting is not None]
        if not sent:  # resets only (or every simulator lost): wait a moment for one to come
            futures.wait(resets, timeout=IDLE_WAIT_S, return_when=futures.FIRST_COMPLETED)
            if not resets:
                time.sleep(IDLE_WAIT_S)
            return
        if not any(s.sent.waiting is None for s in sent):  # all are awaited elsewhere: the first to come
            futures.wait([s.sent.waiting for s in sent] + resets, return_when=futures.FIRST_COMPLETED)
        for stream in sent:
            pending = stream.sent
            if pending.waiting is not None and not pending.waiting.done():
                continue
            stream.sent = None
            try:
                step = stream.env.step_wait() if pending.waiting is None else pending.waiting.result()
            except (StepTimeout, SimulatorGone) as err:
                self.state.update_debt -= pending.owed
                self._give_up(stream, err)
                continue
            self._collect(stream, pending.action, step)

    def _act(self, acting: list[Stream], learning: bool) -> list[np.ndarray]:
        """Actions in [-1, 1]: uniform during the initial collection, else the agent's (exploring)."""
        if not acting:
            return []
        if not learning:
            return list(self.rng.uniform(-1.0, 1.0, size=(len(acting), self.action_dim)))
        return list(self.agent.act_batch(np.stack([s.stacks() for s in acting]), explore=True))

    def _collect(self, stream: Stream, unit_action: np.ndarray, step: Any) -> None:
        """One step of ``stream`` into the replay and the counters; an episode's end is logged."""
        views = np.stack(step.images)
        self.feed.add(stream.index, views, np.asarray(unit_action, np.float32), float(step.reward),
                      float(step.discount), first=False)
        stream.return_ += float(step.reward)
        stream.length += 1
        stream.steps += 1
        self.state.step += 1
        if self._bar is not None:
            self._bar.update(1)
        if not step.last:
            stream.observe(views, first=False)
            return
        self.feed.end(stream.index)
        stream.waiting, stream.failures = False, 0
        self._eval_due |= stream is self._live()[0]
        self._log_episode(stream, EpisodeResult(stream.return_, stream.length))

    def _give_up(self, stream: Stream, err: Exception) -> None:
        """``stream``'s episode is given up (a timeout, its process gone): the simulator is lost,
        and after ``max_failures`` such episodes in a row given up for good."""
        stream.waiting = False
        self.feed.end(stream.index)  # the steps it had make a truncated episode
        if self._stop:
            return  # interrupted by the stop request, not a failure
        stream.failures += 1
        self.state.failed_episodes += 1
        self.log(f"warning: episode on {stream.name} given up "
                 f"({stream.failures}/{self.config.max_failures} in a row): {err}")
        if isinstance(err, SimulatorGone):
            self._gone(stream, str(err))
        elif stream.failures >= self.config.max_failures:
            self._gone(stream, f"{stream.failures} consecutive episodes failed; last error: {err}")
        else:
            self._lose(stream, str(err))

    def to_task_units(self, unit_action: np.ndarray) -> np.ndarray:
        """[-1, 1] -> the task's action bounds."""
        return self.action_low + (np.asarray(unit_action, dtype=np.float64) + 1.0) * 0.5 * (
            self.action_high - self.action_low)

    def _learning(self, step: int) -> bool:
        """Whether agent step ``step`` is past the initial collection (random steps plus
        transitions loaded from a dataset)."""
        return step + self.state.prefilled >= self.config.initial_steps

    def _deterministic(self, stacks: np.ndarray) -> np.ndarray:
        return self.to_task_units(self.agent.act(stacks, explore=False))

    # --- updates -------------------------------------------------------------------------
    def _update(self, owed: float) -> None:
        """The updates owed for the steps being taken (fractional rates accumulate)."""
        self.state.update_debt += owed
        while self.state.update_debt >= 1.0 - 1e-9 and not self._stop:  # 10 x 0.1 is one update
            batch = self.replay.sample(self.config.batch_size, self.device, self.config.n_step,
                                       self.agent.config.gamma, future=self.agent.future_steps)
            with self.threads.unit() if self.threads else contextlib.nullcontext():
                metrics = self.agent.update(batch)
            self.state.updates += 1
            self.state.update_debt -= 1.0
            for key, value in metrics.items():
                self._update_sums[key] = self._update_sums.get(key, 0.0) + float(value)
            self._update_count += 1
            if self._update_count >= UPDATE_LOG_EVERY:
                self._flush_updates()

    def _flush_updates(self) -> None:
        if self._update_count:
            self.run.log_updates(self.state.step, {k: v / self._update_count for k, v in self._update_sums.items()})
        self._update_sums, self._update_count = {}, 0

    def random_return(self) -> float | None:
        """The mean return of the training episodes that took only uniform random actions (the
        initial collection's; none with a dataset that fills it): what learning starts from. The
        reward depends on the state only, so the observers do not change it."""
        last_random = self.config.initial_steps - self.state.prefilled
        returns = [float(row["return"]) for row in self.run.train_log.rows() if int(row["step"]) <= last_random]
        return round(float(np.mean(returns)), 2) if returns else None

    def _final_domains(self) -> list[str]:
        return list(self.config.final_eval_domains or self.config.eval_domains)

    def _complete_evals(self, step: int, domains: Sequence[str]) -> dict[str, list[float]]:
        """The returns logged at ``step`` in each of ``domains`` that has all its episodes there
        (one that a stop cut short is left out)."""
        returns: dict[str, list[float]] = {}
        for row in self.run.eval_log.rows():
            if int(row["step"]) == step and row["domain"] in domains:
                returns.setdefault(row["domain"], []).append(float(row["return"]))
        return {d: r for d, r in returns.items() if len(r) >= self.config.eval_episodes}

    def _drop_evals(self, step: int, domains: Sequence[str]) -> None:
        """Forgets the episodes logged at ``step`` in ``domains``: they are to be run again whole
        (with the same episode seeds), and counted once."""
        self.run.eval_log.keep(lambda r: not (int(r["step"]) == step and r["domain"] in domains))

    def final_evaluation(self) -> dict[str, float]:
        """The curriculum at the end of training: each final domain without all its episodes at
        this step (a resumed finished run owes none; one a stop cut short owes it again, whole),
        then the means of every final domain at this step, from the log."""
        domains = self._final_domains()
        returns = self._complete_evals(self.state.step, domains)
        owed = [d for d in domains if d not in returns]
        if owed:
            self._drop_evals(self.state.step, owed)
            self.evaluate(owed)
            returns = self._complete_evals(self.state.step, domains)
        if returns:
            self.last_eval = {d: float(np.mean(returns[d])) for d in domains if d in returns}
        return self.last_eval

    def _last_eval_step(self) -> int | None:
        """The step of the newest evaluation in the log (None before the first)."""
        rows = self.run.eval_log.rows()
        return int(rows[-1]["step"]) if rows else None

    def _log_episode(self, stream: Stream, result: EpisodeResult) -> None:
        row = {"step": self.state.step, "frames": self.state.step * self.action_repeat,
               "episode": self.state.episode, "env": stream.index, "return": result.return_,
               "length": result.length, "updates": self.state.updates,
               "wall_s": time.monotonic() - self._started}
        self.run.train_log.append(row)
        self.run.scalars(self.state.step, {"train/return": result.return_, "train/length": result.length})
        if self._bar is not None:
            elapsed = max(time.monotonic() - self._started, 1e-9)
            self._bar.set_postfix(ret=f"{result.return_:.1f}", upd=self.state.updates,
                                  upd_s=f"{(self.state.updates - self._started_updates) / elapsed:.2f}",
                                  **({"envs": len(self._live())} if len(self.streams) > 1 else {}), refresh=False)

    # --- evaluation ----------------------------------------------------------------------
    def evaluate(self, domains: Sequence[str] | None = None) -> dict[str, float]:
        """Deterministic episodes from view 0 on the eval split of each of ``domains`` (default
        ``eval_domains``), on the first live environment (between its training episodes; the
        others wait)."""
        cfg = self.config
        live = self._live()
        if not live:
            self.log(f"warning: no simulator to evaluate on at step {self.state.step}: evaluation skipped")
            return {}
        env = live[0].env
        means: dict[str, float] = {}
        for domain in cfg.eval_domains if domains is None else domains:
            returns = []
            for i in range(cfg.eval_episodes):
                reset = {"seed": EVAL_SEED_BASE + i, "domains": [domain] * self.num_views, "split": "eval"}
                try:
                    result = run_episode(env, self._deterministic, cfg.frame_stack, views=[0],
                                         reset_kwargs=reset, on_step=lambda step, action: self._stop)
                except (StepTimeout, SimulatorGone) as err:
                    self.log(f"warning: evaluation episode on {domain} given up: {err}")
                    self._lose(live[0], f"evaluation: {err}")  # not waited for again, episode by episode
                    return self._record_eval(means)
                if not result.completed:
                    break
                returns.append(result.return_)
                self.run.eval_log.append({"step": self.state.step, "frames": self.state.step * self.action_repeat,
                                          "domain": domain, "episode": i, "return": result.return_,
                                          "length": result.length})
            if returns:
                means[domain] = float(np.mean(returns))
        return self._record_eval(means)

    def _record_eval(self, means: dict[str, float]) -> dict[str, float]:
        """The evaluation's means into the logs (none: nothing is written)."""
        cfg = self.config
        if means:
            self.last_eval = means
            self.run.scalars(self.state.step, {f"eval/{d}": v for d, v in means.items()})
            self.log(f"eval at step {self.state.step}: "
                     + ", ".join(f"{d} {v:.1f}" for d, v in means.items()))
            self.run.plot_curve(f"{cfg.agent.algo} on {cfg.task}")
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
        loop = dataclasses.asdict(self.state)
        loop["update_debt"] -= sum(s.sent.owed for s in self._in_flight())  # charged, not counted yet
        save_checkpoint(self.run.checkpoint_path(step), {
            "loop": loop, "agent": self.agent.state_dict(),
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
            self.state = LoopState(**{k: v for k, v in state["loop"].items() if k in LOOP_FIELDS})
            self.rng.bit_generator.state = state["rng"]
            self.last_eval = dict(state.get("last_eval", {}))
            self.run.rewind(step)
            # An evaluation logged after this checkpoint at its step (the final one of a finished
            # run, or one at a step that was also a checkpoint's) is not run again, and the next
            # one is due a whole interval after it, not at the schedule it ended early. One that
            # the stop cut short runs again, whole, at the next episode's end: its episodes leave
            # the log, so each point of the curve has them all.
            last_eval = self._last_eval_step()
            domains = self.config.eval_domains
            if (last_eval == step and step < self.config.steps
                    and len(self._complete_evals(step, domains)) < len(set(domains))):
                self._drop_evals(step, domains)
                self.state.next_eval = step
            elif last_eval is not None:
                self.state.next_eval = max(self.state.next_eval, last_eval + self._eval_interval)
            self._resumed_from = step
            self.log(f"resumed from step {step} ({self.state.updates} updates, replay {len(replay)} transitions)")
            return step
        raise TrainingError(f"no usable checkpoint in {self.run.checkpoints}: " + "; ".join(errors))

    def export(self) -> None:
        """The single-view policy of view 0, as the policy node loads it, with the control period
        it was trained at (the policy node acts at that period) and, when the environment names
        them, its actuators in the action's order (what a controller's joints are matched to)."""
        names = list(getattr(self.envs[0], "actuator_names", None) or [])
        export_policy(self.agent, self.run.policy_path, {
            "task": self.config.task, "action_low": self.action_low.tolist(),
            "action_high": self.action_high.tolist(), "image_size": self.config.image_size,
            "frame_stack": self.config.frame_stack, "observer": self.observer_names[0],
            "algo": self.config.agent.algo, "step": self.state.step, "control_period_s": self.control_period_s,
            **({"actuator_names": names} if names else {}),
        })


def _reconnect(env: Any, reset: dict[str, Any]) -> Any:
    """In a worker thread: an own simulator whose process exited is started again
    (``env.recover``), then the reset that takes the environment back; its first step."""
    recover = getattr(env, "recover", None)
    if recover is not None:
        recover()
    return env.reset(**reset)


def budget_text(config: TrainConfig, action_repeat: int) -> str:
    """One line describing the budget, for the start-up log."""
    updates = max(0, config.steps - config.initial_steps) * config.updates_per_step
    return (f"{config.steps} steps ({config.steps * action_repeat} frames), {config.initial_steps} random, "
            f"~{math.floor(updates)} updates of batch {config.batch_size} (preset {config.preset})")
