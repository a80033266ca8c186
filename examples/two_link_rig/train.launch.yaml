# The two-link rig's simulator and a learner attached to it, from the folder that holds examples/
# (the simulator imports the task's module from its working directory):
#   ros2 launch examples/two_link_rig/train.launch.yaml
#   ros2 launch examples/two_link_rig/train.launch.yaml observers:="[C0, C2, C2]" preset:=cpu
# The rig's three cameras are the simulator's three views: camera_0 = front, camera_1 = side,
# camera_2 = overhead, each with its curriculum domain. docs/own_robot.md walks through it.
launch:
- arg: {name: namespace, default: rig, description: "namespace of the rig's simulator (its camera_<k> topics)"}
- arg: {name: task, default: "examples.two_link_rig.task:make_task", description: "the rig's entry point"}
- arg: {name: observers, default: "[C0, C2, C2]", description: "curriculum domain of each of the rig's cameras"}
- arg: {name: cameras, default: "[front, side, overhead]", description: "the model's camera of each view"}
- arg: {name: preset, default: cpu, description: "budget preset: auto, cpu, smoke or paper"}
- node:
    pkg: vibr_sim
    exec: sim
    name: sim
    namespace: $(var namespace)
    param:
    - {name: task, value: $(var task)}
    - {name: observers, value: $(var observers)}
    - {name: cameras, value: $(var cameras)}
- node:
    pkg: vibr_learner
    exec: train
    name: learner
    output: screen
    args: "--attach $(var namespace)"
    param:
    - {name: task, value: $(var task)}
    - {name: observers, value: $(var observers)}
    - {name: cameras, value: $(var cameras)}
    - {name: preset, value: $(var preset)}
