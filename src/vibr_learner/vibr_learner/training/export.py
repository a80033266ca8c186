"""Deployable policy: one TorchScript file with the acting networks and their metadata.

The file holds the conv stack, the actor and the critic (trunk and heads, for ensembling
over several views) and a `metadata.json` extra file. `load_policy` needs only torch and
numpy -- no training code -- so the policy node can run beside real cameras.
"""

from __future__ import annotations

import copy
import io
import json
import os
import warnings
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch import nn

from vibr_learner.training.checkpoint import atomic_write

if TYPE_CHECKING:  # loading a policy must not need the training code
    from vibr_learner.agent.networks import Actor, Critic, Encoder

METADATA_FILE = "metadata.json"
# TorchScript is deprecated in favour of torch.export, but it is what loads without the
# model's Python code; keep its FutureWarnings out of users' logs.
_JIT_WARNING = r"`torch\.jit\.\w+` is deprecated"
REQUIRED_METADATA = ("task", "action_low", "action_high", "observer", "step")
# Seconds between two of the policy's observations in training (action repeat x the task's control
# timestep): its frame stack encodes velocities at this spacing, so it must act at this period.
CONTROL_PERIOD = "control_period_s"
# The name of each entry of the action vector, in its order (the model's actuators): what a
# controller's joint list is matched against on the robot.
ACTUATOR_NAMES = "actuator_names"


class PolicyModule(nn.Module):
    """stacks [V, C, H, W] uint8 -> action [A] in [-1, 1]: the deterministic action of each
    view, the one with the highest mean min-Q over all views kept (V = 1: that view's)."""

    def __init__(self, encoder: Encoder, actor: Actor, critic: Critic) -> None:
        super().__init__()
        self.encoder = copy.deepcopy(encoder).cpu().to(memory_format=torch.contiguous_format)
        self.encoder.fused_inference = False  # the fused path is Python-only, not TorchScript
        self.actor = copy.deepcopy(actor).cpu()
        self.critic = copy.deepcopy(critic).cpu()

    def forward(self, stacks: torch.Tensor) -> torch.Tensor:
        conv = self.encoder(stacks)
        candidates = self.actor.mean_action(conv)
        if candidates.shape[0] == 1:
            return candidates[0]
        score = self.critic.mean_min_q(self.critic.trunk(conv)[None], candidates[None])[0]
        return candidates[score.argmax()]


def export_policy(agent: Any, path: str | os.PathLike, metadata: dict[str, Any]) -> dict[str, Any]:
    """Writes the agent's policy and `metadata` to one TorchScript file (atomically).

    `metadata` needs task, action_low, action_high, observer and step, and should hold
    `control_period_s` (a policy without it is served on every camera frame) and
    `actuator_names` (one distinct name per action entry, in its order; without them a
    controller's joints cannot be matched by name); image_size, frame_stack and algo are taken
    from the agent (and must agree when given). Returns the metadata as written.
    """
    missing = [k for k in REQUIRED_METADATA if k not in metadata]
    if missing:
        raise ValueError(f"export metadata lacks {missing}")
    period = metadata.get(CONTROL_PERIOD)
    if period is not None and not (isinstance(period, (int, float)) and 0 < period < float("inf")):
        raise ValueError(f"metadata {CONTROL_PERIOD} must be a positive number of seconds, got {period!r}")
    names = metadata.get(ACTUATOR_NAMES)
    if names is not None and not (isinstance(names, (list, tuple)) and len(names) == agent.action_dim
                                  and all(isinstance(n, str) and n for n in names) and len(set(names)) == len(names)):
        raise ValueError(f"metadata {ACTUATOR_NAMES} must be {agent.action_dim} distinct non-empty names, one per "
                         f"action entry, got {names!r}")
    channels, height, width = agent.obs_shape
    derived = {"image_size": height, "frame_stack": channels // 3, "algo": agent.config.algo,
               "obs_shape": [channels, height, width], "action_dim": agent.action_dim}
    for key, value in derived.items():
        if key in metadata and metadata[key] != value:
            raise ValueError(f"metadata {key}={metadata[key]!r} disagrees with the agent's {value!r}")
    meta = {**metadata, **derived}
    meta["action_low"] = np.asarray(meta["action_low"], np.float64).reshape(-1).tolist()
    meta["action_high"] = np.asarray(meta["action_high"], np.float64).reshape(-1).tolist()
    if names is not None:
        meta[ACTUATOR_NAMES] = list(names)
    if len(meta["action_low"]) != agent.action_dim or len(meta["action_high"]) != agent.action_dim:
        raise ValueError(f"action bounds must have {agent.action_dim} entries each")
    module = PolicyModule(agent.encoder, agent.actor, agent.critic).eval()
    buffer = io.BytesIO()
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=_JIT_WARNING, category=FutureWarning)
        torch.jit.save(torch.jit.script(module), buffer, _extra_files={METADATA_FILE: json.dumps(meta)})
    with atomic_write(path) as f:
        f.write(buffer.getbuffer())
    return meta


class ExportedPolicy:
    """A loaded policy: act(stacks [V, 3*frame_stack, H, W] uint8) -> action in task units."""

    def __init__(self, module: torch.jit.ScriptModule, metadata: dict[str, Any], device: torch.device) -> None:
        self.module = module
        self.metadata = metadata
        self.device = device
        self.frame_stack = int(metadata["frame_stack"])
        self.image_size = int(metadata["image_size"])
        self.obs_shape = tuple(metadata["obs_shape"])
        self.action_low = np.asarray(metadata["action_low"], np.float32)
        self.action_high = np.asarray(metadata["action_high"], np.float32)
        period = metadata.get(CONTROL_PERIOD)
        # None for policies exported before the period was recorded.
        self.control_period_s: float | None = float(period) if period is not None else None
        # The action entries' names in order; None for policies exported before they were recorded.
        names = metadata.get(ACTUATOR_NAMES)
        self.actuator_names: list[str] | None = list(names) if names is not None else None

    @torch.no_grad()
    def act(self, stacks: np.ndarray) -> np.ndarray:
        stacks = np.asarray(stacks)
        if stacks.dtype != np.uint8 or stacks.ndim != 4 or stacks.shape[1:] != self.obs_shape:
            raise ValueError(f"stacks must be [V, {', '.join(map(str, self.obs_shape))}] uint8, "
                             f"got {list(stacks.shape)} {stacks.dtype}")
        unit = self.module(torch.from_numpy(np.ascontiguousarray(stacks)).to(self.device)).cpu().numpy()
        return self.action_low + (unit + 1.0) * 0.5 * (self.action_high - self.action_low)


def load_policy(path: str | os.PathLike, device: str | torch.device | None = None) -> ExportedPolicy:
    """Loads an exported policy onto `device` (CUDA when present by default)."""
    path = Path(path)
    device = torch.device(device if device is not None else ("cuda" if torch.cuda.is_available() else "cpu"))
    extra = {METADATA_FILE: ""}
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=_JIT_WARNING, category=FutureWarning)
            module = torch.jit.load(str(path), map_location=device, _extra_files=extra)
        metadata = json.loads(extra[METADATA_FILE])
    except Exception as e:
        raise ValueError(f"{path}: not a loadable exported policy: {e}") from e
    return ExportedPolicy(module.eval(), metadata, device)
