# Training beside a simulator this file starts: ros2 launch vibr_learner train.launch.yaml task:=cartpole_swingup
# (the same as `ros2 run vibr_learner train`, with the simulator as a node of its own). The learner
# attaches to the simulator's namespace; every TrainConfig field is also a parameter of the learner
# (defaults: share/vibr_learner/config/train.yaml, docs/training.md). The simulator is started at its
# default size; the learner's reset asks it for the preset's (64 px for cpu and smoke, 84 for paper),
# so it renders what train's own simulator does (tests/test_launch_files.py).
launch:
- arg: {name: namespace, default: sim0, description: "namespace of the simulator the learner attaches to"}
- arg: {name: task, default: finger_spin, description: "a DCS or dm_control suite task, or a plug-in entry point (docs/own_robot.md)"}
- arg: {name: observers, default: "[C0, C2]", description: "one curriculum domain per view (K views)"}
- arg: {name: algo, default: vibr, description: "vibr, erm, minmax, drq, fm, curl, spr or dbc"}
- arg: {name: preset, default: auto, description: "budget preset: auto, cpu, smoke or paper"}
- node:
    pkg: vibr_sim
    exec: sim
    name: sim
    namespace: $(var namespace)
    param:
    - {name: task, value: $(var task)}
    - {name: observers, value: $(var observers)}
- node:
    pkg: vibr_learner
    exec: train
    name: learner
    output: screen
    args: "--attach $(var namespace)"
    param:
    - {name: task, value: $(var task)}
    - {name: observers, value: $(var observers)}
    - {name: agent.algo, value: $(var algo)}
    - {name: preset, value: $(var preset)}
