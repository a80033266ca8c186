"""The policy node (executable ``policy``): serves an exported policy from camera images.

A managed (lifecycle) node, as nodes that command actuators are: ``configure`` loads and checks
the policy and the parameters, ``activate`` acts, ``deactivate`` sends the safe action once and
stops the commands, ``cleanup`` releases the policy, ``shutdown`` (also on SIGINT or SIGTERM)
ends with the safe action when it was active; ``autostart`` configures and activates at start.
Thin by design: it maps the transitions, parameters, topics and timers onto
``vibr_learner.serving.server`` (frame preparation, joining, frame stack, guarded action, command
order) and ``vibr_learner.serving.latency``; see docs/deployment.md for running it beside real cameras.
"""

from __future__ import annotations

import signal
import sys
import threading
import time
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import rclpy
import torch
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.duration import Duration
from rclpy.event_handler import PublisherEventCallbacks, QoSPublisherMatchedInfo
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.lifecycle import LifecycleNode, LifecyclePublisher, LifecycleState, TransitionCallbackReturn
from rclpy.signals import SignalHandlerOptions
from rclpy.timer import Timer
from sensor_msgs.msg import CompressedImage, Image
from std_msgs.msg import Float64MultiArray, Header
from vibr_msgs.msg import ActionCommand, StepInfo

from vibr_interface import ACTION_TOPIC, STEP_INFO_TOPIC, camera_topic, compressed_topic, stamp_ns
from vibr_interface.ros import IMAGE_PROFILE, STATE_PROFILE
from vibr_learner.training.export import load_policy
from vibr_learner.serving.latency import LatencyStats
from vibr_learner.serving.server import (CommandOrder, Decision, Observation, ObservationJoiner, PolicyServer, StepMark,
                                         Watchdog)
import vibr_params
from vibr_params import param

TRANSPORTS = ("raw", "compressed")


@dataclass
class PolicyParameters:
    """The node's parameters: defaults and descriptions; config/policy.yaml is written from them."""

    YAML_HEADER: ClassVar[str] = (
        "Defaults of the policy node (vibr_learner policy), written from vibr_learner.nodes.policy.PolicyParameters\n"
        "by python -m vibr_params vibr_learner.nodes.policy:PolicyParameters\n"
        "src/vibr_learner/config/policy.yaml (tests/test_parameters.py checks it); see docs/deployment.md.\n"
        "Override any of them with --ros-args -p name:=value or --params-file. Topic names are relative,\n"
        "so a namespace (-r __ns:=/sim0) or remapping (-r camera_0/image_raw:=/camera/color/image_raw)\n"
        "applies to them.")
    POSITIVE: ClassVar[tuple[str, ...]] = ("image_timeout_s", "watchdog_period_s", "gap_timeout_s",
                                           "diagnostics_period_s", "latency_window", "num_threads")

    policy: str = param("", "path of the exported policy file (vibr_learner.training.export); required; read at each "
                        "configure, so a new one takes effect after cleanup and configure")
    autostart: bool = param(True, "configure and activate at start, as a plain node; false: start unconfigured "
                            "and wait for the lifecycle transitions (configure, activate) from an operator or a "
                            "launch file")
    image_topics: list[str] = param([camera_topic(0)], "camera image topics (base names, as "
                                    "image_transport's), one per view; one normally, several are joined by "
                                    "header.stamp and ensembled as the learner acts")
    image_transport: str = param("raw", "raw: sensor_msgs/Image on each topic; compressed: "
                                 "sensor_msgs/CompressedImage (JPEG or PNG) on <topic>/compressed")
    control_period_s: float = param(0.0, "seconds between two actions on camera frames; 0 takes the period the "
                                    "policy was trained at (its metadata), and acts on every frame for a policy "
                                    "that does not record one")
    step_info_topic: str = param(STEP_INFO_TOPIC, "vibr_msgs/StepInfo topic of a simulator; while it has a publisher, "
                                 "each image waits for the step info of its stamp (episode start, step index); "
                                 "empty to ignore")
    action_topic: str = param(ACTION_TOPIC, "vibr_msgs/ActionCommand output (header.stamp copied from the image)")
    command_topic: str = param("forward_command_controller/commands", "std_msgs/Float64MultiArray output, as "
                               "ros2_control forward command controllers take (<controller>/commands); empty to "
                               "disable")
    image_timeout_s: float = param(0.5, "watchdog: when no usable image arrived for this long (s), the safe "
                                   "action is published")
    watchdog_period_s: float = param(0.1, "period (s) of the watchdog check; while the camera is silent the safe "
                                     "action is republished at this period")
    gap_timeout_s: float = param(0.5, "the frame stack restarts when more than this (s) passed between two "
                                 "observations")
    safe_action: list[float] = param([], "action (task units, one value per actuator, within the bounds) "
                                     "published by the watchdog and instead of a non-finite policy output; "
                                     "empty: zeros")
    diagnostics_period_s: float = param(1.0, "period (s) of the diagnostic_msgs/DiagnosticArray on /diagnostics")
    latency_window: int = param(1000, "number of most recent observations the latency percentiles cover")
    num_threads: int = param(1, "torch intra-op threads for inference")
    command_joints: list[str] = param([], "the joints of the controller on command_topic, in its order (a "
                                      "ros2_control forward command controller's joints): the command is reordered "
                                      "to them from the policy's actuator order (its metadata), and configure fails "
                                      "when they do not name the same actuators; empty: the policy's order")

    def validate(self) -> None:
        """ValueError naming the first bad parameter."""
        if not self.policy:
            raise ValueError("parameter 'policy' (the exported policy file) is required: "
                             "--ros-args -p policy:=<file>")
        for name in self.POSITIVE:
            if not getattr(self, name) > 0:
                raise ValueError(f"parameter {name!r} must be positive, got {getattr(self, name)!r}")
        if not self.image_topics:
            raise ValueError("parameter 'image_topics' must name at least one topic")
        if self.image_transport not in TRANSPORTS:
            raise ValueError(f"parameter 'image_transport' must be one of {', '.join(TRANSPORTS)}, "
                             f"got {self.image_transport!r}")


class PolicyNode(LifecycleNode):
    """Subscribes to the image topics (and a simulator's step info), publishes guarded actions,
    a watchdog's safe action and latency diagnostics, as a managed node: actions go out only
    while it is active (the standard ``lifecycle_msgs`` services and ``transition_event`` under
    its name move it; ``autostart`` does at start)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("policy", **kwargs)
        # Declared once (a value of the wrong type ends the node here); read again at each configure.
        self.autostart = vibr_params.declare(self, PolicyParameters()).autostart
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.server: PolicyServer | None = None  # the loaded policy, from configure to cleanup
        self._active = False
        self._entities: list[Any] = []  # what configure made and cleanup destroys
        self._watchdog_timer: Any = None

    @property
    def lifecycle_state(self) -> str:
        """The label of the current state (rclpy's LifecycleNode has no public getter for it)."""
        return self._state_machine.current_state[1]

    # --- transitions --------------------------------------------------------------------------

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            self._configure(vibr_params.held(self, PolicyParameters()))
        except (ValueError, OSError, RuntimeError) as err:
            self._release()
            self.get_logger().error(f"configure failed: {err}")
            return TransitionCallbackReturn.FAILURE
        return TransitionCallbackReturn.SUCCESS

    def _configure(self, p: PolicyParameters) -> None:
        """Loads and checks the policy and the parameters, and makes the subscriptions (so that the
        cameras are matched by the time it is activated) and the publishers (silent until then)."""
        p.validate()
        torch.set_num_threads(p.num_threads)
        self.params = p
        self.image_topics: list[str] = list(p.image_topics)
        transport = p.image_transport
        self.image_timeout_s = p.image_timeout_s
        policy = load_policy(p.policy)
        self.order = CommandOrder(policy.actuator_names, p.command_joints)
        self.server = PolicyServer(policy, gap_timeout_s=p.gap_timeout_s, safe_action=p.safe_action or None,
                                   control_period_s=self._control_period(policy.control_period_s,
                                                                         p.control_period_s))
        self.joiner = ObservationJoiner(len(self.image_topics))
        self.latency = LatencyStats(p.latency_window)
        self.counts = {"images": 0, "images_rejected": 0, "images_while_inactive": 0, "actions": 0,
                       "safe_actions_watchdog": 0, "answers_repeated": 0}
        self._rejected: set[tuple[str, str]] = set()
        self.watchdog = Watchdog(self.image_timeout_s, time.monotonic())
        self._camera_slower = False
        self._last_decision: Decision | None = None
        self._answer_header = Header()
        self._beside_simulator = False  # an observation carried a simulator's step mark
        self._failures_reported = 0

        self.action_pub = self._output(ActionCommand, p.action_topic, STATE_PROFILE)
        command_topic = p.command_topic
        self.command_pub = self._output(Float64MultiArray, command_topic, 10) if command_topic else None
        for view, topic in enumerate(self.image_topics):
            msg_type = CompressedImage if transport == "compressed" else Image
            if transport == "compressed":
                topic = compressed_topic(topic)  # image_transport's name for it
            self._entities.append(self.create_subscription(
                msg_type, topic, lambda msg, v=view, t=topic: self._on_image(v, t, msg), IMAGE_PROFILE))
            self.image_topics[view] = topic
        step_info_topic = p.step_info_topic
        self.step_info_sub = (self.create_subscription(StepInfo, step_info_topic, self._on_step_info,
                                                        STATE_PROFILE)
                              if step_info_topic else None)
        self._entities += [self.step_info_sub, self.create_timer(p.diagnostics_period_s, self._publish_diagnostics)]
        meta = policy.metadata
        pacer = self.server.pacer
        pace = f"acting every {pacer.period_s * 1e3:g} ms on the newest frame" if pacer else "acting on every frame"
        self.get_logger().info(
            f"serving {p.policy} (task {meta.get('task')}, image {policy.image_size}, "
            f"frame stack {policy.frame_stack}) from {', '.join(self.image_topics)} ({transport}); "
            f"{pace} (every step beside a simulator)")
        if policy.actuator_names is None:
            self.get_logger().info("the policy file names no actuators (exported before policies recorded them): "
                                   "list the controller's joints in the policy's action order")
        elif self.order.index is not None:
            self.get_logger().info(f"actuators in the policy's action order: {', '.join(policy.actuator_names)}; "
                                   f"the command is reordered to the controller's joints "
                                   f"{', '.join(self.order.joints)}")
        else:
            self.get_logger().info(f"actuators in the policy's action order (the command's): "
                                   f"{', '.join(policy.actuator_names)}")

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        result = super().on_activate(state)  # the publishers first: the safe action may go out at once
        self.server.restart()
        self.watchdog = Watchdog(self.image_timeout_s, time.monotonic())  # silence counts from now
        self._last_decision = None
        self._watchdog_timer = self.create_timer(self.params.watchdog_period_s, self._watchdog)
        self._active = True
        self.get_logger().info(f"active: commanding on {self._outputs()}")
        return result

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._stop_acting()
        self._send_safe_action()
        self.get_logger().info(f"inactive: sent the safe action {self.server.safe_action.tolist()} once; "
                               f"no commands until activated")
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        policy = self.params.policy
        self._release()
        self.get_logger().info(f"unconfigured: released {policy}; the parameters are read again at configure")
        return super().on_cleanup(state)

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        if state.label == "active":  # the controller keeps the last command: make it the safe action
            self._stop_acting()
            self._send_safe_action()
            for pub in (self.action_pub, self.command_pub):
                if pub is not None:
                    pub.wait_for_all_acked(Duration(seconds=1.0))
        self._release()
        self.get_logger().info(f"finalized (shut down from {state.label})"
                               + (": sent the safe action" if state.label == "active" else ""))
        return super().on_shutdown(state)

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        """A transition raised (rclpy logs nothing of it): nothing of the configuration is kept."""
        self.get_logger().error(f"a transition from {state.label} failed; releasing the policy (unconfigured)")
        self._release()
        return TransitionCallbackReturn.SUCCESS

    def shut_down(self) -> None:
        """The shutdown transition from whatever state the node is in (SIGINT, SIGTERM)."""
        if self.lifecycle_state in ("unconfigured", "inactive", "active"):
            self.trigger_shutdown()

    def _stop_acting(self) -> None:
        self._active = False
        if self._watchdog_timer is not None:
            self.destroy_timer(self._watchdog_timer)
            self._watchdog_timer = None

    def _release(self) -> None:
        """Destroys what configure made and drops the policy."""
        self._stop_acting()
        for entity in self._entities:
            if isinstance(entity, Timer):
                self.destroy_timer(entity)
            elif isinstance(entity, LifecyclePublisher):
                self.destroy_lifecycle_publisher(entity)
            elif entity is not None:
                self.destroy_subscription(entity)
        self._entities = []
        self.server = None

    def _outputs(self) -> str:
        return ", ".join(self.resolve_topic_name(pub.topic) for pub in (self.action_pub, self.command_pub) if pub)

    def _output(self, msg_type: type, topic: str, qos: Any) -> Any:
        """A publisher of actions, silent unless the node is active, that logs each subscriber that
        matches or leaves it: an action published before its controller matched went nowhere, and
        the log says when that ended."""
        name = self.resolve_topic_name(topic)

        def matched(info: QoSPublisherMatchedInfo) -> None:
            if info.current_count_change > 0:
                self.get_logger().info(f"{name}: a subscriber matched ({info.current_count} now)")
            elif info.current_count == 0:
                self.get_logger().warn(f"{name}: no subscriber left; what is published there goes nowhere")

        pub = self.create_lifecycle_publisher(msg_type, topic, qos,
                                              event_callbacks=PublisherEventCallbacks(matched=matched))
        self._entities.append(pub)
        return pub

    def _control_period(self, trained: float | None, requested: float) -> float | None:
        """The period to act at: the trained one, or the parameter (with a warning when they
        differ); None acts on every frame (a policy that does not record its period)."""
        if requested < 0:
            raise ValueError(f"parameter 'control_period_s' must be 0 (the trained period) or positive, "
                             f"got {requested!r}")
        if requested == 0:
            if trained is None:
                self.get_logger().warn(
                    "the policy file records no control period (it was exported before policies did): acting on "
                    "every camera frame; set control_period_s to the period it was trained at (action repeat x "
                    "the task's control timestep, e.g. 0.08 for cartpole_swingup) so that its frame stack holds "
                    "frames as far apart as in training")
            return trained
        if trained is not None and abs(requested - trained) > 1e-3 * trained:
            self.get_logger().warn(
                f"control_period_s {requested:g} s differs from the {trained:g} s the policy was trained at: its "
                f"frame stack will hold frames {requested / trained:.2f}x as far apart as in training")
        return requested

    # --- inputs -------------------------------------------------------------------------------

    def _on_image(self, view: int, topic: str, msg: Image | CompressedImage) -> None:
        if not self._active:
            self.counts["images_while_inactive"] += 1
            return
        received = time.perf_counter()
        compressed = isinstance(msg, CompressedImage)
        kind = msg.format if compressed else msg.encoding
        try:
            if compressed:
                frame = self.server.compressed_frame(msg.format, msg.data)
            else:
                frame = self.server.frame(msg.encoding, msg.height, msg.width, msg.step, msg.data)
        except ValueError as err:
            self.counts["images_rejected"] += 1
            if (topic, kind) not in self._rejected:
                self._rejected.add((topic, kind))
                self.get_logger().error(f"rejecting images on {self.resolve_topic_name(topic)}: {err}")
            return
        self.counts["images"] += 1
        if self.watchdog.image(time.monotonic()):
            self.get_logger().info("images arrive again; serving the policy")
        need_step = self.step_info_sub is not None and self.step_info_sub.get_publisher_count() > 0
        observation = self.joiner.add_frame(view, stamp_ns(msg.header.stamp), frame, need_step)
        if observation is not None:
            self._act(observation, msg.header, received)

    def _on_step_info(self, msg: StepInfo) -> None:
        if not self._active:
            return
        received = time.perf_counter()
        mark = StepMark(int(msg.episode_index), int(msg.step_index), bool(msg.first))
        observation = self.joiner.add_step(stamp_ns(msg.header.stamp), mark)
        if observation is not None:
            self._act(observation, msg.header, received)
            return
        # A step published again under its stamp: the simulator did not get the answer (its
        # subscription matched after it was sent), so the same answer goes again.
        again = self.server.answer_again(stamp_ns(msg.header.stamp), time.monotonic())
        if again is not None:
            self._publish(again.action, self._answer_header, again)
            self.counts["answers_repeated"] += 1

    # --- outputs ------------------------------------------------------------------------------

    def _act(self, observation: Observation, header: Header, received: float) -> None:
        decision = self.server.offer(observation, time.monotonic())
        self._report_pace()
        if decision is None:  # a camera frame between two control periods
            return
        if decision.safe:
            self.get_logger().error(decision.error, throttle_duration_sec=1.0)
        self._answer_header = Header(stamp=header.stamp, frame_id=header.frame_id)
        self._publish(decision.action, header, decision)
        self.latency.add(time.perf_counter() - received)
        self.counts["actions"] += 1
        self._last_decision = decision
        self._beside_simulator = observation.step is not None

    def _report_pace(self) -> None:
        """Says when the camera's frames come further apart than the control period, and when
        they keep up again."""
        pacer = self.server.pacer
        if pacer is None or pacer.camera_slower == self._camera_slower:
            return
        self._camera_slower = pacer.camera_slower
        interval_ms, period_ms = (pacer.frame_interval_s or 0.0) * 1e3, pacer.period_s * 1e3
        if self._camera_slower:
            self.get_logger().warn(
                f"camera frames come every {interval_ms:.0f} ms, slower than the control period {period_ms:g} ms "
                f"the policy was trained at: acting on every frame as it comes (its frame stack then holds frames "
                f"{interval_ms:.0f} ms apart, not {period_ms:g} ms)")
        else:
            self.get_logger().info(f"camera frames come every {interval_ms:.0f} ms again: acting every "
                                   f"{period_ms:g} ms")

    def _publish(self, action: np.ndarray, header: Header, answers: Decision | None) -> None:
        """Publishes ``action`` on both outputs; the ActionCommand carries the indices of the
        observation it ``answers``, and is left out when there is none (the watchdog before the
        first image: a lockstep simulator would take indices made up here for its own step)."""
        data = action.tolist()
        if answers is not None:
            self.action_pub.publish(ActionCommand(
                header=Header(stamp=header.stamp, frame_id=header.frame_id),
                episode_index=answers.episode_index, step_index=answers.step_index, data=data))
        if self.command_pub is not None:  # in the order of the controller's joints
            self.command_pub.publish(Float64MultiArray(
                data=data if self.order.index is None else self.order.command(action).tolist()))

    def _watchdog(self) -> None:
        was_silent = self.watchdog.silent
        silent_s = self.watchdog.check(time.monotonic())
        if silent_s is None:
            return
        beside_simulator = self._send_safe_action()
        if not was_silent:
            self.get_logger().warn(f"no usable image for {silent_s:.2f} s (timeout {self.image_timeout_s} s); "
                                   f"publishing the safe action {self.server.safe_action.tolist()}"
                                   + (" on the command topic only (beside a simulator an ActionCommand would "
                                      "answer a step the policy did not see)" if beside_simulator else ""))
        else:
            self.get_logger().warn(f"still no image for {silent_s:.1f} s; publishing the safe action",
                                   throttle_duration_sec=5.0)
        self.counts["safe_actions_watchdog"] += 1

    def _send_safe_action(self) -> bool:
        """Publishes the safe action; returns whether it went to the command topic only. Beside a
        simulator an ActionCommand answers a step: the safe action would advance a lockstep
        simulator on a step the policy never saw. Beside a camera the ActionCommand carries the
        indices of the last observation answered, and goes out only once there is one."""
        beside_simulator = self._beside_simulator or (
            self.step_info_sub is not None and self.step_info_sub.get_publisher_count() > 0)
        self._publish(self.server.safe_action, Header(stamp=self.get_clock().now().to_msg()),
                      None if beside_simulator else self._last_decision)
        return beside_simulator

    def _pace_values(self) -> dict[str, str]:
        pacer = self.server.pacer
        if pacer is None:
            return {"control_period_ms": "every frame"}
        interval = pacer.frame_interval_s
        return {"control_period_ms": f"{pacer.period_s * 1e3:g}", "frames_unused": str(pacer.skipped),
                "camera_interval_ms": f"{interval * 1e3:.1f}" if interval is not None else "unknown"}

    def _publish_diagnostics(self) -> None:
        summary = self.latency.summary()
        state = self.lifecycle_state
        if not self._active:
            level, message = DiagnosticStatus.OK, f"{state}: the policy is loaded, no commands until activated"
        elif self.watchdog.silent:
            level, message = DiagnosticStatus.WARN, "no image within the timeout: publishing the safe action"
        elif self.server.failures > self._failures_reported:
            level = DiagnosticStatus.ERROR
            message = "the policy produced non-finite actions or failed (safe action sent)"
        else:
            level, message = DiagnosticStatus.OK, "serving"
        values = {
            "lifecycle_state": state,
            "latency_p50_ms": f"{summary.p50_ms:.3f}", "latency_p99_ms": f"{summary.p99_ms:.3f}",
            "latency_max_ms": f"{summary.max_ms:.3f}", "latency_samples": str(summary.count),
            **{name: str(count) for name, count in self.counts.items()},
            "nonfinite_outputs": str(self.server.nonfinite),
            "safe_actions_failed": str(self.server.failures),
            "frame_stack_restarts": str(self.server.restarts),
            "observations_dropped": str(self.joiner.dropped),
            **self._pace_values(),
            "image_topics": ", ".join(self.resolve_topic_name(t) for t in self.image_topics),
        }
        self._failures_reported = self.server.failures
        status = DiagnosticStatus(level=level, name=f"{self.get_fully_qualified_name()}: policy",
                                  message=message, hardware_id=self.params.policy,
                                  values=[KeyValue(key=k, value=v) for k, v in values.items()])
        self.diagnostics_pub.publish(DiagnosticArray(header=Header(stamp=self.get_clock().now().to_msg()),
                                                     status=[status]))


def main(args: list[str] | None = None) -> int:
    # SIGINT and SIGTERM only raise a flag: the node then goes through its shutdown transition,
    # which sends the safe action while the context is still up (rclpy's own handlers would shut
    # the context down first, and the controller would keep the policy's last command).
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    try:
        node = PolicyNode()
    except (ValueError, ParameterException) as err:  # a parameter of the wrong type
        print(f"policy: {err}", file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    code = 0
    try:
        if node.autostart:  # as a plain node: a failed configure ends it, the reason logged
            if node.trigger_configure() != TransitionCallbackReturn.SUCCESS:
                code = 2
                return code
            node.trigger_activate()
        while not stop.is_set() and rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
    except ExternalShutdownException:
        pass
    finally:
        if rclpy.ok():
            node.shut_down()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == "__main__":
    sys.exit(main())
