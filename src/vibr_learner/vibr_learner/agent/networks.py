"""The networks of VIBR-SAC: a conv stack shared by actor and critic, each with its own
trunk (linear -> LayerNorm -> tanh), a tanh-Gaussian actor and a double critic.

Everything here is TorchScript-compatible so that `vibr_learner.training.export` can script the
acting path without the training code.
"""

from __future__ import annotations

import math
from typing import Any

import torch
from torch import nn


def delta_orthogonal_(weight: torch.Tensor, gain: float = 1.0) -> torch.Tensor:
    """Delta-orthogonal init (Xiao et al. 2018): an orthogonal matrix at the kernel centre,
    zeros elsewhere, so that a conv layer starts as an orthogonal 1x1 map."""
    out_ch, in_ch, kh, kw = weight.shape
    with torch.no_grad():
        weight.zero_()
        centre = torch.empty(out_ch, in_ch)
        nn.init.orthogonal_(centre, gain=gain)
        weight[:, :, kh // 2, kw // 2] = centre
    return weight


def lecun_uniform_(weight: torch.Tensor) -> torch.Tensor:
    """LeCun uniform init: U(-sqrt(3/fan_in), sqrt(3/fan_in)), as JAX/Haiku use it."""
    bound = math.sqrt(3.0 / weight.shape[1])
    with torch.no_grad():
        return weight.uniform_(-bound, bound)


def init_weights(module: nn.Module) -> None:
    """The paper's initializations: delta-orthogonal convs, LeCun-uniform linears, zero biases."""
    if isinstance(module, nn.Conv2d):
        delta_orthogonal_(module.weight)
        nn.init.zeros_(module.bias)
    elif isinstance(module, nn.Linear):
        lecun_uniform_(module.weight)
        nn.init.zeros_(module.bias)


class Encoder(nn.Module):
    """4 conv layers, 32 filters 3x3, stride 2 then 1, ReLU; uint8 pixels in, flat features out.

    This is the part actor and critic share; only the critic loss trains it. The pixel
    scaling x / 255 - 0.5 is folded into the first conv's weights and bias (exact: the
    convs have no padding), which saves two passes over the input and lets a bf16 input
    hold the raw pixel values exactly.
    """

    def __init__(self, obs_shape: tuple[int, int, int], num_filters: int = 32) -> None:
        super().__init__()
        channels, height, width = obs_shape
        self.first = nn.Conv2d(channels, num_filters, 3, stride=2)
        self.rest = nn.ModuleList([nn.Conv2d(num_filters, num_filters, 3, stride=1) for _ in range(3)])
        side_h = (height - 3) // 2 + 1 - 6
        side_w = (width - 3) // 2 + 1 - 6
        if side_h < 1 or side_w < 1:
            raise ValueError(f"images of {height}x{width} are too small for the conv stack (need at least 15x15)")
        self.repr_dim = num_filters * side_h * side_w
        # Without grad on the CPU, oneDNN's conv with the ReLU fused in: the same numbers
        # without a ReLU pass over each activation (the target's next_obs pass, acting).
        self.fused_inference = torch.backends.mkldnn.is_available() and hasattr(
            torch.ops.mkldnn, "_convolution_pointwise")
        # oneDNN's bf16 convs need AVX512-BF16/AMX (or AVX-NE-CONVERT); elsewhere bf16 takes
        # the unfused path, whose convs run on PyTorch's slow generic kernels. Both ops are
        # torch's private oneDNN bindings (what its own compiler emits): torch has no public
        # fused conv + ReLU nor a public check for oneDNN's bf16; without them the unfused path runs.
        self.fused_bf16 = self.fused_inference and torch.ops.mkldnn._is_mkldnn_bf16_supported()
        self.apply(init_weights)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """obs: [N, C, H, W] raw pixel values 0..255 (uint8, or float/bf16 holding them),
        any memory format -> features [N, repr_dim]."""
        x = obs if obs.is_floating_point() else obs.float()
        first_bias = self.first.bias
        assert first_bias is not None  # refines Optional for TorchScript
        weight = self.first.weight * (1.0 / 255.0)
        bias = first_bias - 0.5 * self.first.weight.sum(dim=(1, 2, 3))
        if self.fused_inference and not torch.is_grad_enabled() and x.device.type == "cpu":
            return self._forward_fused(x, weight, bias)
        return self._forward_unfused(x, weight, bias)

    def _forward_unfused(self, x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
        h = _relu(nn.functional.conv2d(x, weight, bias, stride=2))
        for conv in self.rest:
            h = _relu(conv(h))
        # Flatten in (H, W, C) order: a free view of channels-last activations (NCHW order
        # would copy them forward and backward). Only the order of the trunk's inputs changes.
        return h.permute(0, 2, 3, 1).flatten(1)

    @torch.jit.unused
    def _forward_fused(self, x, weight, bias):  # Tensors; unannotated for TorchScript's stub
        dtype = torch.get_autocast_dtype("cpu") if torch.is_autocast_enabled("cpu") else x.dtype
        if dtype == torch.bfloat16 and not self.fused_bf16:
            return self._forward_unfused(x, weight, bias)
        conv_relu = torch.ops.mkldnn._convolution_pointwise  # private torch op: see __init__
        h = conv_relu(x.to(dtype), weight.to(dtype), bias.to(dtype), [0, 0], [2, 2], [1, 1], 1, "relu", [], "")
        for conv in self.rest:
            h = conv_relu(h, conv.weight.to(dtype), conv.bias.to(dtype), [0, 0], [1, 1], [1, 1], 1, "relu", [], "")
        return h.permute(0, 2, 3, 1).flatten(1)


def _relu(x: torch.Tensor) -> torch.Tensor:
    """ReLU of a conv output: in place for fp32 (saves a 50 MB allocation per layer at batch
    256), out of place for bf16, whose in-place kernel on CPU is ~3x slower (measured)."""
    if x.dtype == torch.float32:
        return torch.relu_(x)
    return torch.relu(x)


def trunk(repr_dim: int, feature_dim: int) -> nn.Sequential:
    """The projection each head owns: linear to feature_dim, LayerNorm, tanh."""
    return nn.Sequential(nn.Linear(repr_dim, feature_dim), nn.LayerNorm(feature_dim), nn.Tanh())


def mlp(in_dim: int, hidden_dim: int, out_dim: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Linear(in_dim, hidden_dim), nn.ReLU(),
        nn.Linear(hidden_dim, hidden_dim), nn.ReLU(),
        nn.Linear(hidden_dim, out_dim),
    )


class Actor(nn.Module):
    """tanh-squashed Gaussian policy on (detached) conv features."""

    def __init__(self, repr_dim: int, action_dim: int, feature_dim: int, hidden_dim: int,
                 log_std_min: float, log_std_max: float) -> None:
        super().__init__()
        self.trunk = trunk(repr_dim, feature_dim)
        self.policy = mlp(feature_dim, hidden_dim, 2 * action_dim)
        self.log_std_min = log_std_min
        self.log_std_max = log_std_max
        self.apply(init_weights)

    def forward(self, conv: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Returns the pre-tanh mean and log std, each [N, A]."""
        return self.distribution(self.trunk(conv))

    def distribution(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Trunk features [N, D] -> the pre-tanh mean and log std, each [N, A]."""
        mu, log_std = self.policy(features).chunk(2, dim=-1)
        log_std = torch.tanh(log_std)
        log_std = self.log_std_min + 0.5 * (self.log_std_max - self.log_std_min) * (log_std + 1)
        return mu, log_std

    def mean_action(self, conv: torch.Tensor) -> torch.Tensor:
        """The deterministic action tanh(mu), in [-1, 1]."""
        mu, _ = self.forward(conv)
        return torch.tanh(mu)


def sample_action(mu: torch.Tensor, log_std: torch.Tensor, noise: torch.Tensor
                  ) -> tuple[torch.Tensor, torch.Tensor]:
    """Reparameterized tanh-Gaussian sample and its log-probability [N, 1].

    `noise` is standard normal, drawn by the caller from its own generator.
    """
    std = log_std.exp()
    pre_tanh = mu + std * noise
    action = torch.tanh(pre_tanh)
    gaussian_log_prob = (-0.5 * noise.pow(2) - log_std - 0.5 * math.log(2 * math.pi)).sum(-1, keepdim=True)
    # log(1 - tanh(x)^2) in a numerically stable form.
    squash = (2.0 * (math.log(2.0) - pre_tanh - nn.functional.softplus(-2.0 * pre_tanh))).sum(-1, keepdim=True)
    return action, gaussian_log_prob - squash


class Critic(nn.Module):
    """Double Q on conv features: its own trunk, two Q heads on [features, action]."""

    def __init__(self, repr_dim: int, action_dim: int, feature_dim: int, hidden_dim: int) -> None:
        super().__init__()
        self.trunk = trunk(repr_dim, feature_dim)
        self.q1 = mlp(feature_dim + action_dim, hidden_dim, 1)
        self.q2 = mlp(feature_dim + action_dim, hidden_dim, 1)
        self.apply(init_weights)

    def heads(self, features: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Both Q heads on trunk features [N, D] and actions [N, A] -> [2, N]."""
        x = torch.cat([features, action], dim=-1)
        return torch.stack([self.q1(x).squeeze(-1), self.q2(x).squeeze(-1)])

    def forward(self, conv: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.heads(self.trunk(conv), action)

    def mean_min_q(self, features: torch.Tensor, candidates: torch.Tensor) -> torch.Tensor:
        """For N observations, the trunk features of their V views ``[N, V, D]`` and C candidate
        actions each ``[N, C, A]``: min over heads of Q, averaged over the views -> ``[N, C]``.
        The ensemble rule of acting."""
        n, v, d = features.shape[0], features.shape[1], features.shape[2]
        c, a = candidates.shape[1], candidates.shape[2]
        feats = features.unsqueeze(1).expand(n, c, v, d).reshape(n * c * v, d)
        acts = candidates.unsqueeze(2).expand(n, c, v, a).reshape(n * c * v, a)
        return self.heads(feats, acts).min(dim=0).values.view(n, c, v).mean(dim=2)


def adam(params: Any, lr: float, device: torch.device) -> torch.optim.Adam:
    """Adam with the fused kernel (CPU and CUDA) -- one pass over all parameters."""
    return torch.optim.Adam(params, lr=lr, fused=device.type in ("cpu", "cuda"))
