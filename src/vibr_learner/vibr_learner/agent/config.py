"""Hyperparameters of VIBR-SAC (the paper's appendix F) and the per-task defaults."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

# beta of the VIBR variance penalty, per DCS domain (paper, table of appendix F).
TASK_BETA: dict[str, float] = {"walker": 5.0, "ball_in_cup": 0.1}
DEFAULT_BETA = 1.0


@dataclass
class AgentConfig:
    """Everything the agent's update depends on; saved in every checkpoint."""

    algo: str = "vibr"  # a name in agent.objectives.OBJECTIVES
    beta: float = DEFAULT_BETA  # VIBR variance penalty (ignored by other objectives)
    fm_weight: float = 1.0  # weight of the feature-matching loss (algo "fm")
    gamma: float = 0.99
    tau: float = 5e-3  # EMA rate of the target critic
    target_encoder: bool = False  # the target critic on an EMA copy of the conv stack (DrQ); False: on the online one (paper, DrQ-v2)
    actor_lr: float = 3e-4
    critic_lr: float = 3e-4
    alpha_lr: float = 3e-4
    init_temperature: float = 0.1
    target_entropy: float | None = None  # None: -action_dim
    hidden_dim: int = 512
    feature_dim: int = 50
    num_filters: int = 32
    log_std_min: float = -10.0
    log_std_max: float = 2.0
    aug_pad: int = 4  # random shift of up to this many pixels, per view
    aug_copies: int = 1  # DrQ's K = M: targets and critic losses averaged over this many shifts of each view
    critic_grad_clip: float = 0.0  # max global norm of the critic's and encoder's gradient; 0: none (paper)
    precision: str = "fp32"  # "fp32" or "bf16" (autocast for the forward passes)
    channels_last: bool = True  # memory format of the conv stack (faster on CPU and GPU)
    seed: int = 0  # seeds the agent's own generator (augmentation, action noise)

    def __post_init__(self) -> None:
        if self.precision not in ("fp32", "bf16"):
            raise ValueError(f"precision must be 'fp32' or 'bf16', not {self.precision!r}")
        if self.beta < 0:
            raise ValueError(f"beta must be >= 0, not {self.beta}")
        if self.critic_grad_clip < 0:
            raise ValueError(f"critic_grad_clip must be >= 0 (0: no clipping), not {self.critic_grad_clip}")
        if self.aug_copies < 1:
            raise ValueError(f"aug_copies must be >= 1, not {self.aug_copies}")
        if not 0.0 < self.tau <= 1.0:
            raise ValueError(f"tau must be in (0, 1], not {self.tau}")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> "AgentConfig":
        """Builds a config from a saved dict; unknown keys are an error, not silently dropped."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"unknown AgentConfig fields: {unknown}")
        return cls(**values)


def task_domain(task: str) -> str:
    """'ball_in_cup_catch' -> 'ball_in_cup', 'walker_walk' -> 'walker'."""
    for domain in ("ball_in_cup", "cartpole", "walker", "cheetah", "finger", "reacher"):
        if task == domain or task.startswith(domain + "_"):
            return domain
    raise ValueError(f"unknown task {task!r}: expected a DCS task such as 'walker_walk'")


def task_defaults(task: str, **overrides: Any) -> AgentConfig:
    """The paper's config for one task (its beta), with any field overridden by keyword."""
    beta = TASK_BETA.get(task_domain(task), DEFAULT_BETA)
    return AgentConfig(**{"beta": beta, **overrides})
