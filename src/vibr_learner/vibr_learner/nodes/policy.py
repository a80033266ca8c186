"""The policy node (executable ``policy``): serves an exported policy from camera images.

Thin by design: it maps parameters, topics and timers onto ``vibr_learner.serving`` (frame
preparation, joining, frame stack, guarded action) and ``vibr_learner.latency``; see
docs/deployment.md for running it beside real cameras.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
import torch
import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.exceptions import ParameterException, ParameterUninitializedException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import CompressedImage, Image
from std_msgs.msg import Float64MultiArray, Header
from vibr_msgs.msg import ActionCommand, StepInfo

from vibr_learner.export import load_policy
from vibr_learner.latency import LatencyStats
from vibr_learner.serving import Decision, Observation, ObservationJoiner, PolicyServer, StepMark, Watchdog
from vibr_sim.node_defaults import load_node_defaults

# Every parameter's description; the defaults live in config/policy.yaml.
PARAMETERS: dict[str, str] = {
    "policy": "path of the exported policy file (vibr_learner.export); required",
    "image_topics": "camera image topics (base names, as image_transport's), one per view; one normally, "
                    "several are joined by header.stamp and ensembled as the learner acts",
    "image_transport": "raw: sensor_msgs/Image on each topic; compressed: sensor_msgs/CompressedImage (JPEG or "
                       "PNG) on <topic>/compressed",
    "control_period_s": "seconds between two actions on camera frames; 0 takes the period the policy was trained "
                        "at (its metadata), and acts on every frame for a policy that does not record one",
    "step_info_topic": "vibr_msgs/StepInfo topic of a simulator; while it has a publisher, each image waits "
                       "for the step info of its stamp (episode start, step index); empty to ignore",
    "action_topic": "vibr_msgs/ActionCommand output (header.stamp copied from the image)",
    "command_topic": "std_msgs/Float64MultiArray output, as ros2_control forward command controllers take "
                     "(<controller>/commands); empty to disable",
    "image_timeout_s": "watchdog: when no usable image arrived for this long (s), the safe action is published",
    "watchdog_period_s": "period (s) of the watchdog check; while the camera is silent the safe action is "
                         "republished at this period",
    "gap_timeout_s": "the frame stack restarts when more than this (s) passed between two observations",
    "diagnostics_period_s": "period (s) of the diagnostic_msgs/DiagnosticArray on /diagnostics",
    "latency_window": "number of most recent observations the latency percentiles cover",
    "num_threads": "torch intra-op threads for inference",
}
SAFE_ACTION_DESCRIPTION = ("action (task units, one value per actuator, within the bounds) published by the "
                           "watchdog and instead of a non-finite policy output; default zeros")


TRANSPORTS = ("raw", "compressed")
POSITIVE = ("image_timeout_s", "watchdog_period_s", "gap_timeout_s", "diagnostics_period_s", "latency_window",
            "num_threads")


def yaml_defaults() -> dict[str, Any]:
    """The defaults of config/policy.yaml."""
    return load_node_defaults("vibr_learner", "policy.yaml", Path(__file__).resolve().parents[2] / "config",
                              PARAMETERS)


def stamp_ns(header: Header) -> int:
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


class PolicyNode(Node):
    """Subscribes to the image topics (and a simulator's step info), publishes guarded actions,
    a watchdog's safe action and latency diagnostics."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("policy", **kwargs)
        defaults = yaml_defaults()
        for name, description in PARAMETERS.items():
            self.declare_parameter(name, defaults[name], ParameterDescriptor(description=description))
        self.declare_parameter("safe_action", Parameter.Type.DOUBLE_ARRAY,
                               ParameterDescriptor(description=SAFE_ACTION_DESCRIPTION))
        value = lambda name: self.get_parameter(name).value  # noqa: E731

        policy_path = value("policy")
        if not policy_path:
            raise ValueError("parameter 'policy' (the exported policy file) is required: "
                             "--ros-args -p policy:=<file>")
        for name in POSITIVE:
            if not value(name) > 0:
                raise ValueError(f"parameter {name!r} must be positive, got {value(name)!r}")
        torch.set_num_threads(int(value("num_threads")))

        self.image_topics: list[str] = list(value("image_topics"))
        if not self.image_topics:
            raise ValueError("parameter 'image_topics' must name at least one topic")
        transport = value("image_transport")
        if transport not in TRANSPORTS:
            raise ValueError(f"parameter 'image_transport' must be one of {', '.join(TRANSPORTS)}, got {transport!r}")
        self.image_timeout_s = float(value("image_timeout_s"))
        policy = load_policy(policy_path)
        self.server = PolicyServer(policy, gap_timeout_s=float(value("gap_timeout_s")),
                                   safe_action=self._safe_action_parameter(),
                                   control_period_s=self._control_period(policy.control_period_s,
                                                                         float(value("control_period_s"))))
        self.joiner = ObservationJoiner(len(self.image_topics))
        self.latency = LatencyStats(int(value("latency_window")))
        self.counts = {"images": 0, "images_rejected": 0, "actions": 0, "safe_actions_watchdog": 0,
                       "answers_repeated": 0}
        self._rejected: set[tuple[str, str]] = set()
        self.watchdog = Watchdog(self.image_timeout_s, time.monotonic())
        self._camera_slower = False
        self._last_decision: Decision | None = None
        self._answer_header = Header()
        self._beside_simulator = False  # an observation carried a simulator's step mark
        self._failures_reported = 0

        self.action_pub = self.create_publisher(ActionCommand, value("action_topic"), 10)
        command_topic = value("command_topic")
        self.command_pub = self.create_publisher(Float64MultiArray, command_topic, 10) if command_topic else None
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        for view, topic in enumerate(self.image_topics):
            msg_type = CompressedImage if transport == "compressed" else Image
            if transport == "compressed":
                topic = f"{topic.rstrip('/')}/compressed"  # image_transport's name for it
            self.create_subscription(msg_type, topic, lambda msg, v=view, t=topic: self._on_image(v, t, msg),
                                     qos_profile_sensor_data)
            self.image_topics[view] = topic
        step_info_topic = value("step_info_topic")
        self.step_info_sub = (self.create_subscription(StepInfo, step_info_topic, self._on_step_info, 10)
                              if step_info_topic else None)
        self.create_timer(float(value("watchdog_period_s")), self._watchdog)
        self.create_timer(float(value("diagnostics_period_s")), self._publish_diagnostics)
        meta = self.server.policy.metadata
        pacer = self.server.pacer
        pace = f"acting every {pacer.period_s * 1e3:g} ms on the newest frame" if pacer else "acting on every frame"
        self.get_logger().info(
            f"serving {policy_path} (task {meta.get('task')}, image {self.server.policy.image_size}, "
            f"frame stack {self.server.policy.frame_stack}) from {', '.join(self.image_topics)} ({transport}); "
            f"{pace} (every step beside a simulator)")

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

    def _safe_action_parameter(self) -> list[float] | None:
        """The ``safe_action`` parameter, None when it was not given (zeros then)."""
        try:
            return list(self.get_parameter("safe_action").value)
        except ParameterUninitializedException:
            return None

    # --- inputs -------------------------------------------------------------------------------

    def _on_image(self, view: int, topic: str, msg: Image | CompressedImage) -> None:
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
        observation = self.joiner.add_frame(view, stamp_ns(msg.header), frame, need_step)
        if observation is not None:
            self._act(observation, msg.header, received)

    def _on_step_info(self, msg: StepInfo) -> None:
        received = time.perf_counter()
        mark = StepMark(int(msg.episode_index), int(msg.step_index), bool(msg.first))
        observation = self.joiner.add_step(stamp_ns(msg.header), mark)
        if observation is not None:
            self._act(observation, msg.header, received)
            return
        # A step published again under its stamp: the simulator did not get the answer (its
        # subscription matched after it was sent), so the same answer goes again.
        again = self.server.answer_again(stamp_ns(msg.header), time.monotonic())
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
        if self.command_pub is not None:
            self.command_pub.publish(Float64MultiArray(data=data))

    def _watchdog(self) -> None:
        was_silent = self.watchdog.silent
        silent_s = self.watchdog.check(time.monotonic())
        if silent_s is None:
            return
        # Beside a simulator an ActionCommand answers a step: the safe action would advance a
        # lockstep simulator on a step the policy never saw, so it goes to the command topic only.
        beside_simulator = self._beside_simulator or (
            self.step_info_sub is not None and self.step_info_sub.get_publisher_count() > 0)
        if not was_silent:
            self.get_logger().warn(f"no usable image for {silent_s:.2f} s (timeout {self.image_timeout_s} s); "
                                   f"publishing the safe action {self.server.safe_action.tolist()}"
                                   + (" on the command topic only (beside a simulator an ActionCommand would "
                                      "answer a step the policy did not see)" if beside_simulator else ""))
        else:
            self.get_logger().warn(f"still no image for {silent_s:.1f} s; publishing the safe action",
                                   throttle_duration_sec=5.0)
        self._publish(self.server.safe_action, Header(stamp=self.get_clock().now().to_msg()),
                      None if beside_simulator else self._last_decision)
        self.counts["safe_actions_watchdog"] += 1

    def _pace_values(self) -> dict[str, str]:
        pacer = self.server.pacer
        if pacer is None:
            return {"control_period_ms": "every frame"}
        interval = pacer.frame_interval_s
        return {"control_period_ms": f"{pacer.period_s * 1e3:g}", "frames_unused": str(pacer.skipped),
                "camera_interval_ms": f"{interval * 1e3:.1f}" if interval is not None else "unknown"}

    def _publish_diagnostics(self) -> None:
        summary = self.latency.summary()
        if self.watchdog.silent:
            level, message = DiagnosticStatus.WARN, "no image within the timeout: publishing the safe action"
        elif self.server.failures > self._failures_reported:
            level = DiagnosticStatus.ERROR
            message = "the policy produced non-finite actions or failed (safe action sent)"
        else:
            level, message = DiagnosticStatus.OK, "serving"
        values = {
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
                                  message=message, hardware_id=str(self.get_parameter("policy").value),
                                  values=[KeyValue(key=k, value=v) for k, v in values.items()])
        self.diagnostics_pub.publish(DiagnosticArray(header=Header(stamp=self.get_clock().now().to_msg()),
                                                     status=[status]))


def main(args: list[str] | None = None) -> int:
    rclpy.init(args=args)
    try:
        node = PolicyNode()
    except (ValueError, OSError, RuntimeError, ParameterException) as err:
        print(f"policy: {err}", file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
