"""What the policy node does with each observation, without ROS: camera image -> policy input,
views of one stamp joined, frame stack kept (and restarted), action computed and guarded.

The node (``vibr_learner.nodes.policy``) only maps topics and parameters onto this, so the
behaviour a robot sees is tested here directly: every accepted encoding gives the action of
the equivalent rgb8 image, a non-finite policy output never leaves as an action, and the
frame stack restarts on a new episode or after a gap.
"""

from __future__ import annotations

from collections import OrderedDict, deque
from dataclasses import dataclass
from typing import TYPE_CHECKING, Sequence

import numpy as np
import torch

from vibr_learner.frames import FrameStack
from vibr_learner.images import decode_image, fit_to

if TYPE_CHECKING:
    from vibr_learner.export import ExportedPolicy


@dataclass(frozen=True)
class StepMark:
    """The parts of a simulator's ``vibr_msgs/StepInfo`` that the policy node uses."""

    episode_index: int
    step_index: int
    first: bool


@dataclass(frozen=True)
class Observation:
    """The frames of all views stamped ``stamp_ns`` (``[V, H, W, 3] uint8``), with the
    simulator's step mark when one was joined."""

    stamp_ns: int
    frames: np.ndarray
    step: StepMark | None = None


class _Pending:
    """The parts of one stamp received so far."""

    __slots__ = ("frames", "step", "need_step")

    def __init__(self, num_views: int) -> None:
        self.frames: list[np.ndarray | None] = [None] * num_views
        self.step: StepMark | None = None
        self.need_step = False

    def complete(self) -> bool:
        return all(f is not None for f in self.frames) and (self.step is not None or not self.need_step)


class ObservationJoiner:
    """Joins the frames of V image topics, and the step mark when ``need_step`` says a
    simulator publishes one, that share one ``header.stamp`` (synchronized cameras, or the
    K views of one simulator step).

    A complete set is handed out at once; incomplete sets older than it can no longer be acted
    on and are dropped, as is the oldest set when more than ``max_pending`` are open. Parts of
    an already finished stamp are ignored (``late``). With one view and no step mark every
    frame is an observation by itself.
    """

    def __init__(self, num_views: int, max_pending: int = 8) -> None:
        if num_views < 1:
            raise ValueError(f"num_views must be at least 1, got {num_views}")
        if max_pending < 1:
            raise ValueError(f"max_pending must be at least 1, got {max_pending}")
        self.num_views = num_views
        self.max_pending = max_pending
        self.dropped = 0
        self.late = 0
        self._pending: OrderedDict[int, _Pending] = OrderedDict()  # in order of first arrival
        self._finished: deque[int] = deque(maxlen=4 * max_pending)

    def add_frame(self, view: int, stamp_ns: int, frame: np.ndarray, need_step: bool) -> Observation | None:
        """Adds view ``view``'s frame; ``need_step``: wait for the step mark of this stamp too."""
        if not 0 <= view < self.num_views:
            raise ValueError(f"view {view} is outside 0..{self.num_views - 1}")
        pending = self._slot(stamp_ns)
        if pending is None:
            return None
        pending.frames[view] = frame
        pending.need_step = need_step
        return self._finish_if_complete(stamp_ns, pending)

    def add_step(self, stamp_ns: int, mark: StepMark) -> Observation | None:
        """Adds the simulator's step mark of the step stamped ``stamp_ns``."""
        pending = self._slot(stamp_ns)
        if pending is None:
            return None
        pending.step = mark
        return self._finish_if_complete(stamp_ns, pending)

    def _slot(self, stamp_ns: int) -> _Pending | None:
        if stamp_ns in self._finished:
            self.late += 1
            return None
        pending = self._pending.get(stamp_ns)
        if pending is None:
            while len(self._pending) >= self.max_pending:
                self._pending.popitem(last=False)
                self.dropped += 1
            pending = self._pending[stamp_ns] = _Pending(self.num_views)
        return pending

    def _finish_if_complete(self, stamp_ns: int, pending: _Pending) -> Observation | None:
        if not pending.complete():
            return None
        # This set and every one opened before it are finished.
        while True:
            stamp, _ = self._pending.popitem(last=False)
            self._finished.append(stamp)
            if stamp == stamp_ns:
                break
            self.dropped += 1
        return Observation(stamp_ns, np.stack(pending.frames), pending.step)


@dataclass(frozen=True)
class Decision:
    """The action to publish for one observation and what led to it.

    ``safe`` is True when the policy's output was not finite (or the policy raised) and
    ``action`` is the safe action instead (``error`` says why). Without a step mark,
    ``episode_index`` counts frame-stack restarts and ``step_index`` the observations since
    the last one.
    """

    action: np.ndarray
    episode_index: int
    step_index: int
    restarted: bool
    safe: bool = False
    error: str | None = None


class PolicyServer:
    """Serves one exported policy: prepares frames, keeps the frame stack, guards the output.

    The frame stack restarts on a step mark flagged ``first`` (or of another episode), and when
    more than ``gap_timeout_s`` passed since the previous observation, since frames from before
    a gap would mislead the policy about velocities.
    """

    def __init__(self, policy: ExportedPolicy, gap_timeout_s: float = 0.5,
                 safe_action: Sequence[float] | None = None) -> None:
        if gap_timeout_s <= 0:
            raise ValueError(f"gap_timeout_s must be positive, got {gap_timeout_s}")
        self.policy = policy
        self.gap_timeout_s = float(gap_timeout_s)
        self.action_low = np.asarray(policy.metadata["action_low"], dtype=np.float64)
        self.action_high = np.asarray(policy.metadata["action_high"], dtype=np.float64)
        self.safe_action = self._checked_safe_action(safe_action)
        self.restarts = 0
        self.nonfinite = 0  # outputs that were NaN, inf or of the wrong size
        self.failures = 0  # observations answered with the safe action (non-finite output or an error)
        self._stack = FrameStack(policy.frame_stack)
        self._last_time_s: float | None = None
        self._episode = -1
        self._step = 0
        self._warm_up()

    def _warm_up(self, calls: int = 3) -> None:
        """Runs the policy on blank stacks, so that TorchScript's first (profiling and
        optimizing) calls happen at start-up and not on the first camera frame."""
        size = self.policy.image_size
        blank = np.zeros((1, 3 * self.policy.frame_stack, size, size), dtype=np.uint8)
        with torch.inference_mode():
            for _ in range(calls):
                self.policy.act(blank)

    @property
    def action_dim(self) -> int:
        return int(self.action_low.shape[0])

    def _checked_safe_action(self, safe_action: Sequence[float] | None) -> np.ndarray:
        if safe_action is None or len(safe_action) == 0:
            return np.clip(np.zeros(self.action_dim), self.action_low, self.action_high)
        action = np.asarray(safe_action, dtype=np.float64)
        if action.shape != self.action_low.shape:
            raise ValueError(f"safe_action has {action.size} entries; the policy's action has {self.action_dim}")
        if not np.all(np.isfinite(action)):
            raise ValueError(f"safe_action {action.tolist()} is not finite")
        if np.any(action < self.action_low) or np.any(action > self.action_high):
            raise ValueError(f"safe_action {action.tolist()} lies outside the action bounds "
                             f"[{self.action_low.tolist()}, {self.action_high.tolist()}]")
        return action

    def frame(self, encoding: str, height: int, width: int, step: int, data) -> np.ndarray:
        """A ``sensor_msgs/Image`` payload as the policy's ``H x W x 3`` RGB input (see
        ``vibr_learner.images``); ``ValueError`` for an encoding or size that does not fit."""
        return fit_to(decode_image(encoding, height, width, step, data), self.policy.image_size)

    def act(self, observation: Observation, now_s: float) -> Decision:
        """The guarded action for ``observation``, received at ``now_s`` (monotonic seconds)."""
        mark = observation.step
        restart = (self._last_time_s is None or now_s - self._last_time_s > self.gap_timeout_s
                   or (mark is not None and (mark.first or mark.episode_index != self._episode)))
        self._last_time_s = now_s
        if restart:
            stacks = self._stack.reset(observation.frames)
            self.restarts += 1
            self._episode = mark.episode_index if mark is not None else self._episode + 1
            self._step = 0
        else:
            stacks = self._stack.push(observation.frames)
            self._step += 1
        episode, step = (mark.episode_index, mark.step_index) if mark is not None else (self._episode, self._step)
        try:
            with torch.inference_mode():  # no autograd bookkeeping at all
                action = np.asarray(self.policy.act(stacks), dtype=np.float64).reshape(-1)
        except (RuntimeError, ValueError) as err:  # torch reports failures as RuntimeError
            return self._safe_instead(episode, step, restart, f"the policy failed ({err})")
        if action.shape != self.action_low.shape or not np.all(np.isfinite(action)):
            self.nonfinite += 1
            return self._safe_instead(episode, step, restart,
                                      f"policy output {action.tolist()} is not a finite action of size "
                                      f"{self.action_dim}")
        return Decision(np.clip(action, self.action_low, self.action_high), episode, step, restart)

    def _safe_instead(self, episode: int, step: int, restarted: bool, why: str) -> Decision:
        self.failures += 1
        return Decision(self.safe_action.copy(), episode, step, restarted, safe=True,
                        error=f"{why}; sent the safe action {self.safe_action.tolist()}")
