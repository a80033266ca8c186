"""The ``sim`` node: a World on ROS 2 topics.

Per step it publishes ``camera_<k>/image_raw`` (rgb8) and its ``camera_<k>/camera_info`` (the
view's intrinsics, as a camera driver sends them; both sensor-data QoS), then ``joint_states``,
then ``step_info`` (reliable), all with one ``header.stamp``. ``lockstep`` mode steps when the
ActionCommand answering the current (episode_index, step_index) arrives. The step waiting for
its action goes out again, under the stamp it first went out with, whenever someone may lack
it: an action that answers the step before (its sender lost a best-effort image), a new
subscriber of the images or step_info (it joined after the step went out), and every
``republish_period_s`` while it waits. ``realtime`` mode steps on a timer with the last valid
action. The ``reset`` service starts a new episode, describes the simulator in its response
(task, action bounds, action repeat, control timestep) and publishes the episode's first step
after it; after a last step the next episode starts by itself. Parameters: ``SimParameters``
(config/sim.yaml is written from it).
"""

from __future__ import annotations

import sys
import time
from collections import deque
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import rclpy
from builtin_interfaces.msg import Time
from rclpy.event_handler import PublisherEventCallbacks, QoSPublisherMatchedInfo
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, Image, JointState
from std_msgs.msg import Header
from vibr_msgs.msg import ActionCommand, StepInfo
from vibr_msgs.srv import ResetEpisode

from vibr_interface import (ACTION_TOPIC, JOINT_STATES_TOPIC, RESET_SERVICE, STEP_INFO_TOPIC, camera_info_topic,
                            camera_topic)
from vibr_interface.ros import IMAGE_PROFILE, STATE_PROFILE, fill_step_info, to_stamp
import vibr_params
from .cameras import DISTORTION_MODEL
from .observers import ObserverSpec
from vibr_params import param
from .world import ActionError, World, WorldStep

MODES = ("lockstep", "realtime")
_FREE_RUN_BATCH_S = 0.01
# A publisher learns of a new subscriber a moment before the subscriber learns of the publisher,
# and a subscriber drops what comes from a publisher it does not know yet: wait this long.
_MATCH_SETTLE_S = 0.2

@dataclass
class SimParameters:
    """The node's parameters (read-only): defaults and descriptions; config/sim.yaml is written from them."""

    YAML_HEADER: ClassVar[str] = (
        "Defaults of the vibr_sim `sim` node, written from vibr_sim.node.SimParameters by python -m\n"
        "vibr_params vibr_sim.node:SimParameters src/vibr_sim/config/sim.yaml (tests/test_parameters.py\n"
        "checks it). Override with --ros-args -p name:=value or --params-file; ros2 param describe, or\n"
        "docs/sim.md, describes each.")

    task: str = param("cartpole_swingup", "a DCS task (cartpole_swingup, walker_walk, cheetah_run, finger_spin, "
                      "reacher_easy, ball_in_cup_catch), any dm_control suite task as domain_task, or a plug-in "
                      "entry point package.module:factory or path/file.py:factory (docs/own_robot.md)")
    observers: list[str] = param(["C0", "C2"], "one curriculum domain per view (C0..C4), or full observer names "
                                 "like C2-eval-cam1-seed7")
    split: str = param("train", "background video split of observers that do not name one: train or eval")
    cameras: list[str] = param(["0"], "MuJoCo camera per observer, by name or index; a single value applies to "
                               "all observers")
    seed: int = param(0, "world seed; episode e without a reset seed is seeded from (seed, e)")
    image_size: int = param(84, "width and height of every image, pixels, until a reset asks for another size "
                            "(a learner asks for its own)")
    quality: str = param("fast", "render quality: fast (no shadows, reflections, MSAA; ~1 ms/view) or standard "
                         "(DMC look)")
    mode: str = param("lockstep", "lockstep (wait for the action of each step) or realtime (fixed rate, hold the "
                      "last action)")
    rate_hz: float = param(-1.0, "realtime mode: steps per second; negative: the task's control rate (1 / (action "
                           "repeat x control timestep), what a policy trained on it acts at); 0 runs as fast as the "
                           "simulator can")
    background_dir: str = param("", "DAVIS-style folder <dir>/<video>/<frame>.jpg; empty uses the built-in "
                                "offline set")
    wait_warning_period_s: float = param(10.0, "lockstep: log a warning every this many seconds while waiting for "
                                         "an action")
    republish_period_s: float = param(1.0, "lockstep: publish the step that waits for its action again (same "
                                      "stamp) every this many seconds while it waits, so that a subscriber that "
                                      "joined late gets it; 0: only when a new subscriber matches")
    frame_id_prefix: str = param("camera_", "header.frame_id of camera k is <prefix><k>")

    def validate(self) -> None:
        """ValueError naming the first bad parameter (task, observers, cameras: the World checks them)."""
        if self.mode not in MODES:
            raise ValueError(f"unknown mode {self.mode!r}; valid modes: {', '.join(MODES)}")
        if not self.wait_warning_period_s > 0:
            raise ValueError(f"wait_warning_period_s must be > 0, got {self.wait_warning_period_s}")
        if not self.republish_period_s >= 0:
            raise ValueError(f"republish_period_s must be >= 0, got {self.republish_period_s}")


def observer_specs(observers: list[str], split: str, cameras: list[str | int]) -> list[ObserverSpec]:
    """Specs from the node's parameters: a bare domain takes ``split``, ``cameras[k]`` (or the
    single camera) and seed k+1; a full name keeps what it names."""
    if len(cameras) not in (1, len(observers)):
        raise ValueError(f"cameras has {len(cameras)} entries for {len(observers)} observers (give 1 or "
                         f"{len(observers)})")
    specs = []
    for k, text in enumerate(observers):
        camera = cameras[k if len(cameras) > 1 else 0]
        parts = text.split("-")
        spec = ObserverSpec.parse(text, default_seed=k + 1)
        if not any(p in ("train", "eval") for p in parts[1:]):
            spec = ObserverSpec(spec.domain, split, spec.camera, spec.seed)
        if not any(p.startswith("cam") for p in parts[1:]):
            camera = int(camera) if isinstance(camera, str) and camera.isdigit() else camera
            spec = ObserverSpec(spec.domain, spec.split, camera, spec.seed)
        spec.validate()
        specs.append(spec)
    return specs


class SimNode(Node):
    """Maps the parameters, topics and service onto one World."""

    def __init__(self) -> None:
        super().__init__("sim")
        p = vibr_params.declare(self, SimParameters(), read_only=True)
        p.validate()
        specs = observer_specs(p.observers, p.split, p.cameras)
        self.mode = p.mode
        self.world = World(p.task, specs, image_size=p.image_size, quality=p.quality, seed=p.seed,
                           background_dir=p.background_dir or None)
        self._frame_id_prefix = p.frame_id_prefix
        self._make_messages()
        self._info_msg = StepInfo()
        matched = PublisherEventCallbacks(matched=self._on_matched)
        self._image_pubs = [self.create_publisher(Image, camera_topic(k), IMAGE_PROFILE, event_callbacks=matched)
                            for k in range(self.world.num_views)]
        self._camera_info_pubs = [self.create_publisher(CameraInfo, camera_info_topic(k), IMAGE_PROFILE)
                                  for k in range(self.world.num_views)]
        self._joint_pub = self.create_publisher(JointState, JOINT_STATES_TOPIC, STATE_PROFILE)
        self._info_pub = self.create_publisher(StepInfo, STEP_INFO_TOPIC, STATE_PROFILE, event_callbacks=matched)
        self.create_subscription(ActionCommand, ACTION_TOPIC, self._on_action, STATE_PROFILE)
        self.create_service(ResetEpisode, RESET_SERVICE, self._on_reset)
        self.refused: dict[str, int] = {"length": 0, "nonfinite": 0}
        self.steps_published = 0
        # Re-publications of the waiting step, by cause.
        self.republished: dict[str, int] = {"repeated action": 0, "new subscriber": 0, "waiting": 0}
        self._republish_timer = None  # the one-shot timer of a new subscriber's re-publication
        # What a repeated action can ask for again, with the stamps it went out with: the current
        # step and, while it is an episode's first, the previous episode's last step (lockstep
        # follows a last step at once with the next episode's first).
        self._recent: deque[tuple[WorldStep, Time]] = deque(maxlen=2)
        # Wall-clock and process CPU time in World.step (rendering included) and in building and
        # publishing messages; CPU time is what the code costs whatever else runs on the machine.
        self._world_s = self._publish_s = self._world_cpu_s = self._publish_cpu_s = 0.0
        self._first_published: float | None = None
        self._cpu_at_first = self._cpu_at_last = 0.0  # process CPU time (all threads) at the first and last step
        self._current: WorldStep | None = None
        self._published_at = self._sent_at = time.monotonic()
        self._held_action = np.clip(np.zeros(self.world.action_dim), self.world.action_low, self.world.action_high)
        self._publish_pending = self.create_guard_condition(self._publish_current)
        self._current = self.world.reset()
        self._publish_pending.trigger()
        if self.mode == "realtime":
            rate = p.rate_hz if p.rate_hz >= 0 else 1.0 / self.world.control_period_s
            if rate > 0:
                self.create_timer(1.0 / rate, self._realtime_step)
            else:
                self._free_run = self.create_guard_condition(self._free_run_batch)
                self._free_run.trigger()
        else:
            self._wait_warning_period = p.wait_warning_period_s
            self.create_timer(self._wait_warning_period / 4, self._warn_if_waiting)
            self._republish_period = p.republish_period_s
            if self._republish_period > 0:
                self.create_timer(self._republish_period / 4, self._republish_if_waiting)
        self.get_logger().info(
            f"{p.task} with {self.world.num_views} views ({', '.join(self.world.observer_names)}; cameras "
            f"{', '.join(self.world.camera_names)}), "
            f"{p.image_size} px, quality {p.quality}, {self.mode}"
            + (f" at {rate:g} Hz" if self.mode == "realtime" else ""))

    def _make_messages(self) -> None:
        """The messages reused per step, for the world's image size: only the stamp and the
        pixels change; a view's camera_info shares its header."""
        height, width = self.world.image_size
        self._image_msgs = [Image(header=Header(frame_id=f"{self._frame_id_prefix}{k}"), height=height,
                                  width=width, encoding="rgb8", is_bigendian=0, step=3 * width)
                            for k in range(self.world.num_views)]
        self._info_msgs = [CameraInfo(header=Header(frame_id=image.header.frame_id), height=c.height, width=c.width,
                                      distortion_model=DISTORTION_MODEL, d=c.d, k=c.k, r=c.r, p=c.p)
                           for image, c in zip(self._image_msgs, self.world.camera_intrinsics)]

    # --- publishing ------------------------------------------------------------------------
    def _publish_current(self) -> None:
        """Publishes the current step under a new stamp; in lockstep, a last step is followed
        by the next episode's first."""
        step = self._current
        stamp = to_stamp(self.get_clock().now().nanoseconds)
        self._publish(step, stamp)
        if self._recent and not self._recent[-1][0].last:
            self._recent.clear()
        self._recent.append((step, stamp))
        self.steps_published += 1
        self._published_at = self._sent_at = time.monotonic()
        self._cpu_at_last = time.process_time()
        if self._first_published is None:
            self._first_published, self._cpu_at_first = self._published_at, self._cpu_at_last
        if step.last and self.mode == "lockstep":
            # No action leads to a first step: start the next episode right away.
            self._step_world(self._held_action)
            self._publish_pending.trigger()

    def _publish(self, step: WorldStep, stamp: Time) -> None:
        """The K images, each with its camera_info, the joint state, then step_info, all stamped ``stamp``."""
        started, started_cpu = time.perf_counter(), time.process_time()
        for k, image in enumerate(step.images):
            msg, info = self._image_msgs[k], self._info_msgs[k]
            msg.header.stamp = info.header.stamp = stamp
            msg.data = image.tobytes()
            self._image_pubs[k].publish(msg)
            self._camera_info_pubs[k].publish(info)
        header = Header(stamp=stamp)
        self._joint_pub.publish(JointState(header=header, name=step.joint_names,
                                           position=step.joint_positions.tolist(),
                                           velocity=step.joint_velocities.tolist()))
        self._info_msg.header = header
        self._info_pub.publish(fill_step_info(self._info_msg, step, task=self.world.task,
                                              action_repeat=self.world.action_repeat,
                                              observer_names=self.world.observer_names))
        self._publish_s += time.perf_counter() - started
        self._publish_cpu_s += time.process_time() - started_cpu

    def _step_world(self, action: np.ndarray) -> None:
        started, started_cpu = time.perf_counter(), time.process_time()
        self._current = self.world.step(action)
        self._world_s += time.perf_counter() - started
        self._world_cpu_s += time.process_time() - started_cpu

    def _advance(self, action: np.ndarray) -> None:
        self._step_world(action)
        self._publish_current()

    # --- callbacks -------------------------------------------------------------------------
    def _checked(self, msg: ActionCommand) -> np.ndarray | None:
        """The action clipped to the bounds, or None (counted, logged once per kind) if refused."""
        try:
            return self.world.check_action(msg.data)
        except ActionError as error:
            self.refused[error.kind] += 1
            if self.refused[error.kind] == 1:
                self.get_logger().error(f"refused an action ({error}); further {error.kind} errors are "
                                        "counted, not logged")
            return None

    def _on_action(self, msg: ActionCommand) -> None:
        if self.mode == "realtime":
            action = self._checked(msg)
            if action is not None:
                self._held_action = action
            return
        step = self._current
        answered = (msg.episode_index, msg.step_index)
        if step is not None and answered == (step.episode_index, step.step_index):
            action = self._checked(msg)
            if action is not None:
                self._advance(action)
            return
        for sent, stamp in self._recent:  # an action repeated: the step that answered it again
            if (sent.episode_index, sent.step_index - 1) == answered:
                self._publish(sent, stamp)
                self.republished["repeated action"] += 1
                return
        # Otherwise it answers an older step (or one of an earlier episode): stale, ignored.

    def _republish_waiting(self, cause: str) -> None:
        """The step that waits for its action, again under its own stamp (lockstep only)."""
        if self.mode != "lockstep" or not self._recent:
            return
        step, stamp = self._recent[-1]
        self._publish(step, stamp)
        self._sent_at = time.monotonic()
        self.republished[cause] += 1

    def _on_matched(self, info: QoSPublisherMatchedInfo) -> None:
        """A new subscriber of the images or step_info: it missed the waiting step."""
        if info.current_count_change > 0 and self.mode == "lockstep" and self._republish_timer is None:
            self._republish_timer = self.create_timer(_MATCH_SETTLE_S, self._republish_for_subscriber)

    def _republish_for_subscriber(self) -> None:
        self.destroy_timer(self._republish_timer)
        self._republish_timer = None
        self._republish_waiting("new subscriber")

    def _republish_if_waiting(self) -> None:
        if time.monotonic() - self._sent_at >= self._republish_period:
            self._republish_waiting("waiting")

    def _realtime_step(self) -> None:
        self._advance(self._held_action)

    def _free_run_batch(self) -> None:
        """Realtime at rate 0: steps back to back for ~10 ms, then lets the executor handle
        actions and resets (one executor round per step would cost ~10% of a step)."""
        until = time.perf_counter() + _FREE_RUN_BATCH_S
        while self.context.ok():
            self._advance(self._held_action)
            if time.perf_counter() >= until:
                self._free_run.trigger()
                break

    def _on_reset(self, request: ResetEpisode.Request, response: ResetEpisode.Response) -> ResetEpisode.Response:
        world = self.world
        response.task, response.action_repeat = world.task, world.action_repeat
        response.action_low, response.action_high = world.action_low.tolist(), world.action_high.tolist()
        response.control_timestep = world.control_timestep
        response.actuator_names = world.actuator_names
        size = world.image_size
        try:
            self._current = world.reset(seed=None if request.seed < 0 else int(request.seed),
                                        domains=list(request.domains) or None, split=request.split or None,
                                        image_size=int(request.image_size) or None)
        except ValueError as error:
            response.success, response.message = False, str(error)
            response.episode_index = max(world.episode_index, 0)
            response.observer_names = world.observer_names
            return response
        if world.image_size != size:
            self._make_messages()
            self.get_logger().info(f"rendering {world.image_size[1]} x {world.image_size[0]} px from episode "
                                   f"{self._current.episode_index} on, as the reset asked")
        response.success = True
        response.message = f"episode {self._current.episode_index} started"
        response.episode_index = self._current.episode_index
        response.observer_names = world.observer_names
        self._publish_pending.trigger()  # the first step goes out after this response
        return response

    def _warn_if_waiting(self) -> None:
        waited = time.monotonic() - self._published_at
        step = self._current
        if step is not None and waited >= self._wait_warning_period:
            refused = ", ".join(f"{k}: {v}" for k, v in self.refused.items() if v)
            self.get_logger().warning(
                f"waiting {waited:.0f} s for the action of episode {step.episode_index} step {step.step_index} "
                f"on {self.resolve_topic_name(ACTION_TOPIC)}" + (f" (refused so far: {refused})" if refused else ""),
                throttle_duration_sec=self._wait_warning_period)

    def stats(self) -> str:
        """One line: steps published, ms per step in the world and in publishing, refusals."""
        n = max(self.steps_published, 1)
        wall = (self._published_at - self._first_published) / max(n - 1, 1) if self._first_published else 0.0
        process = (self._cpu_at_last - self._cpu_at_first) / max(n - 1, 1)
        return (f"stats: {self.steps_published} steps published; world {1e3 * self._world_s / n:.3f} ms/step, "
                f"publishing {1e3 * self._publish_s / n:.3f} ms/step, wall {1e3 * wall:.3f} ms/step; CPU time: "
                f"process {1e3 * process:.3f} ms/step, "
                f"world {1e3 * self._world_cpu_s / n:.3f} ms/step, publishing {1e3 * self._publish_cpu_s / n:.3f} "
                f"ms/step; {sum(self.republished.values())} steps re-published ("
                + ", ".join(f"{n} for a {cause}" if cause != "waiting" else f"{n} while waiting"
                            for cause, n in self.republished.items())
                + "); refused actions "
                f"{self.refused['length']} wrong length, {self.refused['nonfinite']} NaN/inf")

    def destroy_node(self) -> None:
        self.get_logger().info(self.stats())
        self.world.close()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    rclpy.init(args=args)
    try:
        node = SimNode()
    except (ValueError, RuntimeError, ParameterException) as error:
        print(f"vibr_sim sim: {error}", file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        if rclpy.ok():
            raise
        # A signal shut ROS down while a step was publishing: a normal end.
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
