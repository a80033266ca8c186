"""One lockstep simulator node, seen over ROS, as an environment with the World shape.

The node's ``camera_<k>/image_raw``, ``joint_states`` and ``step_info`` (under a namespace) are
joined by ``vibr_learner.observations.sync.StepSynchronizer``; ``action`` and the ``reset`` service drive it.
What the simulator is (task, action bounds and dimension, the actuators' names, action repeat,
control timestep) comes from its ``reset`` response, so anything that speaks the interface is an environment: no task
registry and no dm_control here.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from typing import Any, Callable, Sequence

import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import Image, JointState
from std_msgs.msg import Header
from vibr_msgs.msg import ActionCommand, StepInfo
from vibr_msgs.srv import ResetEpisode

from vibr_interface import (ACTION_TOPIC, JOINT_STATES_TOPIC, RESET_SERVICE, STEP_INFO_TOPIC, camera_topic,
                            full_topic, stamp_ns)
from vibr_interface.ros import (ALIVE_POLL_S, IMAGE_PROFILE, STATE_PROFILE, call_service, to_stamp,
                                wait_for_simulator)
from vibr_learner.observations.images import decode_image, fit_to
from vibr_learner.observations.sync import StepSynchronizer, SyncedStep

READY_STEPS = 16  # completed steps the environment keeps; in lockstep only one is ever in flight
# A step not complete this long after the learner starts waiting for it lost a best-effort
# image (the simulator answers in milliseconds): the action goes out again, and the simulator
# publishes the step again.
RESEND_AFTER_S = 0.5
START_TIMEOUT_S = 120.0  # a simulator imports dm_control and sets up EGL before it serves


def reset_request(image_size: int, seed: int | None = None, domains: Sequence[str] | None = None,
                  split: str | None = None) -> ResetEpisode.Request:
    """The learner's reset: the simulator renders at the learner's ``image_size`` (not 84 px
    shrunk here), so a simulator started by hand or by a launch file gives the pixels that own
    simulators and ``evaluate`` render, whatever size it was started with."""
    return ResetEpisode.Request(seed=-1 if seed is None else int(seed), domains=list(domains or []),
                                split=split or "", image_size=image_size)


class RosEnvironment:
    """One lockstep simulator node as an environment with the World shape.

    ``reset`` calls the ``reset`` service, learns from its response what the simulator is, and
    waits for the episode's first step; ``step_async`` publishes an ActionCommand that answers
    the last step (its stamp, episode and step index) and ``step_wait`` waits, on a condition
    set by the subscription callbacks, for the next synced step. A step still incomplete after
    RESEND_AFTER_S has its action published again (the simulator then re-publishes the step);
    one that does not arrive within ``timeout_s`` raises ``timeout_error``, with the drops
    counted by the synchronizer (which part was missing), so the trainer can warn and go on.
    Copies of a step already complete (the simulator re-publishes a waiting step for late
    subscribers) are counted by the synchronizer as ``late`` and never taken for a new step; an
    incomplete set older than the step taken (such a copy, part of it lost) is ``abandoned``,
    not dropped: nothing the learner waits for was lost.

    For a simulator process of the learner's own, ``process`` (an ``own_simulators.OwnSimulator``:
    ``alive()``, ``restart()``, ``restarts``) says whether it still runs: every wait asks it every
    ALIVE_POLL_S and gives up at once when it has exited, and ``recover`` (before a try to take it
    back) has it start again and waits until it serves.
    """

    # Its steps are computed by another process and step_wait only waits (thread-safe, GIL released):
    # the training loop waits for several such environments at once, each from a worker thread.
    parallel_steps = True

    def __init__(self, node: Node, namespace: str, num_views: int, image_size: int, timeout_s: float,
                 timeout_error: type[Exception], process: Any = None) -> None:
        self.namespace = namespace
        self.name = full_topic(namespace, "")
        self.num_views = num_views
        self.image_size = image_size
        self.timeout_s = timeout_s
        self._timeout_error = timeout_error
        self._process = process
        # What the simulator is, from its reset response (unknown before the first reset).
        self.task = ""
        self.action_low = self.action_high = np.zeros(0)
        self.action_dim = 0
        self.action_repeat = 1
        self.control_timestep = 0.0
        self.observer_names: list[str] = []
        self.actuator_names: list[str] = []  # empty when the simulator does not name them
        self.sync = StepSynchronizer(num_views, timeout_s=timeout_s, max_pending=32)
        self._cond = threading.Condition()
        self._ready: deque[SyncedStep] = deque(maxlen=READY_STEPS)
        self._current: SyncedStep | None = None
        self._action: ActionCommand | None = None  # the last one sent; None after a reset
        self.resent_actions = 0
        self._interrupted = False
        self._node = node
        self._subs = [node.create_subscription(Image, full_topic(namespace, camera_topic(k)),
                                               lambda msg, k=k: self._on_image(k, msg), IMAGE_PROFILE)
                      for k in range(num_views)]
        self._subs.append(node.create_subscription(JointState, full_topic(namespace, JOINT_STATES_TOPIC),
                                                   self._on_joint_state, STATE_PROFILE))
        self._subs.append(node.create_subscription(StepInfo, full_topic(namespace, STEP_INFO_TOPIC),
                                                   self._on_step_info, STATE_PROFILE))
        self._action_pub = node.create_publisher(ActionCommand, full_topic(namespace, ACTION_TOPIC), STATE_PROFILE)
        self._reset_client = node.create_client(ResetEpisode, full_topic(namespace, RESET_SERVICE))

    @property
    def control_period_s(self) -> float:
        """Seconds of one agent step on the simulator: action repeat x control timestep."""
        return self.action_repeat * self.control_timestep

    # --- subscription callbacks (executor thread) ----------------------------------------
    def _deliver(self, step: SyncedStep | None) -> None:
        if step is not None:
            with self._cond:
                self._ready.append(step)
                self._cond.notify_all()

    def _on_image(self, view: int, msg: Image) -> None:
        rgb = decode_image(msg.encoding, msg.height, msg.width, msg.step, msg.data)
        if rgb.shape[0] != self.image_size or rgb.shape[1] != self.image_size:
            rgb = fit_to(rgb, self.image_size)
        with self._cond:
            step = self.sync.add_image(view, stamp_ns(msg.header.stamp), rgb)
        self._deliver(step)

    def _on_joint_state(self, msg: JointState) -> None:
        with self._cond:
            step = self.sync.add_joint_state(stamp_ns(msg.header.stamp), msg.name, msg.position, msg.velocity)
        self._deliver(step)

    def _on_step_info(self, msg: StepInfo) -> None:
        with self._cond:
            step = self.sync.add_step_info(stamp_ns(msg.header.stamp), msg)
        self._deliver(step)

    @property
    def restarts(self) -> int:
        """How often its process was started again."""
        return self._process.restarts if self._process is not None else 0

    def _alive(self) -> bool:
        """Its process runs (if it is ours) and no interrupt asked the waits to end."""
        return not self._interrupted and (self._process is None or self._process.alive())

    def _gone_error(self) -> Exception:
        return self._timeout_error(f"{self.name}: interrupted" if self._interrupted
                                   else f"{self.name}: its simulator process exited")

    def recover(self) -> None:
        """Before a try to take it back: an own simulator whose process exited is started again
        (``restart`` raises once it may not) and waited for until it serves."""
        if self._process is None or self._process.alive():
            return
        self._process.restart()
        try:
            self.wait_ready(START_TIMEOUT_S, self._alive)
        except RuntimeError as err:  # it exited again while starting: the next try restarts it
            raise self._timeout_error(str(err)) from err

    # --- the World shape -----------------------------------------------------------------
    def wait_ready(self, timeout_s: float, alive: Callable[[], bool] = lambda: True) -> None:
        """Waits until the reset service is up and every topic is matched both ways."""
        wait_for_simulator(self.name, self._reset_client, self._action_pub, self._subs, timeout_s, alive)

    def reset(self, seed: int | None = None, domains: Sequence[str] | None = None,
              split: str | None = None) -> SyncedStep:
        request = reset_request(self.image_size, seed, domains, split)
        with self._cond:
            self._ready.clear()
        self._action = None
        service = full_topic(self.namespace, RESET_SERVICE)
        if not self._alive():
            raise self._gone_error()
        # A resend may start a spare episode.
        response = call_service(self._reset_client, request, self.timeout_s, alive=self._alive)
        if response is None:
            if not self._alive():
                raise self._gone_error()
            raise self._timeout_error(f"{service}: no response within {self.timeout_s} s")
        if not response.success:
            raise ValueError(f"{service} refused {request}: {response.message}")
        self._learn(response)
        self._current = self._wait_step(int(response.episode_index), 0)
        return self._current

    def _learn(self, response: ResetEpisode.Response) -> None:
        """What the simulator is, from its reset response; ValueError if it cannot serve."""
        if len(response.observer_names) != self.num_views:
            raise ValueError(f"the simulator under {self.name} renders {len(response.observer_names)} views "
                             f"({', '.join(response.observer_names)}), the learner is configured for "
                             f"{self.num_views}")
        low, high = np.asarray(response.action_low, np.float64), np.asarray(response.action_high, np.float64)
        if len(low) == 0 or low.shape != high.shape or not np.all(low < high) or not response.task:
            raise ValueError(f"the simulator under {self.name} describes no usable task and action bounds in its "
                             f"reset response (task {response.task!r}, action_low {low.tolist()}, action_high "
                             f"{high.tolist()}); it must fill them (vibr_msgs/srv/ResetEpisode)")
        names = list(response.actuator_names)
        if names and len(names) != len(low):
            raise ValueError(f"the simulator under {self.name} names {len(names)} actuators ({', '.join(names)}) "
                             f"for an action of {len(low)} entries")
        self.task, self.action_low, self.action_high, self.action_dim = response.task, low, high, len(low)
        self.actuator_names = names
        self.action_repeat = max(int(response.action_repeat), 1)
        self.control_timestep = float(response.control_timestep)
        self.observer_names = list(response.observer_names)

    def step(self, action: np.ndarray) -> SyncedStep:
        self.step_async(action)
        return self.step_wait()

    def step_async(self, action: np.ndarray) -> None:
        """Publishes the action; the simulator steps while the caller goes on."""
        if self._current is None:
            raise RuntimeError("step() before reset()")
        last = self._current
        self._action = ActionCommand(
            header=Header(stamp=to_stamp(last.stamp_ns)), episode_index=last.episode_index,
            step_index=last.step_index, data=[float(a) for a in np.asarray(action, dtype=np.float64).ravel()])
        self._action_pub.publish(self._action)

    def step_wait(self) -> SyncedStep:
        """The step that answers the action of ``step_async``."""
        last = self._current
        self._current = self._wait_step(last.episode_index, last.step_index + 1)
        return self._current

    def interrupt(self) -> None:
        """Makes a waiting ``step``/``reset`` give up now (a stop request must not wait for a timeout)."""
        with self._cond:
            self._interrupted = True
            self._cond.notify_all()

    def _wait_step(self, episode: int, step_index: int) -> SyncedStep:
        """The synced step (episode, step_index); steps of other episodes/indices are stale and skipped."""
        deadline = time.monotonic() + self.timeout_s
        resend_at = time.monotonic() + RESEND_AFTER_S
        with self._cond:
            while True:
                if not self._alive():
                    raise self._gone_error()
                while self._ready:
                    step = self._ready.popleft()
                    if step.episode_index == episode and step.step_index == step_index:
                        self.sync.abandon_before(step.stamp_ns)  # in lockstep no older step is awaited again
                        return step
                now = time.monotonic()
                if now >= deadline:
                    break
                if self._action is None:  # the first step of an episode: nothing to send again
                    self._cond.wait(min(deadline - now, ALIVE_POLL_S))
                    continue
                if now >= resend_at:
                    self._action_pub.publish(self._action)
                    self.resent_actions += 1
                    resend_at = now + RESEND_AFTER_S
                self._cond.wait(min(deadline, resend_at, now + ALIVE_POLL_S) - now)
            dropped = self.sync.expire(time.monotonic_ns() + self.sync.timeout_ns + 1)
        stats = self.sync.stats
        missing = sorted({part for d in dropped for part in d.missing})
        raise self._timeout_error(
            f"{self.name}: step {step_index} of episode {episode} incomplete after "
            f"{self.timeout_s:.1f} s" + (f" (missing {', '.join(missing)})" if missing else " (nothing arrived)")
            + f"; dropped sets so far: {stats.dropped}, by missing part: {dict(stats.missing)}")

    def drop_stats(self) -> dict[str, Any]:
        """What the synchronizer completed, dropped (by missing part) and saw again, for the summary."""
        with self._cond:
            return {"namespace": self.name, **self.sync.stats.as_dict(), "resent_actions": self.resent_actions}

    def close(self) -> None:
        for sub in self._subs:
            self._node.destroy_subscription(sub)
        self._node.destroy_publisher(self._action_pub)
        self._node.destroy_client(self._reset_client)
