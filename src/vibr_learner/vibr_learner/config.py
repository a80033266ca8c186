"""TrainConfig: every parameter of ``train`` with its default and description, once.

The same fields become command-line flags (``--help`` lists them), keys of a YAML file
(``--config``) and ROS parameters of the learner node, so the three can never disagree.
Precedence, lowest first: field defaults, the budget preset, the YAML file, flags, ROS
parameters (``--ros-args -p name:=value``).

A "step" is one agent step: one action, ``action_repeat`` physics steps; the paper's "env steps"
(frames) are steps times the task's action repeat.
"""

from __future__ import annotations

import argparse
import dataclasses
import typing
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Mapping, Sequence

import yaml

from vibr_learner.agent.objectives import OBJECTIVES

PRESET_FIELDS = ("steps", "initial_steps", "updates_per_step", "batch_size", "replay_capacity",
                 "eval_every", "eval_episodes", "checkpoint_every", "time_limit_s")

# cpu: the whole default run (start-up included) ends within ~10 minutes on a 2-core CPU; the
# time limit keeps that promise on a loaded machine (training then ends early, results intact).
# Quiet, the preset takes ~2 min; with another training job on the cores a fresh clone's set-up
# took 4.5 min and 450 s of loop made 10.4 min in all, hence 300 s.
# paper: appendix F (25k random steps, then 500k updates at one update per step, batch 128,
# 100k replay, evaluation every 50k steps).
PRESETS: dict[str, dict[str, Any]] = {
    "cpu": {"steps": 3000, "initial_steps": 1000, "updates_per_step": 0.25, "batch_size": 32,
            "replay_capacity": 10_000, "eval_every": 1000, "eval_episodes": 1, "checkpoint_every": 1000,
            "time_limit_s": 300.0},
    "paper": {"steps": 525_000, "initial_steps": 25_000, "updates_per_step": 1.0, "batch_size": 128,
              "replay_capacity": 100_000, "eval_every": 50_000, "eval_episodes": 10,
              "checkpoint_every": 10_000, "time_limit_s": 0.0},
}


def param(default: Any, help: str, choices: Sequence[str] | None = None) -> Any:
    """A config field with its description (and allowed values), the one place both live."""
    meta = {"help": help, "choices": tuple(choices) if choices else None}
    if isinstance(default, list):
        return field(default_factory=lambda: list(default), metadata=meta)
    return field(default=default, metadata=meta)


def preset_param(help: str) -> Any:
    """A budget field whose default comes from the preset (None until resolved)."""
    return field(default=None, metadata={"help": help, "choices": None, "preset": True})


@dataclass
class TrainConfig:
    """Parameters of one training run; ``resolve()`` fills the preset's budget fields."""

    preset: str = param("auto", "budget preset: cpu (a short run that ends in ~10 min on 2 CPU cores), "
                        "paper (appendix F budget), auto (paper on CUDA, cpu otherwise)",
                        choices=("auto", "cpu", "paper"))
    task: str = param("cartpole_swingup", "DCS task")
    observers: list[str] = param(["C0", "C2"], "curriculum domain of each training observer (K = their number)")
    split: str = param("train", "curriculum split of the training observers", choices=("train", "eval"))
    algo: str = param("vibr", "critic objective (vibr: the paper's method; erm: vibr at beta 0; drq: each view's "
                      "own Bellman residual, no cross-view term; fm, curl, spr, dbc: drq plus the representation "
                      "loss of feature matching, CURL, SPR, DBC between views of different observers)",
                      choices=tuple(OBJECTIVES))
    beta: float = param(-1.0, "VIBR variance weight; negative: the task's default from the paper")
    lr: float = param(3e-4, "Adam learning rate of the actor, the critic (with its encoder) and the temperature "
                      "(paper, appendix F: 3e-4; DrQ and RAD use 1e-3 for 100k-frame budgets)")
    n_step: int = param(1, "steps of the critic's bootstrapped return (paper: 1; DrQ-v2 uses 3)")
    critic_grad_clip: float = param(0.0, "max global norm of the critic's and encoder's gradient per update; "
                                    "0: no clipping (the paper)")
    tau: float = param(5e-3, "EMA rate of the target critic (and of the target encoder); the paper's 5e-3, "
                       "DrQ and DrQ-v2 use 0.01")
    target_encoder: bool = param(False, "target critic on an EMA copy of the conv stack (DrQ); false: on the "
                                 "online conv stack (the paper, DrQ-v2)")
    hidden_dim: int = param(512, "units of each of the two hidden layers of the actor and critic heads "
                            "(paper: 512; DrQ uses 1024)")
    precision: str = param("fp32", "agent's forward passes: fp32, or bf16 autocast for the convs and trunk linears "
                           "(heads and Q values stay fp32; ~3x faster on CPUs with AMX/AVX512-BF16)",
                           choices=("fp32", "bf16"))
    threads: int = param(0, "torch CPU threads (0: torch's default); 1 often wins on a loaded or 2-core machine")
    steps: int = preset_param("agent steps in total (random ones included)")
    initial_steps: int = preset_param("agent steps with uniform random actions before learning")
    updates_per_step: float = preset_param("gradient updates per agent step after the initial collection")
    batch_size: int = preset_param("transitions per update")
    replay_capacity: int = preset_param("transitions the replay holds")
    eval_every: int = preset_param("agent steps between evaluations (0: only at the end)")
    eval_episodes: int = preset_param("deterministic episodes per evaluation domain")
    checkpoint_every: int = preset_param("agent steps between checkpoints (also on SIGINT/SIGTERM and at the end)")
    time_limit_s: float = preset_param("seconds of training loop after which training ends as if its steps were "
                                       "done (final evaluation, checkpoint, export); 0: no limit")
    eval_domains: list[str] = param(["C0", "C2"], "domains evaluated (eval split, single view 0)")
    frame_stack: int = param(3, "frames stacked per observation")
    image_size: int = param(84, "side of the square images the policy sees")
    seed: int = param(0, "seed of the agent, the replay sampling and the simulator's episodes")
    device: str = param("auto", "torch device: auto (cuda if available), cpu, cuda, cuda:1, ...")
    run_dir: str = param("", "run directory; empty: runs/<task>-<algo>-seed<seed>-<time>")
    resume: str = param("", "run directory to continue from its last checkpoint (its config is used)")
    attach: list[str] = param([], "namespaces of running simulator nodes to train from (\"/\" for none); "
                              "empty: start an own simulator node")
    sims: int = param(1, "own simulator nodes to start when not attaching; each runs its own episodes and all "
                      "are stepped at once (one batched forward pass for their actions)")
    sim_mode: str = param("lockstep", "simulator mode of the own simulator nodes", choices=("lockstep",))
    quality: str = param("fast", "render quality of the own simulator nodes", choices=("fast", "standard"))
    step_timeout_s: float = param(5.0, "seconds to wait for the next synced step before giving the episode up")
    max_failures: int = param(5, "consecutive failed episodes (timeouts) before training stops with an error")
    dataset: list[str] = param([], "MCAP episode files that fill the replay before training")
    salvage: bool = param(False, "read a truncated or corrupt dataset file up to where it breaks "
                                 "(its complete messages) instead of stopping with an error")
    progress: bool = param(True, "show a progress bar")

    def resolve(self, cuda_available: bool) -> TrainConfig:
        """A copy with the preset chosen and every budget field filled."""
        preset = self.preset if self.preset != "auto" else ("paper" if cuda_available else "cpu")
        values = {name: getattr(self, name) for name in PRESET_FIELDS}
        for name, value in PRESETS[preset].items():
            if values[name] is None:
                values[name] = value
        resolved = dataclasses.replace(self, preset=preset, **values)
        resolved.validate()
        return resolved

    def validate(self) -> None:
        """Raises ValueError naming the first bad field."""
        for f in fields(self):
            choices = f.metadata.get("choices")
            if choices and getattr(self, f.name) not in choices:
                raise ValueError(f"{f.name}={getattr(self, f.name)!r}: expected one of {', '.join(choices)}")
        if not self.observers:
            raise ValueError("observers: at least one observer is needed")
        for name in ("steps", "batch_size", "replay_capacity", "eval_episodes", "frame_stack", "image_size",
                     "max_failures", "n_step", "hidden_dim", "sims"):
            value = getattr(self, name)
            if value is not None and value < 1:
                raise ValueError(f"{name}={value}: must be at least 1")
        for name in ("initial_steps", "eval_every", "checkpoint_every", "updates_per_step", "time_limit_s", "threads",
                     "critic_grad_clip"):
            value = getattr(self, name)
            if value is not None and value < 0:
                raise ValueError(f"{name}={value}: must not be negative")
        if not 0.0 < self.tau <= 1.0:
            raise ValueError(f"tau={self.tau}: must be in (0, 1]")
        if not self.lr > 0:
            raise ValueError(f"lr={self.lr}: must be positive")
        if self.step_timeout_s <= 0:
            raise ValueError(f"step_timeout_s={self.step_timeout_s}: must be positive")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


FIELD_NAMES: tuple[str, ...] = tuple(f.name for f in fields(TrainConfig))
_HINTS = typing.get_type_hints(TrainConfig)


def field_kind(name: str) -> type:
    """The type of a field: int, float, str, bool or list (of str)."""
    hint = _HINTS[name]
    return list if typing.get_origin(hint) is list else hint


def coerce(name: str, value: Any) -> Any:
    """``value`` as field ``name``'s type, or ValueError naming the field."""
    if name not in FIELD_NAMES:
        raise ValueError(f"unknown parameter {name!r}; known: {', '.join(FIELD_NAMES)}")
    kind = field_kind(name)
    try:
        if kind is list:
            if isinstance(value, str):
                value = value.split()
            if not isinstance(value, (list, tuple)):
                raise TypeError
            return [str(v) for v in value]
        if kind is bool:
            if isinstance(value, str):
                if value.lower() not in ("true", "false", "1", "0", "yes", "no"):
                    raise TypeError
                return value.lower() in ("true", "1", "yes")
            return bool(value)
        if kind is int and isinstance(value, float) and not value.is_integer():
            raise TypeError
        return kind(value)
    except (TypeError, ValueError):
        raise ValueError(f"parameter {name!r}: cannot read {value!r} as {kind.__name__}") from None


def from_mapping(values: Mapping[str, Any], base: TrainConfig | None = None) -> TrainConfig:
    """``base`` (defaults if None) with ``values`` applied; unknown keys are an error."""
    base = base or TrainConfig()
    return dataclasses.replace(base, **{k: coerce(k, v) for k, v in values.items()})


def load_yaml(path: str | Path) -> dict[str, Any]:
    """The parameters of a YAML file: a flat mapping, or a ROS params file (``node: ros__parameters:``)."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except (OSError, yaml.YAMLError) as err:
        raise ValueError(f"cannot read config file {path}: {err}") from None
    if not isinstance(data, dict):
        raise ValueError(f"config file {path}: expected a mapping of parameters")
    # A ROS 2 params file nests the parameters under <node name or /**>: ros__parameters:.
    for value in data.values():
        if isinstance(value, dict) and "ros__parameters" in value:
            data = value["ros__parameters"]
            break
    unknown = sorted(set(data) - set(FIELD_NAMES))
    if unknown:
        raise ValueError(f"config file {path}: unknown parameters {', '.join(unknown)}")
    return dict(data)


def default_text(f: dataclasses.Field) -> str:
    if f.metadata.get("preset"):
        return ", ".join(f"{name}: {values[f.name]}" for name, values in PRESETS.items())
    default = f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
    if isinstance(default, list):
        return " ".join(default) if default else "none"
    return repr(default) if isinstance(default, str) else str(default)


def build_parser(prog: str = "train") -> argparse.ArgumentParser:
    """Flags for every field; defaults are shown but not set, so only given flags override."""
    parser = argparse.ArgumentParser(
        prog=prog, argument_default=argparse.SUPPRESS,
        description="Train a VIBR-SAC policy from simulator nodes over ROS 2 (ros2 run vibr_learner train). "
                    "Every flag is also a ROS parameter (--ros-args -p name:=value) and a key of --config.")
    parser.add_argument("--config", metavar="FILE.yaml", help="YAML file of parameters (flat, or a ROS params file)")
    for f in fields(TrainConfig):
        flag = "--" + f.name.replace("_", "-")
        kind = field_kind(f.name)
        help_text = f"{f.metadata['help']} (default: {default_text(f)})"
        if kind is bool:
            parser.add_argument(flag, dest=f.name, action=argparse.BooleanOptionalAction, help=help_text)
        elif kind is list:
            parser.add_argument(flag, dest=f.name, nargs="*", metavar=f.name.upper().rstrip("S"), help=help_text)
        else:
            parser.add_argument(flag, dest=f.name, type=kind, choices=f.metadata.get("choices"),
                                metavar=None if f.metadata.get("choices") else f.name.upper(), help=help_text)
    return parser


def parse_args(argv: Sequence[str]) -> TrainConfig:
    """Defaults < ``--config`` YAML < flags (ROS parameters come later, in the node)."""
    args = vars(build_parser().parse_args(list(argv)))
    config_file = args.pop("config", None)
    config = TrainConfig()
    if config_file:
        config = from_mapping(load_yaml(config_file), config)
    return from_mapping(args, config)
