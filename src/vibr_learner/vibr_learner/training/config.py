"""TrainConfig: every parameter of ``train`` with its default and description, once.

The same fields become command-line flags (``--help`` lists them), keys of a YAML file
(``--config``) and ROS parameters of the learner node, so the three can never disagree. The
agent's own (``vibr_learner.agent.config.AgentConfig``) nest under ``agent``, spelled as ROS 2
spells a nested parameter: ``-p agent.lr:=1e-3``, ``--agent.lr 1e-3``, ``agent: {lr: 1e-3}``.
Precedence, lowest first: field defaults, the budget preset, the YAML file, flags, ROS
parameters (``--ros-args -p name:=value``).

A "step" is one agent step: one action, ``action_repeat`` physics steps; the paper's "env steps"
(frames) are steps times the task's action repeat.
"""

from __future__ import annotations

import argparse
import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Mapping, Sequence

from vibr_learner.agent.config import AgentConfig
from vibr_learner.cpu_threads import native_bf16
from vibr_learner.training.presets import (CPU_PRESETS, CPU_SCALE, DEFAULT_TASK, PRESET_FIELDS, PRESETS,
                                          cpu_task_budget, preset_values)
from vibr_interface import DCS_ACTION_REPEATS
import vibr_params
from vibr_params import param

def preset_param(help: str) -> Any:
    """A budget field whose default comes from the preset (None until resolved)."""
    return field(default=None, metadata={"help": help, "choices": None, "preset": True})


@dataclass
class TrainConfig:
    """Parameters of one training run; ``resolve()`` fills the preset's budget and scale."""

    YAML_HEADER: ClassVar[str]  # of config/train.yaml, below

    preset: str = param("auto", "budget and scale: cpu (the CPU scale: 64 px, 16 filters, 100k frames of a DCS "
                        "task, at most 40 minutes of training for finger_spin; docs/results.md), smoke "
                        "(that scale, minutes, learns nothing), paper (appendix F), auto (paper on CUDA, cpu "
                        "otherwise)",
                        choices=("auto", "cpu", "smoke", "paper"))
    task: str = param(DEFAULT_TASK, "task: a DCS task, any dm_control suite task (domain_task), or a plug-in "
                      "entry point package.module:factory or path/file.py:factory (docs/own_robot.md)")
    observers: list[str] = param(["C0", "C2"], "curriculum domain of each training observer (K = their number)")
    cameras: list[str] = param(["0"], "MuJoCo camera of each training observer, by name or index (one value applies "
                               "to all): the own simulators' cameras; attached simulators have their own")
    split: str = param("train", "curriculum split of the training observers", choices=("train", "eval"))
    agent: AgentConfig = param(AgentConfig(), "the agent's hyperparameters")
    n_step: int = param(1, "steps of the critic's bootstrapped return (paper: 1; DrQ-v2 uses 3)")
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
    eval_domains: list[str] = param(["C0", "C2"], "domains evaluated along training (eval split, single view 0)")
    final_eval_domains: list[str] = param(["C0", "C1", "C2", "C3", "C4"], "domains evaluated when training ends "
                                          "(the curriculum; empty: eval_domains)")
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
    max_failures: int = param(5, "consecutive failed episodes (timeouts) on one simulator, each lost and taken back, "
                              "before it is given up for good; a simulator is lost at its first failure and "
                              "training goes on with the others")
    sim_patience_s: float = param(300.0, "seconds the run waits, with no simulator left, for one to come back; then "
                                  "it ends as a stop does (checkpoint, export, summary) and --resume continues it")
    sim_restarts: int = param(3, "restarts of an own simulator (--sims) whose process exited; one that exits again "
                              "is given up with its exit code and the end of its log")
    dataset: list[str] = param([], "MCAP episode files that fill the replay before training")
    salvage: bool = param(False, "read a truncated or corrupt dataset file up to where it breaks "
                                 "(its complete messages) instead of stopping with an error")
    progress: bool = param(True, "show a progress bar")
    # Not a parameter, and not part of what a config is (equality): how it was made.
    given: frozenset[str] = field(default=frozenset(), compare=False, metadata={
        "help": "the parameters set explicitly (flags, YAML, a run's config), which the preset leaves alone; "
                "from_mapping records them", "parameter": False})

    def resolve(self, cuda_available: bool) -> TrainConfig:
        """A copy with the preset chosen, every budget field filled and the preset's scale set where
        no parameter was given."""
        preset = self.preset if self.preset != "auto" else ("paper" if cuda_available else "cpu")
        values = {name: value for name, value in preset_values(preset, self.task).items()
                  if (getattr(self, name) is None if name in PRESET_FIELDS else name not in self.given)}
        on_cpu = self.device == "cpu" or (self.device == "auto" and not cuda_available)
        if preset in CPU_PRESETS and on_cpu and "agent.precision" not in self.given and native_bf16():
            values["agent.precision"] = "bf16"  # as fast and as good where the CPU has bf16 (docs/results.md)
        resolved = vibr_params.replace(dataclasses.replace(self, preset=preset), values)
        resolved.validate()
        return resolved

    def validate(self) -> None:
        """Raises ValueError naming the first bad field."""
        vibr_params.check_choices(self)
        self.agent.validate()
        if not self.observers:
            raise ValueError("observers: at least one observer is needed")
        if len(self.cameras) not in (1, len(self.observers)):
            raise ValueError(f"cameras: {len(self.cameras)} cameras for {len(self.observers)} observers (give 1 or "
                             f"{len(self.observers)})")
        for name in ("steps", "batch_size", "replay_capacity", "eval_episodes", "frame_stack", "image_size",
                     "max_failures", "n_step", "sims"):
            value = getattr(self, name)
            if value is not None and value < 1:
                raise ValueError(f"{name}={value}: must be at least 1")
        for name in ("initial_steps", "eval_every", "checkpoint_every", "updates_per_step", "time_limit_s", "threads"):
            value = getattr(self, name)
            if value is not None and value < 0:
                raise ValueError(f"{name}={value}: must not be negative")
        for name in ("sim_patience_s", "sim_restarts"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name}={getattr(self, name)}: must not be negative")
        if self.step_timeout_s <= 0:
            raise ValueError(f"step_timeout_s={self.step_timeout_s}: must be positive")

    def agent_config(self) -> AgentConfig:
        """The agent's config for this run: ``agent`` with the run's seed and the task's beta."""
        return dataclasses.replace(self.agent, seed=self.seed).for_task(self.task)

    def to_dict(self) -> dict[str, Any]:
        """The parameters, the agent's nested under ``agent``: what a run's config.yaml holds."""
        return vibr_params.to_mapping(self)


FIELD_NAMES: tuple[str, ...] = vibr_params.names(TrainConfig)
# train parameters that moved under ``agent`` (``lr`` -> ``agent.lr``): a run directory written
# before keeps resuming; a user's file, flag or ROS parameter of the old name gets told the new one.
MOVED: dict[str, str] = {name: f"agent.{name}" for name in ("algo", "beta", "lr", "tau", "target_encoder",
                                                              "hidden_dim", "critic_grad_clip", "precision")}
TrainConfig.YAML_HEADER = """Defaults of the learner node (ros2 run vibr_learner train), one per parameter of
vibr_learner.training.config.TrainConfig, written by python -m vibr_params
vibr_learner.training.config:TrainConfig src/vibr_learner/config/train.yaml (tests/test_parameters.py checks it).
Use it as a template: --config FILE.yaml, or --ros-args --params-file FILE.yaml.
Budget parameters (steps .. time_limit_s) left unset take the preset's value, and empty
lists stay commented out (a ROS params file cannot give an empty array a type). The cpu and
smoke presets also set """ + ", ".join(CPU_SCALE) + """ unless given: a copy of
this whole file gives them (the paper's values), so delete those lines to keep the preset's.
Presets: """ + "; ".join(f"{name}: " + ", ".join(f"{k}={v}" for k, v in values.items())
                         for name, values in PRESETS.items()) + """.
The cpu preset's steps, eval_every, checkpoint_every and time_limit_s follow a DCS task:
""" + "; ".join(f"{task}: " + ", ".join(f"{k}={v}" for k, v in cpu_task_budget(task).items())
                for task in DCS_ACTION_REPEATS)


def field_kind(name: str) -> type:
    """The type of a parameter: int, float, str, bool or list."""
    return vibr_params.spec(TrainConfig, name).kind


def moved_error(names: Sequence[str], where: str) -> ValueError:
    """The error for parameters of their old, flat names."""
    moves = ", ".join(f"{n} -> {MOVED[n]}" for n in names)
    return ValueError(f"{where}: the agent's parameters moved under agent ({moves}); in YAML: "
                      f"agent: {{{', '.join(f'{n}: ...' for n in names)}}}, as flags: "
                      f"{' '.join('--' + MOVED[n].replace('_', '-') for n in names)}")


def upgrade(values: Mapping[str, Any]) -> dict[str, Any]:
    """Parameters of a run's config.yaml written before the agent's moved under ``agent``, renamed."""
    return {MOVED.get(name, name): value for name, value in values.items()}


def from_mapping(values: Mapping[str, Any], base: TrainConfig | None = None) -> TrainConfig:
    """``base`` (defaults if None) with ``values`` (dotted names or nested mappings) applied;
    unknown names are an error."""
    flat = vibr_params.flatten(values)
    old = [name for name in flat if name in MOVED]
    if old:
        raise moved_error(old, "parameters")
    base = base or TrainConfig()
    return dataclasses.replace(vibr_params.replace(base, flat), given=base.given | frozenset(flat))


def load_yaml(path: str | Path, upgrade_flat: bool = False) -> dict[str, Any]:
    """The parameters of a YAML file as dotted names: a (nested) mapping, or a ROS params file
    (``node: ros__parameters:``). ``upgrade_flat``: a run's own config.yaml, whose old flat agent
    names are renamed; elsewhere they are an error that names the new ones."""
    values = vibr_params.read_params_file(path)
    old = [name for name in values if name in MOVED]
    if old and not upgrade_flat:
        raise moved_error(old, f"config file {path}")
    values = upgrade(values)
    unknown = [name for name in values if name not in FIELD_NAMES]
    if unknown:
        raise ValueError(f"config file {path}: unknown parameters {', '.join(unknown)}")
    return values


def default_text(s: vibr_params.Spec) -> str:
    if s.metadata.get("preset"):
        return ", ".join(f"{name}: {values[s.name]}" for name, values in PRESETS.items()) + (
            " (cpu: per DCS task, see the presets)" if s.name in cpu_task_budget(DEFAULT_TASK) else "")
    if isinstance(s.default, list):
        return " ".join(map(str, s.default)) if s.default else "none"
    text = repr(s.default) if isinstance(s.default, str) else str(s.default)
    return text + (f"; presets cpu and smoke: {CPU_SCALE[s.name]}" if s.name in CPU_SCALE else "")


class _Moved(argparse.Action):
    """An old flat flag (``--lr``): an error naming its new name."""

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        parser.error(str(moved_error([self.dest.removeprefix("moved:")], "flags")))


def build_parser(prog: str = "train") -> argparse.ArgumentParser:
    """Flags for every parameter; defaults are shown but not set, so only given flags override."""
    parser = argparse.ArgumentParser(
        prog=prog, argument_default=argparse.SUPPRESS, allow_abbrev=False,
        description="Train a VIBR-SAC policy from simulator nodes over ROS 2 (ros2 run vibr_learner train). "
                    "Every flag is also a ROS parameter (--ros-args -p name:=value) and a key of --config "
                    "(--agent.lr is agent: {lr: ...} in YAML and -p agent.lr:=... in ROS).")
    parser.add_argument("--config", metavar="FILE.yaml", help="YAML file of parameters (a mapping, or a ROS params "
                                                              "file)")
    for s in vibr_params.specs(TrainConfig):
        flag = "--" + s.name.replace("_", "-")
        metavar = s.name.rsplit(".", 1)[-1].upper()
        help_text = f"{s.help} (default: {default_text(s)})"
        if s.kind is bool:
            parser.add_argument(flag, dest=s.name, action=argparse.BooleanOptionalAction, help=help_text)
        elif s.kind is list:
            parser.add_argument(flag, dest=s.name, nargs="*", metavar=metavar.rstrip("S"), help=help_text)
        else:
            parser.add_argument(flag, dest=s.name, type=s.kind, choices=s.choices,
                                metavar=None if s.choices else metavar, help=help_text)
    for name in MOVED:
        flags = ["--" + name.replace("_", "-")]
        if vibr_params.spec(TrainConfig, MOVED[name]).kind is bool:
            flags.append("--no-" + name.replace("_", "-"))
        parser.add_argument(*flags, dest=f"moved:{name}", nargs="?", action=_Moved, help=argparse.SUPPRESS)
    return parser


def parse_args(argv: Sequence[str]) -> TrainConfig:
    """Defaults < ``--config`` YAML < flags (ROS parameters come later, in the node)."""
    args = vars(build_parser().parse_args(list(argv)))
    config_file = args.pop("config", None)
    config = TrainConfig()
    if config_file:
        config = from_mapping(load_yaml(config_file), config)
    return from_mapping(args, config)
