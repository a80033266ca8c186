"""VIBR-SAC: networks, critic objectives and the agent (ROS-free)."""

from vibr_learner.agent import triton_guard  # noqa: F401  (first: before torch.optim runs)

from vibr_learner.agent.config import AgentConfig, task_defaults
from vibr_learner.agent.sac import VIBRSAC

__all__ = ["AgentConfig", "VIBRSAC", "task_defaults"]
