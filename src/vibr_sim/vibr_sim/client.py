"""A small Python driver for a running ``sim`` node over ROS (tests, benchmarks, scripts):
it joins each step's K images, joint state and step_info by their shared stamp, calls the
reset service and answers steps with actions. The learner has its own environment; this one
keeps every message so that what the node sent can be checked."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np
import rclpy
from rclpy.executors import SingleThreadedExecutor
from sensor_msgs.msg import CameraInfo, Image, JointState
from vibr_msgs.msg import ActionCommand, StepInfo
from vibr_msgs.srv import ResetEpisode

from vibr_interface import (ACTION_TOPIC, IMAGE_QOS, JOINT_STATES_TOPIC, RESET_SERVICE, STATE_QOS, STEP_INFO_TOPIC,
                            camera_info_topic, camera_topic, full_topic, stamp_ns)
from vibr_interface.ros import STATE_PROFILE, BackgroundSpin, call_service, qos_profile, wait_for_simulator


@dataclass
class ReceivedStep:
    """Everything the node published for one step."""

    stamp_ns: int
    info: StepInfo | None = None
    joint_state: JointState | None = None
    images: dict[int, Image] = field(default_factory=dict)
    arrival_order: list[str] = field(default_factory=list)

    def complete(self, num_views: int) -> bool:
        return self.info is not None and self.joint_state is not None and len(self.images) == num_views

    def rgb(self, k: int) -> np.ndarray:
        msg = self.images[k]
        return np.frombuffer(bytes(msg.data), np.uint8).reshape(msg.height, msg.width, 3)


class SimClient:
    """Subscribes to one sim node under ``namespace`` in its own rclpy context and thread."""

    def __init__(self, namespace: str = "", num_views: int = 2, name: str = "sim_client",
                 image_depth: int = IMAGE_QOS.depth) -> None:
        """``image_depth``: the history of the best-effort image subscriptions. The sensor-data
        profile's 5 is what a deployed subscriber has; a client that must see every step (a
        test checking each one) keeps more, so that its thread being held up on a loaded
        machine does not cost it the images published meanwhile."""
        self.num_views = num_views
        self.name = full_topic(namespace, "")
        self._context = rclpy.Context()
        rclpy.init(context=self._context)
        self.node = rclpy.create_node(name, context=self._context)
        self._cond = threading.Condition()
        self._partial: dict[int, ReceivedStep] = {}
        self.steps: list[ReceivedStep] = []
        self._last_index: dict[int, int] = {}  # episode -> highest step index seen in step_info
        image_qos = qos_profile(IMAGE_QOS, depth=image_depth)
        self._subs = [self.node.create_subscription(Image, full_topic(namespace, camera_topic(k)),
                                                    lambda m, k=k: self._add(m.header.stamp, "image", m, k),
                                                    image_qos) for k in range(num_views)]
        # Each camera's camera_info, by stamp (kept apart: a step is complete without them).
        self.camera_infos: dict[int, dict[int, CameraInfo]] = {}
        self._info_subs = [self.node.create_subscription(CameraInfo, full_topic(namespace, camera_info_topic(k)),
                                                         lambda m, k=k: self._add_camera_info(m, k), image_qos)
                           for k in range(num_views)]
        reliable = qos_profile(STATE_QOS, depth=100)
        self._subs.append(self.node.create_subscription(JointState, full_topic(namespace, JOINT_STATES_TOPIC),
                                                        lambda m: self._add(m.header.stamp, "joint", m), reliable))
        self._subs.append(self.node.create_subscription(StepInfo, full_topic(namespace, STEP_INFO_TOPIC),
                                                        lambda m: self._add(m.header.stamp, "info", m), reliable))
        self.action_pub = self.node.create_publisher(ActionCommand, full_topic(namespace, ACTION_TOPIC), STATE_PROFILE)
        self.reset_client = self.node.create_client(ResetEpisode, full_topic(namespace, RESET_SERVICE))
        executor = SingleThreadedExecutor(context=self._context)
        executor.add_node(self.node)
        self._spin = BackgroundSpin(executor, name="sim-client")

    def _add(self, stamp, kind: str, msg, view: int = 0) -> None:
        ns = stamp_ns(stamp)
        with self._cond:
            step = self._partial.setdefault(ns, ReceivedStep(ns))
            if kind == "image":
                step.images[view] = msg
            elif kind == "joint":
                step.joint_state = msg
            else:
                step.info = msg
                self._last_index[msg.episode_index] = max(msg.step_index, self._last_index.get(msg.episode_index, -1))
            step.arrival_order.append(kind if kind != "image" else f"image{view}")
            if step.complete(self.num_views):
                del self._partial[ns]
                self.steps.append(step)
                self._cond.notify_all()

    def _add_camera_info(self, msg: CameraInfo, view: int) -> None:
        with self._cond:
            self.camera_infos.setdefault(stamp_ns(msg.header.stamp), {})[view] = msg
            self._cond.notify_all()

    def wait_ready(self, timeout: float = 30.0, alive: Callable[[], bool] = lambda: True) -> None:
        """Until the reset service answers and every topic is matched both ways."""
        wait_for_simulator(self.name, self.reset_client, self.action_pub, self._subs, timeout, alive)

    def reset(self, seed: int = -1, domains: Sequence[str] = (), split: str = "", timeout: float = 20.0,
              wait_first: bool = True, image_size: int = 0) -> tuple[ResetEpisode.Response, ReceivedStep | None]:
        """Calls reset; returns the response and (if it succeeded and ``wait_first``) the new
        episode's complete first step. A node running free may outpace this subscriber so that
        best-effort images of that step are dropped: pass ``wait_first=False`` there."""
        request = ResetEpisode.Request(seed=seed, domains=list(domains), split=split, image_size=image_size)
        response = call_service(self.reset_client, request, timeout)  # a resend may start a spare episode
        if response is None:
            raise TimeoutError(f"reset: no response within {timeout} s")
        if not response.success or not wait_first:
            return response, None
        return response, self.wait_step(response.episode_index, 0, timeout)

    def act(self, step: ReceivedStep, action: Sequence[float], episode: int | None = None,
            step_index: int | None = None) -> None:
        """Publishes an ActionCommand answering ``step`` (or the given indices)."""
        msg = ActionCommand(episode_index=step.info.episode_index if episode is None else episode,
                            step_index=step.info.step_index if step_index is None else step_index,
                            data=[float(a) for a in action])
        msg.header.stamp = step.info.header.stamp
        self.action_pub.publish(msg)

    def wait_step(self, episode: int, step_index: int, timeout: float = 10.0) -> ReceivedStep:
        """The complete step (episode, step_index), waiting for it if needed."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                for step in reversed(self.steps):
                    if (step.info.episode_index, step.info.step_index) == (episode, step_index):
                        return step
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise TimeoutError(f"step {step_index} of episode {episode} did not arrive in {timeout} s")
                self._cond.wait(remaining)

    def count(self) -> int:
        """Complete steps received (every image, the joint state and step_info)."""
        with self._cond:
            return len(self.steps)

    def last_step_index(self, episode: int) -> int:
        """The highest step index step_info has shown for ``episode`` (-1 if none yet)."""
        with self._cond:
            return self._last_index.get(episode, -1)

    def produced(self) -> int:
        """Steps the node has published as far as step_info shows (also those whose messages
        this subscriber missed): the sum over episodes of the highest step index + 1."""
        with self._cond:
            return sum(i + 1 for i in self._last_index.values())

    def close(self) -> None:
        self._spin.stop()
        self.node.destroy_node()
        rclpy.shutdown(context=self._context)
