"""VIBR-SAC: networks, critic objectives and the agent (ROS-free)."""
