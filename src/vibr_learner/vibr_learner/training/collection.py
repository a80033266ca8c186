"""Collection from several environments at once, for the training loop (no ROS here).

- :class:`Stream`: one environment and the episode it is running (frame stack, return, failures,
  the action in flight: :class:`Sent`), and whether it is lost (out of the loop, its taking back
  tried in the background) or gone (given up for good), with each loss and regain.
- :class:`SplitStep`: an in-process environment stepped in two halves like a remote one
  (``step_async`` keeps the action, ``step_wait`` steps), so the loop is the same for both.
- :class:`ReplayFeed`: the steps of N concurrent episodes into one ``MultiViewReplay``, which
  keeps each episode in consecutive slots.
"""

from __future__ import annotations

from collections import deque
from concurrent.futures import Future
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from vibr_learner.observations.frames import FrameStack
from vibr_learner.training.replay import MultiViewReplay


class SplitStep:
    """An environment without ``step_async`` (a ``World``) seen as one stepped elsewhere:
    ``step_async`` keeps the action and ``step_wait`` steps, so whatever the loop does between
    the two (the updates) runs before the step, where over ROS it runs during it."""

    def __init__(self, env: Any) -> None:
        self.env = env
        self._action: np.ndarray | None = None

    def __getattr__(self, name: str) -> Any:
        return getattr(self.env, name)

    def step_async(self, action: np.ndarray) -> None:
        self._action = action

    def step_wait(self) -> Any:
        return self.env.step(self._action)

    @property
    def control_period_s(self) -> float:
        """Seconds of one agent step: action repeat x physics control timestep."""
        return self.env.action_repeat * self.env.control_timestep


def split_step(env: Any) -> Any:
    """``env`` itself if it steps in two halves already, else a :class:`SplitStep` around it."""
    return env if hasattr(env, "step_async") else SplitStep(env)


class SimulatorGone(RuntimeError):
    """An environment cannot come back (its process keeps dying): its stream is given up for good."""


@dataclass(frozen=True)
class Sent:
    """An action on its way: what the replay stores of it, the updates charged for its step, and
    the wait for that step running in a worker thread (None: ``step_wait`` runs when received)."""

    action: np.ndarray
    owed: float
    waiting: Future | None


@dataclass
class Stream:
    """One environment of the loop and the episode it runs. ``waiting``: an observation waits for
    an action (not before a reset, nor after an episode's end or failure)."""

    index: int
    env: Any
    name: str
    frame_stack: int
    waiting: bool = False
    return_: float = 0.0
    length: int = 0
    steps: int = 0  # steps collected from this environment in this run
    failures: int = 0  # consecutive failed episodes
    lost_at_step: int | None = None  # lost (out of the loop) since this step; None while it is used
    gone: bool = False  # given up for good: not tried again
    sent: Sent | None = None  # the action whose step has not been received yet
    resetting: Future | None = None  # a reset running in a worker thread: an episode start, or a try to take it back
    next_try: float = 0.0  # time.monotonic() of the next try to take it back
    losses: list[dict] = field(default_factory=list)  # each loss: step, time, reason, and when regained
    _recent: deque = field(default_factory=deque)  # the episode's newest frame_stack views
    _frames: FrameStack | None = None  # built on the first call of stacks() in an episode, then kept up
    _stacks: np.ndarray | None = None

    @property
    def live(self) -> bool:
        return self.lost_at_step is None and not self.gone

    def lose(self, step: int, elapsed_s: float, reason: str) -> None:
        """Out of the loop from ``step`` (``elapsed_s`` into the run) for ``reason``."""
        self.lost_at_step = step
        self.waiting = False
        self.losses.append({"lost_at_step": step, "lost_at_s": round(elapsed_s, 2), "reason": reason,
                            "regained_at_step": None, "regained_at_s": None})

    def regain(self, step: int, elapsed_s: float) -> None:
        """Back in the loop at ``step``, at the start of an episode."""
        self.lost_at_step = None
        self.losses[-1].update(regained_at_step=step, regained_at_s=round(elapsed_s, 2))

    def observe(self, views: np.ndarray, first: bool) -> None:
        """The newest views of the running episode (``first``: of a new one), waiting for an action.
        Frame stacks cost a copy of every frame, so they are built only once an agent acts on them."""
        if first:
            self._recent, self._frames = deque(maxlen=self.frame_stack), None
            self.return_, self.length = 0.0, 0
        self._recent.append(views)
        if self._frames is not None:
            self._stacks = self._frames.push(views)
        self.waiting = True

    def stacks(self) -> np.ndarray:
        """``[V, 3 * frame_stack, H, W]`` of the newest views, as ``FrameStack`` stacks them."""
        if self._frames is None:
            self._frames = FrameStack(self.frame_stack)
            self._stacks = self._frames.reset(self._recent[0])  # the first frame repeats, as at an episode's start
            for views in list(self._recent)[1:]:
                self._stacks = self._frames.push(views)
        return self._stacks


@dataclass
class ReplayFeed:
    """Steps of several concurrent episodes into one replay that stores each episode in consecutive
    slots (its frame stacks and n-step returns are rebuilt from neighbouring slots).

    One stream at a time, the head, writes through; the others hold their episode's steps until
    it ends and the head's episode ends too. Then the held episodes are written, and the stream
    holding the most steps of a running episode writes them and becomes the head. With one stream
    every step goes straight into the replay, as if there were no feed. Held steps reach the
    replay at most one episode late; ``flush`` writes whatever is held (at the end of training).
    """

    replay: MultiViewReplay
    streams: int
    head: int | None = None
    held: list[list[tuple]] = field(default_factory=list)
    ended: list[list[tuple]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.held = [[] for _ in range(self.streams)]

    def add(self, stream: int, views: np.ndarray, action: np.ndarray | None, reward: float, discount: float,
            first: bool) -> None:
        """One time step of ``stream``'s episode, as ``MultiViewReplay.add`` takes it."""
        if first:
            self.end(stream)  # what it held is an episode that ended (given up, or its last step lost)
            if self.head is None:
                self.head = stream
        item = (views, action, reward, discount, first)
        if stream == self.head:
            self.replay.add(*item)
        else:
            self.held[stream].append(item)

    def end(self, stream: int) -> None:
        """``stream``'s episode ended (its last step, or given up)."""
        if stream != self.head:
            if self.held[stream]:
                self.ended.append(self.held[stream])
                self.held[stream] = []
            return
        self.head = None
        for episode in self.ended:
            self._write(episode)
        self.ended = []
        running = max(range(self.streams), key=lambda s: len(self.held[s]))
        if self.held[running]:
            self._write(self.held[running])
            self.held[running] = []
            self.head = running

    def flush(self) -> None:
        """Writes every held step; the episodes they belong to count as ended."""
        for stream in range(self.streams):
            self.end(stream)
        if self.head is not None:
            self.end(self.head)

    def _write(self, episode: list[tuple]) -> None:
        for item in episode:
            self.replay.add(*item)

