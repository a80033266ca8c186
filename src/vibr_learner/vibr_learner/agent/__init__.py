"""VIBR-SAC: networks, critic objectives and the agent (ROS-free).

Enters: batches of multi-view transitions (``training.replay``) and frame stacks to act on.
Leaves: actions, the losses of each update, and state dicts (``training`` checkpoints them and
exports the actor). Next: ``training``; ``evaluation`` loads it back from a checkpoint. Imports
no other room.
"""

from vibr_learner.agent import triton_guard  # noqa: F401  (first: before torch.optim runs)

from vibr_learner.agent.config import AgentConfig, task_defaults
from vibr_learner.agent.sac import VIBRSAC

__all__ = ["AgentConfig", "VIBRSAC", "task_defaults"]
