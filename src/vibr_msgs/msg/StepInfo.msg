# Everything about one simulator step that is not an image or the joint state.
# The simulator publishes one StepInfo per step, after the K images and the
# JointState of that step, all with the same header.stamp and step_index, so a
# subscriber can join them exactly.

std_msgs/Header header      # stamp shared by every message of this step
uint64 episode_index        # episodes started since the simulator node came up (0-based)
uint32 step_index           # agent step within the episode; 0 is the observation after reset
float64 reward              # reward of the action that led here, summed over the action repeat; 0 on the first step
float64 discount            # 0 when the episode ended in a terminal state, 1 otherwise (dm_env semantics)
bool first                  # true on the first step of an episode (no action led here)
bool last                   # true on the last step of an episode; the next step starts a new one
string task                 # task name, e.g. cartpole_swingup
uint32 action_repeat        # physics control steps per agent step
string[] observer_names     # name of observer k, which renders camera_<k>/image_raw, e.g. "C2-train-cam0-seed1"
