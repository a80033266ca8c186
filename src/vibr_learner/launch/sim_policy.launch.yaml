# A simulator and the policy node beside it (closed loop from camera_0, as evaluated):
#   ros2 launch vibr_learner sim_policy.launch.yaml observers:="[C2]" \
#     policy:=docs/results/default_train/finger_spin-vibr-seed0/policy.pt   (the policy that ships)
# In lockstep the policy node answers every step (episode and step index from step_info).
launch:
- arg: {name: policy, description: "exported policy file, e.g. runs/<run>/policy.pt"}
- arg: {name: namespace, default: sim0, description: "namespace of the simulator and the policy node"}
- arg: {name: task, default: finger_spin, description: "the task the policy was trained on"}
- arg: {name: image_size, default: "64", description: "the policy's image size (its metadata's; 64 under the cpu preset, 84 under paper)"}
- arg: {name: observers, default: "[C0]", description: "curriculum domain of each view; the policy serves camera_0"}
- arg: {name: mode, default: lockstep, description: "lockstep or realtime (the task's control rate)"}
- node:
    pkg: vibr_sim
    exec: sim
    name: sim
    namespace: $(var namespace)
    param:
    - {name: task, value: $(var task)}
    - {name: observers, value: $(var observers)}
    - {name: image_size, value: $(var image_size)}
    - {name: mode, value: $(var mode)}
- node:
    pkg: vibr_learner
    exec: policy
    name: policy
    namespace: $(var namespace)
    output: screen
    param:
    - {name: policy, value: $(var policy)}
