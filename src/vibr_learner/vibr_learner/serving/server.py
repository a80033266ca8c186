"""What the policy node does with each observation, without ROS: camera image -> policy input,
views of one stamp joined, frames picked at the trained control period, frame stack kept (and
restarted), action computed and guarded, a simulator's repeated step answered again, the
safe action sent while the camera is silent, the command in the order a controller lists its
joints.

The node (``vibr_learner.nodes.policy``) only maps topics and parameters onto this, so the
behaviour a robot sees is tested here directly: every accepted encoding gives the action of
the equivalent rgb8 image, a non-finite policy output never leaves as an action, the frame
stack restarts on a new episode or after a gap, and a camera faster than the control period
is acted on once per period.
"""

from __future__ import annotations

import statistics
from collections import OrderedDict, deque
from dataclasses import dataclass
from typing import TYPE_CHECKING, Sequence

import numpy as np
import torch

from vibr_learner.observations.frames import FrameStack
from vibr_learner.observations.images import decode_compressed, decode_image, fit_to

if TYPE_CHECKING:
    from vibr_learner.training.export import ExportedPolicy


@dataclass(frozen=True)
class StepMark:
    """The parts of a simulator's ``vibr_msgs/StepInfo`` that the policy node uses."""

    episode_index: int
    step_index: int
    first: bool


@dataclass(frozen=True)
class Observation:
    """The frames of the views stamped ``stamp_ns`` (``[V, H, W, 3] uint8``), with the
    simulator's step mark when one was joined; ``views`` names the cameras the frames are of
    (None: all of them, in order), as free-running cameras that drop out leave fewer."""

    stamp_ns: int
    frames: np.ndarray
    step: StepMark | None = None
    views: tuple[int, ...] | None = None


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


class ControlPacer:
    """Picks the camera frames a policy acts on, so that it acts once per control period (the
    spacing of its frames in training) on the newest frame, whatever the camera's rate.

    The choice goes by the frames' stamps on a grid one period apart: a frame is taken when
    it is the first one closer to the next grid point than the frame after it will be (at
    most half a frame interval early), so a 30 Hz camera beside an 80 ms policy gives frames
    67 and 100 ms apart, 80 ms on average, and each is acted on as it arrives (no waiting for
    a timer tick, and no dependence on when the frames happen to be delivered). A camera
    slower than the period has every frame taken (``camera_slower``); after a gap the grid
    starts again at the next frame. A stamp that does not increase starts the grid again.
    """

    SLOWER_MARGIN = 1.1  # frame intervals up to 10% above the period still count as keeping up

    def __init__(self, period_s: float, window: int = 8) -> None:
        if not period_s > 0:
            raise ValueError(f"the control period must be positive, got {period_s!r} s")
        self.period_ns = round(period_s * 1e9)
        self.skipped = 0  # frames not acted on
        self._intervals: deque[int] = deque(maxlen=window)
        self._last_stamp: int | None = None
        self._due: int | None = None

    @property
    def period_s(self) -> float:
        return self.period_ns / 1e9

    @property
    def frame_interval_s(self) -> float | None:
        """The camera's frame interval (median of the recent stamp differences)."""
        return statistics.median(self._intervals) / 1e9 if self._intervals else None

    @property
    def camera_slower(self) -> bool:
        """True while the camera's frames come further apart than the control period."""
        interval = self.frame_interval_s
        return interval is not None and interval > self.SLOWER_MARGIN * self.period_s

    def restart(self) -> None:
        """Forgets the grid and the camera's interval: the next frame is acted on and starts a grid
        (as at start-up; the node's activation)."""
        self._intervals.clear()
        self._last_stamp = self._due = None

    def take(self, stamp_ns: int) -> bool:
        """Whether to act on the frame stamped ``stamp_ns`` (called for every frame, in order)."""
        if self._last_stamp is not None and stamp_ns <= self._last_stamp:
            self._intervals.clear()
            self._due = None
        elif self._last_stamp is not None:
            self._intervals.append(stamp_ns - self._last_stamp)
        self._last_stamp = stamp_ns
        if self._due is None:
            self._due = stamp_ns + self.period_ns
            return True
        early = min(statistics.median(self._intervals), self.period_ns) // 2
        if stamp_ns < self._due - early:
            self.skipped += 1
            return False
        due = self._due + self.period_ns
        if stamp_ns >= due - early:  # behind the grid (a gap, or a slow camera): restart it here
            due = stamp_ns + self.period_ns
        self._due = due
        return True


class Watchdog:
    """When the safe action goes out instead of the policy's: at every check (the node checks
    every watchdog period) once no usable image came for more than ``timeout_s``, counted from
    the start before the first image, until an image comes again. Checked every period, the
    first safe action comes within the timeout plus one period and then one per period."""

    def __init__(self, timeout_s: float, now_s: float) -> None:
        if not timeout_s > 0:
            raise ValueError(f"the image timeout must be positive, got {timeout_s!r} s")
        self.timeout_s = float(timeout_s)
        self.silent = False  # the safe action is going out
        self._last_image_s = now_s

    def image(self, now_s: float) -> bool:
        """A usable image came at ``now_s`` (monotonic seconds); True when it ends a silence."""
        self._last_image_s = now_s
        ended, self.silent = self.silent, False
        return ended

    def check(self, now_s: float) -> float | None:
        """The seconds without an image when the safe action is due at ``now_s``, else None."""
        silent_s = now_s - self._last_image_s
        if silent_s <= self.timeout_s:
            return None
        self.silent = True
        return silent_s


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

    The frame stack restarts on a step mark flagged ``first`` (or of another episode), when
    more than ``gap_timeout_s`` passed since the previous observation, since frames from before
    a gap would mislead the policy about velocities, and when a stamp goes backwards.

    ``offer`` paces observations from a camera at ``control_period_s`` (``ControlPacer``);
    ``None`` acts on every one. A simulator's steps (observations with a step mark) are each
    one control period of simulated time, so every one is acted on.
    """

    REANSWER_AFTER_S = 0.1  # a repeated step is answered again at most this often

    def __init__(self, policy: ExportedPolicy, gap_timeout_s: float = 0.5,
                 safe_action: Sequence[float] | None = None, control_period_s: float | None = None) -> None:
        if gap_timeout_s <= 0:
            raise ValueError(f"gap_timeout_s must be positive, got {gap_timeout_s}")
        if control_period_s is not None and not gap_timeout_s > control_period_s:
            raise ValueError(f"gap_timeout_s ({gap_timeout_s} s) must exceed the control period "
                             f"({control_period_s} s), or every observation would restart the frame stack")
        self.policy = policy
        self.gap_timeout_s = float(gap_timeout_s)
        self.pacer = ControlPacer(control_period_s) if control_period_s is not None else None
        self.action_low = np.asarray(policy.metadata["action_low"], dtype=np.float64)
        self.action_high = np.asarray(policy.metadata["action_high"], dtype=np.float64)
        self.safe_action = self._checked_safe_action(safe_action)
        self.restarts = 0
        self.nonfinite = 0  # outputs that were NaN, inf or of the wrong size
        self.failures = 0  # observations answered with the safe action (non-finite output or an error)
        self._stacks: dict[int, FrameStack] = {}  # per camera: one that drops out and returns starts afresh
        self._last_time_s: float | None = None
        self._last_stamp_ns: int | None = None
        self._answered: tuple[int, Decision] | None = None  # the last observation's stamp and answer
        self._answered_s = 0.0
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

    def restart(self) -> None:
        """The next observation restarts the frame stack and is acted on (the pacer's grid starts
        again at it), as the first one after start-up: what came before is not the robot's
        present (the node was inactive in between)."""
        self._last_time_s = self._last_stamp_ns = None
        self._answered = None
        if self.pacer is not None:
            self.pacer.restart()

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
        ``vibr_learner.observations.images``); ``ValueError`` for an encoding or size that does not fit."""
        return fit_to(decode_image(encoding, height, width, step, data), self.policy.image_size)

    def compressed_frame(self, format: str, data) -> np.ndarray:
        """A ``sensor_msgs/CompressedImage`` payload as the policy's input (see ``frame``)."""
        return fit_to(decode_compressed(format, data), self.policy.image_size)

    def offer(self, observation: Observation, now_s: float) -> Decision | None:
        """The guarded action for ``observation`` if it is one to act on (see the class), else None."""
        if observation.step is None and self.pacer is not None and not self.pacer.take(observation.stamp_ns):
            return None
        return self.act(observation, now_s)

    def answer_again(self, stamp_ns: int, now_s: float) -> Decision | None:
        """The answer to the last observation when ``stamp_ns`` is its stamp (a simulator that
        publishes its step again did not get the answer), at most every ``REANSWER_AFTER_S``."""
        if self._answered is None or self._answered[0] != stamp_ns or now_s - self._answered_s < self.REANSWER_AFTER_S:
            return None
        self._answered_s = now_s
        return self._answered[1]

    def act(self, observation: Observation, now_s: float) -> Decision:
        """The guarded action for ``observation``, received at ``now_s`` (monotonic seconds)."""
        decision = self._decide(observation, now_s)
        self._answered, self._answered_s = (observation.stamp_ns, decision), now_s
        return decision

    def _decide(self, observation: Observation, now_s: float) -> Decision:
        mark = observation.step
        restart = (self._last_time_s is None or now_s - self._last_time_s > self.gap_timeout_s
                   or (self._last_stamp_ns is not None and observation.stamp_ns < self._last_stamp_ns)
                   or (mark is not None and (mark.first or mark.episode_index != self._episode)))
        self._last_time_s = now_s
        self._last_stamp_ns = observation.stamp_ns
        if restart:
            self._stacks = {}
            self.restarts += 1
            self._episode = mark.episode_index if mark is not None else self._episode + 1
            self._step = 0
        else:
            self._step += 1
        stacks = self._stacked(observation)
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

    def _stacked(self, observation: Observation) -> np.ndarray:
        """The observation's views pushed onto their frame stacks, ``[V, 3*frame_stack, H, W]``;
        a view that was not in the previous observation starts its stack afresh."""
        views = observation.views if observation.views is not None else tuple(range(len(observation.frames)))
        stacks, kept = [], {}
        for view, frame in zip(views, observation.frames):
            stack = self._stacks.get(view)
            if stack is None:
                stack = FrameStack(self.policy.frame_stack)
                stacks.append(stack.reset(frame[None]))
            else:
                stacks.append(stack.push(frame[None]))
            kept[view] = stack
        self._stacks = kept
        return np.concatenate(stacks)

    def _safe_instead(self, episode: int, step: int, restarted: bool, why: str) -> Decision:
        self.failures += 1
        return Decision(self.safe_action.copy(), episode, step, restarted, safe=True,
                        error=f"{why}; sent the safe action {self.safe_action.tolist()}")


class CommandOrder:
    """The policy's action in the order a controller lists its joints.

    ``actuators`` are the policy's names of its action entries, in order (its metadata; None
    for a policy exported before they were recorded); ``joints`` those a controller expects, in
    its order (a ros2_control forward command controller's ``joints``). Empty ``joints`` keeps the
    policy's order. Otherwise both must name the same actuators, each once: a ``ValueError``
    names what is missing and what is unknown, since a command in another order would drive
    each joint with another joint's action.
    """

    def __init__(self, actuators: Sequence[str] | None, joints: Sequence[str]) -> None:
        self.actuators = list(actuators) if actuators is not None else None
        self.joints = list(joints)
        self.index: np.ndarray | None = None  # command[i] = action[index[i]]; None: as it is
        if not self.joints:
            return
        if self.actuators is None:
            raise ValueError(f"command_joints {self.joints} cannot be matched: the policy file names no actuators "
                             f"(it was exported before policies recorded them); leave command_joints empty and "
                             f"list the controller's joints in the policy's action order")
        repeated = sorted({j for j in self.joints if self.joints.count(j) > 1})
        missing = [a for a in self.actuators if a not in self.joints]
        unknown = [j for j in self.joints if j not in self.actuators]
        if repeated or missing or unknown:
            problems = ([f"{', '.join(missing)} missing"] if missing else []) + (
                [f"{', '.join(unknown)} not among them"] if unknown else []) + (
                [f"{', '.join(repeated)} named more than once"] if repeated else [])
            raise ValueError(f"command_joints {self.joints} do not name the policy's actuators {self.actuators}: "
                             f"{'; '.join(problems)}")
        if self.joints != self.actuators:
            self.index = np.array([self.actuators.index(j) for j in self.joints])

    def command(self, action: np.ndarray) -> np.ndarray:
        """``action`` (the policy's order) in the controller's order."""
        return action if self.index is None else action[self.index]
