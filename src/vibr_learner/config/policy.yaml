# Defaults of the policy node (vibr_learner policy), written from
# vibr_learner.serving.parameters.PolicyParameters by python -m vibr_params
# vibr_learner.serving.parameters:PolicyParameters
# src/vibr_learner/config/policy.yaml (tests/test_parameters.py checks it); see docs/deployment.md.
# Override any of them with --ros-args -p name:=value or --params-file. Topic names are relative,
# so a namespace (-r __ns:=/sim0) or remapping (-r camera_0/image_raw:=/camera/color/image_raw)
# applies to them.
/**:
  ros__parameters:
    policy: ''  # path of the exported policy file (vibr_learner.training.export); required; read at each configure, so a new one takes effect after cleanup and configure
    autostart: true  # configure and activate at start, as a plain node; false: start unconfigured and wait for the lifecycle transitions (configure, activate) from an operator or a launch file
    image_topics: [camera_0/image_raw]  # camera image topics (base names, as image_transport's), one per view; one normally, several are joined into sets (max_skew_s; by equal header.stamp beside a simulator) and ensembled as the learner acts
    image_transport: raw  # raw: sensor_msgs/Image on each topic; compressed: sensor_msgs/CompressedImage (JPEG or PNG) on <topic>/compressed
    # image_transports:  # one transport per image topic (raw or compressed), for a rig that mixes them; empty: image_transport for every topic
    max_skew_s: 0.0  # several free-running cameras: a set is one frame per camera, all stamped within this many seconds of each other (message_filters' ApproximateTime slop); 0: half the control period (0.02 s when acting on every frame)
    min_cameras: 1  # several cameras: the fewest that still make a set; a camera that fails (no frame, or stamps not advancing, for image_timeout_s) leaves the set and the others go on; with fewer live cameras the watchdog's safe action goes out
    control_period_s: 0.0  # seconds between two actions on camera frames; 0 takes the period the policy was trained at (its metadata), and acts on every frame for a policy that does not record one
    step_info_topic: step_info  # vibr_msgs/StepInfo topic of a simulator; while it has a publisher, each image waits for the step info of its stamp (episode start, step index); empty to ignore
    action_topic: action  # vibr_msgs/ActionCommand output (header.stamp copied from the image)
    command_topic: forward_command_controller/commands  # std_msgs/Float64MultiArray output, as ros2_control forward command controllers take (<controller>/commands); empty to disable
    image_timeout_s: 0.5  # watchdog: when no usable image arrived for this long (s), the safe action is published
    watchdog_period_s: 0.1  # period (s) of the watchdog check; while the camera is silent the safe action is republished at this period
    gap_timeout_s: 0.5  # the frame stack restarts when more than this (s) passed between two observations
    # safe_action:  # action (task units, one value per actuator, within the bounds) published by the watchdog and instead of a non-finite policy output; empty: zeros
    diagnostics_period_s: 1.0  # period (s) of the diagnostic_msgs/DiagnosticArray on /diagnostics
    latency_window: 1000  # number of most recent observations the latency percentiles cover
    num_threads: 1  # torch intra-op threads for inference
    realtime_priority: 50  # SCHED_FIFO priority (1-99) of the node's threads, taken at configure where the system permits it (root, CAP_SYS_NICE or an rtprio limit), as ros2_control's controller_manager does, so a busy machine does not delay its actions; otherwise it says so once and runs at normal priority; 0: normal priority
    # command_joints:  # the joints of the controller on command_topic, in its order (a ros2_control forward command controller's joints): the command is reordered to them from the policy's actuator order (its metadata), and configure fails when they do not name the same actuators; empty: the policy's order
