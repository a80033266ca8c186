"""The policy node's parameters (``PolicyParameters``, from which config/policy.yaml is written)
and what they mean for serving, without ROS: the control period to act at."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from vibr_interface import ACTION_TOPIC, STEP_INFO_TOPIC, camera_topic
from vibr_params import param

TRANSPORTS = ("raw", "compressed")
DEFAULT_SKEW_S = 0.02  # the set's slop for a policy acting on every frame (no control period)


@dataclass
class PolicyParameters:
    """The node's parameters: defaults and descriptions; config/policy.yaml is written from them."""

    YAML_HEADER: ClassVar[str] = (
        "Defaults of the policy node (vibr_learner policy), written from\n"
        "vibr_learner.serving.parameters.PolicyParameters by python -m vibr_params\n"
        "vibr_learner.serving.parameters:PolicyParameters\n"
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
                                    "image_transport's), one per view; one normally, several are joined into "
                                    "sets (max_skew_s; by equal header.stamp beside a simulator) and ensembled "
                                    "as the learner acts")
    image_transport: str = param("raw", "raw: sensor_msgs/Image on each topic; compressed: "
                                 "sensor_msgs/CompressedImage (JPEG or PNG) on <topic>/compressed")
    image_transports: list[str] = param([], "one transport per image topic (raw or compressed), for a rig "
                                        "that mixes them; empty: image_transport for every topic")
    max_skew_s: float = param(0.0, "several free-running cameras: a set is one frame per camera, all stamped "
                              "within this many seconds of each other (message_filters' ApproximateTime slop); "
                              "0: half the control period (0.02 s when acting on every frame)")
    min_cameras: int = param(1, "several cameras: the fewest that still make a set; a camera that fails (no "
                             "frame, or stamps not advancing, for image_timeout_s) leaves the set and the others "
                             "go on; with fewer live cameras the watchdog's safe action goes out")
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
    realtime_priority: int = param(50, "SCHED_FIFO priority (1-99) of the node's threads, taken at configure "
                                   "where the system permits it (root, CAP_SYS_NICE or an rtprio limit), as "
                                   "ros2_control's controller_manager does, so a busy machine does not delay its "
                                   "actions; otherwise it says so once and runs at normal priority; 0: normal "
                                   "priority")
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
        for transport in [self.image_transport, *self.image_transports]:
            if transport not in TRANSPORTS:
                raise ValueError(f"parameter 'image_transport(s)' must be one of {', '.join(TRANSPORTS)}, "
                                 f"got {transport!r}")
        if self.image_transports and len(self.image_transports) != len(self.image_topics):
            raise ValueError(f"parameter 'image_transports' has {len(self.image_transports)} entries for "
                             f"{len(self.image_topics)} image topics; give one per topic, or none")
        if not 0 <= self.realtime_priority <= 99:
            raise ValueError(f"parameter 'realtime_priority' must be 0 (off) or 1-99, got {self.realtime_priority}")
        if self.max_skew_s < 0:
            raise ValueError(f"parameter 'max_skew_s' must be 0 (half the control period) or positive, "
                             f"got {self.max_skew_s!r}")
        if not 1 <= self.min_cameras <= len(self.image_topics):
            raise ValueError(f"parameter 'min_cameras' must be between 1 and the {len(self.image_topics)} image "
                             f"topic(s), got {self.min_cameras}")

    def transports(self) -> list[str]:
        """The transport of each image topic."""
        return list(self.image_transports) or [self.image_transport] * len(self.image_topics)

    def skew_s(self, period_s: float | None) -> float:
        """The set's slop: the parameter, else half the control period (0.02 s without one)."""
        return self.max_skew_s or (0.5 * period_s if period_s else DEFAULT_SKEW_S)


def control_period(trained: float | None, requested: float) -> tuple[float | None, str | None]:
    """The period to act at: the trained one, or the parameter ``control_period_s`` (with a
    warning when they differ); None acts on every frame (a policy that does not record its
    period). Returns it and the warning to log (None: nothing to say); ValueError for a
    negative parameter."""
    if requested < 0:
        raise ValueError(f"parameter 'control_period_s' must be 0 (the trained period) or positive, "
                         f"got {requested!r}")
    if requested == 0:
        if trained is None:
            return None, ("the policy file records no control period (it was exported before policies did): acting "
                          "on every camera frame; set control_period_s to the period it was trained at (action "
                          "repeat x the task's control timestep, e.g. 0.08 for cartpole_swingup) so that its frame "
                          "stack holds frames as far apart as in training")
        return trained, None
    if trained is not None and abs(requested - trained) > 1e-3 * trained:
        return requested, (f"control_period_s {requested:g} s differs from the {trained:g} s the policy was trained "
                           f"at: its frame stack will hold frames {requested / trained:.2f}x as far apart as in "
                           f"training")
    return requested, None
