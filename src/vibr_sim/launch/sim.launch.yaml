# One simulator: ros2 launch vibr_sim sim.launch.yaml namespace:=sim0 task:=walker_walk observers:="[C0, C2]"
# Every other parameter keeps its default from share/vibr_sim/config/sim.yaml (docs/sim.md).
launch:
- arg: {name: namespace, default: sim0, description: "namespace of the simulator's topics and reset service"}
- arg: {name: task, default: cartpole_swingup, description: "a DCS or dm_control suite task, or a plug-in entry point package.module:factory (docs/own_robot.md)"}
- arg: {name: observers, default: "[C0, C2]", description: "one curriculum domain per camera view (C0..C4)"}
- arg: {name: cameras, default: "['0']", description: "the model's camera of each view, by name or index (one: all)"}
- arg: {name: mode, default: lockstep, description: "lockstep (waits for each action) or realtime (the task's control rate)"}
- arg: {name: image_size, default: "84", description: "width and height of every view, pixels"}
- node:
    pkg: vibr_sim
    exec: sim
    name: sim
    namespace: $(var namespace)
    output: screen
    param:
    - {name: task, value: $(var task)}
    - {name: observers, value: $(var observers)}
    - {name: cameras, value: $(var cameras)}
    - {name: mode, value: $(var mode)}
    - {name: image_size, value: $(var image_size)}
