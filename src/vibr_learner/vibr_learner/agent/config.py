"""Hyperparameters of VIBR-SAC (the paper's appendix F) and the per-task defaults.

Each field made with ``param`` is also a parameter of ``train`` (``agent.<field>``: a flag
``--agent.<field>``, a key under ``agent:`` of ``--config`` and of the ROS params file).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from vibr_learner.agent.objectives import OBJECTIVES
from vibr_params import check_choices, internal, param

# beta of the VIBR variance penalty, per DCS domain (paper, table of appendix F).
TASK_BETA: dict[str, float] = {"walker": 5.0, "ball_in_cup": 0.1}
DEFAULT_BETA = 1.0
LEARNING_RATES = ("actor_lr", "critic_lr", "alpha_lr")  # one lr each in agent configs saved before "lr"


@dataclass
class AgentConfig:
    """Everything the agent's update depends on; saved in every checkpoint."""

    algo: str = param("vibr", "critic objective (vibr: the paper's method; erm: vibr at beta 0; drq: each view's "
                      "own Bellman residual, no cross-view term; fm, curl, spr, dbc: drq plus the representation "
                      "loss of feature matching, CURL, SPR, DBC between views of different observers)",
                      choices=tuple(OBJECTIVES))
    beta: float = param(-1.0, "VIBR variance weight; negative: the task's value from the paper (walker 5, "
                        "ball_in_cup 0.1, others 1)")
    fm_weight: float = param(1.0, "weight of the feature-matching loss (algo fm)")
    gamma: float = param(0.99, "discount of the critic's return")
    lr: float = param(3e-4, "Adam learning rate of the actor, the critic (with its encoder) and the temperature "
                      "(paper, appendix F: 3e-4; DrQ and RAD use 1e-3 for 100k-frame budgets)")
    tau: float = param(5e-3, "EMA rate of the target critic (and of the target encoder); the paper's 5e-3, "
                       "DrQ and DrQ-v2 use 0.01")
    target_encoder: bool = param(False, "target critic on an EMA copy of the conv stack (DrQ); false: on the "
                                 "online conv stack (the paper, DrQ-v2)")
    init_temperature: float = param(0.1, "initial SAC temperature alpha")
    target_entropy: float | None = internal(None, "None: -action_dim")
    hidden_dim: int = param(512, "units of each of the two hidden layers of the actor and critic heads "
                            "(paper: 512; DrQ uses 1024)")
    feature_dim: int = param(50, "width of the trunk's output (LayerNorm, tanh) the heads read")
    num_filters: int = param(32, "channels of each conv layer of the encoder")
    log_std_min: float = param(-10.0, "lower bound of the actor's log standard deviation")
    log_std_max: float = param(2.0, "upper bound of the actor's log standard deviation")
    aug_pad: int = param(4, "random shift of up to this many pixels, per view")
    aug_copies: int = param(1, "shifted copies of each view (DrQ's K = M): each view's target is the mean over "
                            "its copies' targets and the critic loss the mean over its copies (DrQ: 2; 1: DrQ-v2)")
    critic_grad_clip: float = param(0.0, "max global norm of the critic's and encoder's gradient per update; "
                                    "0: no clipping (the paper)")
    precision: str = param("fp32", "agent's forward passes: fp32, or bf16 autocast for the convs and trunk linears "
                           "(heads and Q values stay fp32; faster on CPUs with AMX/AVX512-BF16, where train's "
                           "cpu and smoke presets take it unless it is given)",
                           choices=("fp32", "bf16"))
    channels_last: bool = param(True, "channels-last memory format of the conv stack (faster on CPU and GPU)")
    seed: int = internal(0, "seeds the agent's own generator (augmentation, action noise); train sets the run's seed")

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Raises ValueError naming the first bad field."""
        check_choices(self)  # algo, precision
        if not 0.0 < self.tau <= 1.0:
            raise ValueError(f"tau={self.tau}: must be in (0, 1]")
        if not self.lr > 0:
            raise ValueError(f"lr={self.lr}: must be positive")
        if self.critic_grad_clip < 0:
            raise ValueError(f"critic_grad_clip={self.critic_grad_clip}: must not be negative (0: no clipping)")
        for name in ("hidden_dim", "feature_dim", "num_filters"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}={getattr(self, name)}: must be at least 1")
        if self.aug_pad < 0:
            raise ValueError(f"aug_pad={self.aug_pad}: must not be negative")
        if self.aug_copies < 1:
            raise ValueError(f"aug_copies={self.aug_copies}: must be at least 1")

    def for_task(self, task: str | None) -> AgentConfig:
        """This config with a negative beta replaced by the paper's value for ``task``'s DCS domain
        (the table's default for any other task: a suite or plug-in task, or none)."""
        beta = TASK_BETA.get(task_domain(task), DEFAULT_BETA) if task is not None else DEFAULT_BETA
        return self if self.beta >= 0 else dataclasses.replace(self, beta=beta)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> AgentConfig:
        """Builds a config from a saved dict; unknown keys are an error, not silently dropped. A
        dict saved with one learning rate per optimizer takes them as ``lr`` when they agree."""
        values = dict(values)
        rates = {name: values.pop(name) for name in LEARNING_RATES if name in values}
        if rates:
            if len(set(rates.values())) != 1 or "lr" in values:
                raise ValueError(f"this agent config has separate learning rates {rates}; the agent has one lr")
            values["lr"] = next(iter(rates.values()))
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"unknown AgentConfig fields: {unknown}")
        return cls(**values)


def task_domain(task: str) -> str | None:
    """'ball_in_cup_catch' -> 'ball_in_cup', 'walker_run' -> 'walker'; None for a task of no DCS
    domain (the simulator checks task names; the learner takes any)."""
    if ":" in task:
        return None  # a plug-in entry point, whatever its module is called
    for domain in ("ball_in_cup", "cartpole", "walker", "cheetah", "finger", "reacher"):
        if task == domain or task.startswith(domain + "_"):
            return domain
    return None


def task_defaults(task: str, **overrides: Any) -> AgentConfig:
    """The paper's config for one task (its beta), with any field overridden by keyword."""
    return AgentConfig(**overrides).for_task(task)
