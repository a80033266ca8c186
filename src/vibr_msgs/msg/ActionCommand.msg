# An action for the simulator or a robot, as sent by the learner or the policy node.

std_msgs/Header header      # stamp of the observation the action answers (copied from its image)
uint64 episode_index        # episode the action belongs to (as in StepInfo)
uint32 step_index           # step it answers; in lockstep mode the simulator applies it to that step only
float64[] data              # the action in the task's units, one entry per actuator, within the action bounds
