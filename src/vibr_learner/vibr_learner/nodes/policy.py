"""The policy node (executable ``policy``): serves an exported policy from camera images.

A managed (lifecycle) node, as nodes that command actuators are: ``configure`` loads and checks
the policy and the parameters, ``activate`` acts, ``deactivate`` sends the safe action once and
stops the commands, ``cleanup`` releases the policy, ``shutdown`` (also on SIGINT or SIGTERM)
ends with the safe action when it was active; ``autostart`` configures and activates at start.
Thin by design: it maps the transitions, parameters, topics and timers onto ``vibr_learner.serving``:
``parameters`` (the parameters, the control period), ``server`` (frame preparation, joining, frame
stack, guarded action, command order, watchdog), ``latency`` and ``reports`` (what it logs and its
diagnostics); see docs/deployment.md for running it beside real cameras.
"""

from __future__ import annotations

import signal
import sys
import threading
import time
from typing import Any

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

from vibr_interface import compressed_topic, stamp_ns
from vibr_interface.ros import IMAGE_PROFILE, STATE_PROFILE, to_stamp
from vibr_learner.cpu_threads import realtime_threads
from vibr_learner.serving import reports
from vibr_learner.serving.camera_sets import ApproximateTimeJoiner
from vibr_learner.serving.latency import LatencyStats
from vibr_learner.serving.parameters import PolicyParameters, control_period
from vibr_learner.serving.server import (CommandOrder, Decision, Observation, ObservationJoiner, PolicyServer, StepMark,
                                         Watchdog)
from vibr_learner.training.export import load_policy
import vibr_params

LEVELS = {reports.OK: DiagnosticStatus.OK, reports.WARN: DiagnosticStatus.WARN, reports.ERROR: DiagnosticStatus.ERROR}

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
        transports = p.transports()
        self.image_timeout_s = p.image_timeout_s
        policy = load_policy(p.policy)
        self.order = CommandOrder(policy.actuator_names, p.command_joints)
        period, warning = control_period(policy.control_period_s, p.control_period_s)
        if warning is not None:
            self.get_logger().warn(warning)
        self.server = PolicyServer(policy, gap_timeout_s=p.gap_timeout_s, safe_action=p.safe_action or None,
                                   control_period_s=period)
        self.joiner = ObservationJoiner(len(self.image_topics))
        # Several cameras: beside a simulator (a StepInfo publisher) its views share a stamp and
        # the exact join serves; free-running cameras are joined within a skew (camera_sets).
        self.cameras = (ApproximateTimeJoiner(len(self.image_topics), p.skew_s(period), p.image_timeout_s,
                                              p.min_cameras, now_s=time.monotonic())
                        if len(self.image_topics) > 1 else None)
        self.latency = LatencyStats(p.latency_window)
        self.counts = {"images": 0, "images_rejected": 0, "images_while_inactive": 0, "actions": 0,
                       "safe_actions_watchdog": 0, "answers_repeated": 0}
        self._rejected: set[tuple[str, str]] = set()
        self.watchdog = Watchdog(self.image_timeout_s, time.monotonic())
        self._pace = reports.PaceReport()
        self._last_decision: Decision | None = None
        self._answer_header = Header()
        self._beside_simulator = False  # an observation carried a simulator's step mark
        self._failures_reported = 0

        self.action_pub = self._output(ActionCommand, p.action_topic, STATE_PROFILE)
        command_topic = p.command_topic
        self.command_pub = self._output(Float64MultiArray, command_topic, 10) if command_topic else None
        for view, (topic, transport) in enumerate(zip(self.image_topics, transports)):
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
        moved, refused = realtime_threads(p.realtime_priority)  # after the warm-up made torch's threads
        if refused:
            self.get_logger().warn(f"realtime_priority {p.realtime_priority}: {refused}; running at normal priority")
        elif moved:
            self.get_logger().info(f"{moved} threads at real-time priority {p.realtime_priority} (SCHED_FIFO)")
        for level, line in reports.serving_lines(p.policy, self.server, self.order, self.image_topics,
                                                 ", ".join(dict.fromkeys(transports)), self.cameras):
            self._log(level, line)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        result = super().on_activate(state)  # the publishers first: the safe action may go out at once
        self.server.restart()
        self.watchdog = Watchdog(self.image_timeout_s, time.monotonic())  # silence counts from now
        if self.cameras is not None:
            self.cameras.start(time.monotonic())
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
        need_step = self.step_info_sub is not None and self.step_info_sub.get_publisher_count() > 0
        if self.cameras is None or need_step:
            observation = self.joiner.add_frame(view, stamp_ns(msg.header.stamp), frame, need_step)
            if observation is not None:
                self._act(observation, msg.header, received)
            return
        now = time.monotonic()
        self.cameras.add_frame(view, stamp_ns(msg.header.stamp), frame, now)
        self._log_camera_changes(now)
        found = self.cameras.newest_set(now)
        if found is not None:  # stamped as its newest frame, the one the action answers
            header = Header(stamp=to_stamp(found.stamp_ns), frame_id=msg.header.frame_id)
            self._act(Observation(found.stamp_ns, found.frames, views=found.views), header, received)

    def _log_camera_changes(self, now: float) -> None:
        """Each camera's change of state, once (not every frame)."""
        for level, line in reports.camera_changes(self.cameras.changes(now), self.cameras, self.image_topics):
            self._log(level, line)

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
        """Acts on a complete observation (a usable image for the watchdog), if it is one to act on."""
        if self.watchdog.image(time.monotonic()):
            self.get_logger().info("images arrive again; serving the policy")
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
        said = self._pace.check(self.server.pacer)
        if said is not None:
            self._log(*said)

    def _log(self, level: str, line: str) -> None:
        # One call per severity: rclpy refuses a call site whose severity changes between calls.
        if level == reports.WARN:
            self.get_logger().warn(line)
        else:
            self.get_logger().info(line)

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
        if self.cameras is not None:
            self._log_camera_changes(time.monotonic())  # also when no camera sends anything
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

    def _publish_diagnostics(self) -> None:
        state = self.lifecycle_state
        level, message = reports.diagnostic_status(state, self._active, self.watchdog.silent,
                                                   self.server.failures > self._failures_reported)
        values = reports.diagnostic_values(state, self.latency.summary(), self.counts, self.server, self.joiner,
                                           [self.resolve_topic_name(t) for t in self.image_topics],
                                           self.cameras.reports(time.monotonic()) if self.cameras else None)
        self._failures_reported = self.server.failures
        status = DiagnosticStatus(level=LEVELS[level], name=f"{self.get_fully_qualified_name()}: policy",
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
