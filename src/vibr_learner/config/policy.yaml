# Defaults of the policy node (vibr_learner policy); the node reads them from this file and
# declares every parameter with its description (see docs/deployment.md). Override any of
# them with --ros-args -p name:=value or --params-file. Topic names are relative, so a
# namespace (-r __ns:=/sim0) or remapping (-r camera_0/image_raw:=/camera/color/image_raw)
# applies to them.
/**:
  ros__parameters:
    policy: ""                              # exported policy file (required)
    image_topics: ["camera_0/image_raw"]    # one topic; several are joined by stamp and ensembled
    image_transport: "raw"                  # raw (sensor_msgs/Image) | compressed (<topic>/compressed, JPEG/PNG)
    control_period_s: 0.0                   # s between actions on camera frames; 0 = the period the policy was trained at
    step_info_topic: "step_info"            # vibr_msgs/StepInfo of a simulator, used while it has a publisher; "" ignores it
    action_topic: "action"                  # vibr_msgs/ActionCommand out
    command_topic: "forward_command_controller/commands"  # std_msgs/Float64MultiArray out; "" disables
    image_timeout_s: 0.5                    # watchdog: no image for this long -> the safe action
    watchdog_period_s: 0.1                  # how often the watchdog checks, and republishes the safe action
    gap_timeout_s: 0.5                      # the frame stack restarts after a longer gap between observations
    # safe_action: [0.0]                    # one value per actuator, within the bounds; default: zeros
    diagnostics_period_s: 1.0               # diagnostic_msgs/DiagnosticArray on /diagnostics
    latency_window: 1000                    # observations the latency percentiles cover
    num_threads: 1                          # torch intra-op threads for inference
