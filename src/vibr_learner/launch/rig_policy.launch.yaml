# The policy node beside a real camera and a ros2_control forward command controller:
#   ros2 launch vibr_learner rig_policy.launch.yaml policy:=/path/policy.pt camera:=/camera/color/image_raw \
#     transport:=compressed command:=/joint_effort_controller/commands
# It acts at the control period the policy was trained at, on the newest frame (docs/deployment.md).
# It comes up unconfigured (autostart false): bring it up when the robot is ready with
#   ros2 lifecycle set /policy configure && ros2 lifecycle set /policy activate
# (or autostart:=true); deactivate holds the robot with the safe action.
# A raw 640x480 stream needs the large-image DDS profile in the camera driver and here:
#   export FASTRTPS_DEFAULT_PROFILES_FILE=$(ros2 pkg prefix vibr_learner)/share/vibr_learner/config/fastdds_large_images.xml
launch:
- arg: {name: policy, description: "exported policy file"}
- arg: {name: camera, default: /camera/color/image_raw, description: "the camera's image topic (base name)"}
- arg: {name: transport, default: raw, description: "raw (sensor_msgs/Image) or compressed (<camera>/compressed)"}
- arg: {name: command, default: /forward_command_controller/commands, description: "std_msgs/Float64MultiArray output"}
- arg: {name: action, default: action, description: "vibr_msgs/ActionCommand output"}
- arg: {name: safe_action_timeout, default: "0.5", description: "seconds without a usable image before the safe action"}
- arg: {name: autostart, default: "false", description: "true: configure and activate at start; false: wait for the lifecycle transitions"}
- node:
    pkg: vibr_learner
    exec: policy
    name: policy
    output: screen
    param:
    - {name: policy, value: $(var policy)}
    - {name: image_topics, value: "[$(var camera)]"}
    - {name: image_transport, value: $(var transport)}
    - {name: command_topic, value: $(var command)}
    - {name: action_topic, value: $(var action)}
    - {name: step_info_topic, value: ""}
    - {name: image_timeout_s, value: $(var safe_action_timeout)}
    - {name: autostart, value: $(var autostart)}
