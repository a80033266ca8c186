"""The representation-learning baselines CURL, SPR and DBC on the agent's K views.

Each baseline is a DrQ agent (each view's own Bellman residual) plus an auxiliary loss on
the encoder, made to see what VIBR sees: its loss matches two views of the same state from
*different observers* (anchor view k, other view l != k, drawn per transition), the anchor
through the online branch, the other through the second branch (a momentum key encoder,
a target encoder, or the second state of a bisimulation pair).

The "encoder" of the baselines' papers (conv stack, linear to 50, LayerNorm) is here the
agent's conv stack and its critic trunk (linear, LayerNorm, tanh): the 50-d features the
critic reads. The loss functions are pure functions on tensors; each learner owns its
networks, optimizer and state_dict and talks to the agent through two calls of its update:
``joint_loss`` (added to the critic loss, so that one backward trains the encoder with both)
and ``step`` (after the critic's Adam step: its own optimizer, its own EMA).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any, Mapping, Protocol

import torch
from torch import nn
from torch.nn import functional as F

from vibr_learner.agent.augment import random_shift
from vibr_learner.agent.networks import Critic, Encoder, adam, init_weights


class Agent(Protocol):
    """What a learner uses of the agent (``VIBRSAC``, which imports this module): its settings,
    networks and generator, and its two steps from pixels to the critic's features."""

    config: Any
    device: torch.device
    generator: torch.Generator
    encoder: Encoder
    critic: Critic
    action_dim: int
    obs_shape: tuple[int, int, int]

    def encode(self, images: torch.Tensor, encoder: Encoder | None = None) -> torch.Tensor: ...

    def features(self, trunk: nn.Module, conv: torch.Tensor) -> torch.Tensor: ...


# ---- pure losses ------------------------------------------------------------------------

def curl_logits(query: torch.Tensor, key: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """logits[i, j] = q_i^T W k_j for queries and keys [B, D], W [D, D]; each row's maximum
    subtracted (CURL's stabilisation, which leaves the cross-entropy unchanged). Row i's
    positive is column i (the key of the same state); the other columns are its negatives."""
    logits = query @ (w @ key.t())
    return logits - logits.max(dim=1, keepdim=True).values.detach()


def curl_loss(query: torch.Tensor, key: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """InfoNCE: cross-entropy of each row of curl_logits against its diagonal."""
    labels = torch.arange(len(query), device=query.device)
    return F.cross_entropy(curl_logits(query, key, w), labels)


def spr_loss(predictions: torch.Tensor, targets: torch.Tensor, valid: torch.Tensor | None = None) -> torch.Tensor:
    """-sum over the n steps of the batch mean of cos(prediction, target); [n, B, P] each,
    ``valid`` [n, B] drops the steps past an episode's end (they count 0). Minimum -n."""
    cosine = F.cosine_similarity(predictions, targets.detach(), dim=-1, eps=1e-6)  # [n, B]
    if valid is not None:
        cosine = cosine * valid.to(cosine.dtype)
    return -cosine.mean(dim=1).sum()


def gaussian_w2(mu_a: torch.Tensor, sigma_a: torch.Tensor, mu_b: torch.Tensor, sigma_b: torch.Tensor) -> torch.Tensor:
    """2-Wasserstein distance of diagonal Gaussians [B, D] -> [B], in closed form:
    W2^2 = ||mu_a - mu_b||^2 + ||sigma_a - sigma_b||^2."""
    return ((mu_a - mu_b).pow(2).sum(-1) + (sigma_a - sigma_b).pow(2).sum(-1)).sqrt()


def bisimulation_loss(z_i: torch.Tensor, z_j: torch.Tensor, reward_i: torch.Tensor, reward_j: torch.Tensor,
                      mu_i: torch.Tensor, sigma_i: torch.Tensor, mu_j: torch.Tensor, sigma_j: torch.Tensor,
                      gamma: float) -> torch.Tensor:
    """DBC: mean of (||z_i - z_j||_1 - |r_i - r_j| - gamma W2(P(.|z_i, a_i), P(.|z_j, a_j)))^2.

    z [B, D] carry the gradient; the target (rewards [B], the dynamics model's Gaussians
    [B, D] on stop-gradient embeddings) is a constant of the loss."""
    with torch.no_grad():
        target = (reward_i - reward_j).abs() + gamma * gaussian_w2(mu_i, sigma_i, mu_j, sigma_j)
    distance = (z_i - z_j).abs().sum(-1)
    return (distance - target).pow(2).mean()


def gaussian_nll(mu: torch.Tensor, sigma: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Negative log-likelihood of target under N(mu, sigma^2), per dimension, without the
    constant (DBC's dynamics loss)."""
    return (0.5 * ((mu - target) / sigma).pow(2) + sigma.log()).mean()


# ---- what the agent hands a learner -----------------------------------------------------

@dataclass(frozen=True)
class AuxInputs:
    """One update's data, as the critic saw it: the random-shifted views obs and next_obs
    [B, K, C, H, W], the critic trunk's features of obs [K, B, D] (with their graph), the
    batch's action [B, A] and reward [B], the batch itself (for the extra keys), and the
    online conv stack's features of next_obs [B, K, R] (no graph; the soft target's pass),
    None when the target reads a lagging copy of the stack."""

    obs: torch.Tensor
    next_obs: torch.Tensor
    features: torch.Tensor
    action: torch.Tensor
    reward: torch.Tensor
    batch: Mapping[str, torch.Tensor]
    next_conv: torch.Tensor | None = None

    @classmethod
    def of(cls, views: Any, features: torch.Tensor, next_conv: torch.Tensor | None) -> "AuxInputs":
        """From the agent's augmented batch (``sac.Views``: images [B*K, C, H, W]), the critic
        trunk's features [K, B, D] and the soft target's conv features [B*K, R] (or None)."""
        b, k = views.batch_size, views.num_views
        return cls(views.obs.view(b, k, *views.obs.shape[1:]), views.next_obs.view(b, k, *views.next_obs.shape[1:]),
                   features, views.action, views.reward, views.batch,
                   None if next_conv is None else next_conv.view(b, k, -1))


def pick_views(batch_size: int, num_views: int, generator: torch.Generator, device: torch.device
               ) -> tuple[torch.Tensor, torch.Tensor]:
    """Per transition, an anchor view k and another view l != k, both uniform."""
    anchor = torch.randint(0, num_views, (batch_size,), device=device, generator=generator)
    shift = torch.randint(1, num_views, (batch_size,), device=device, generator=generator)
    return anchor, (anchor + shift) % num_views


def _frozen_copy(module: nn.Module) -> nn.Module:
    copied = copy.deepcopy(module)
    for p in copied.parameters():
        p.requires_grad_(False)
    return copied


class RepresentationLearner:
    """The auxiliary learner of one baseline: its networks (``self.nets``), one Adam, and
    the batch it needs (``future_steps`` > 0: the replay's sequences)."""

    future_steps = 0

    def __init__(self, agent: "Agent", nets: dict[str, nn.Module], trained: list[nn.Parameter]) -> None:
        self.nets = nn.ModuleDict(nets).to(agent.device)
        self.opt = adam(trained, agent.config.lr, agent.device)

    def joint_loss(self, agent: "Agent", inputs: AuxInputs) -> torch.Tensor | None:
        """The loss added to the critic's before its backward (None: nothing to add)."""
        return None

    def step(self, agent: "Agent", inputs: AuxInputs) -> dict[str, torch.Tensor]:
        """After the critic's step: the learner's own optimizer step and EMA; its metrics."""
        raise NotImplementedError

    def state_dict(self) -> dict[str, Any]:
        return {"nets": self.nets.state_dict(), "opt": self.opt.state_dict()}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        self.nets.load_state_dict(state["nets"])
        self.opt.load_state_dict(copy.deepcopy(state["opt"]))  # never share Adam moments with the source


# ---- CURL -------------------------------------------------------------------------------

class CURL(RepresentationLearner):
    """CURL (Laskin et al. 2020): query = the online encoder on the anchor view, key = a
    momentum copy of it (EMA rate ``key_tau``, CURL's encoder tau 0.05) on the other view of
    the same state; bilinear W (CURL's uniform init). As CURL's code does, after the critic
    step its own Adam takes a step of encoder, critic trunk and W on the InfoNCE loss."""

    def __init__(self, agent: "Agent", key_tau: float = 0.05) -> None:
        dim = agent.config.feature_dim
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(agent.config.seed + 1)
            bilinear = nn.ParameterDict({"w": nn.Parameter(torch.rand(dim, dim))})
        nets = {"key_encoder": _frozen_copy(agent.encoder), "key_trunk": _frozen_copy(agent.critic.trunk),
                "bilinear": bilinear}
        super().__init__(agent, nets, [*agent.encoder.parameters(), *agent.critic.trunk.parameters(),
                                       bilinear["w"]])
        self.key_tau = key_tau
        self._online = [*agent.encoder.parameters(), *agent.critic.trunk.parameters()]
        self._key = [*self.nets["key_encoder"].parameters(), *self.nets["key_trunk"].parameters()]

    @property
    def w(self) -> torch.Tensor:
        return self.nets["bilinear"]["w"]

    def step(self, agent: "Agent", inputs: AuxInputs) -> dict[str, torch.Tensor]:
        b, k = inputs.obs.shape[:2]
        anchor, other = pick_views(b, k, agent.generator, agent.device)
        rows = torch.arange(b, device=agent.device)
        query = agent.features(agent.critic.trunk, agent.encode(inputs.obs[rows, anchor]))
        with torch.no_grad():
            conv = agent.encode(inputs.obs[rows, other], self.nets["key_encoder"])
            key = agent.features(self.nets["key_trunk"], conv)
        loss = curl_loss(query, key, self.w)
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        self.opt.step()
        with torch.no_grad():
            torch._foreach_lerp_(self._key, self._online, self.key_tau)  # private torch: see VIBRSAC.update_target
        return {"curl_loss": loss.detach()}


# ---- SPR --------------------------------------------------------------------------------

class SPR(RepresentationLearner):
    """SPR (Schwarzer et al. 2021): from the anchor view's latent z_t, a transition model
    T(z, a) rolls ``steps`` latents ahead along the batch's actions; prediction(projection
    (z_{t+j})) is matched by cosine to the target branch's projection of the *other*
    observer's view o_{t+j} (random-shifted, as SPR augments its targets). ``weight`` 2 on
    -sum_j cos equals SPR's code's 5 x the mean over steps of the normalized L2 loss
    (2 - 2 cos). The loss joins the critic's backward (SPR adds it to its RL loss); T and the
    heads have their own Adam.

    The target branch (conv stack, trunk, projection) is an EMA of the online one at rate
    ``target_tau``; SPR's setting with augmentation is rate 1 (its README: --momentum-tau 1.),
    i.e. the online networks under stop-gradient, which needs no copies."""

    def __init__(self, agent: "Agent", steps: int = 5, weight: float = 2.0, target_tau: float = 1.0) -> None:
        if not 0.0 < target_tau <= 1.0:
            raise ValueError(f"target_tau must be in (0, 1], not {target_tau}")
        cfg = agent.config
        dim, hidden = cfg.feature_dim, cfg.hidden_dim
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(cfg.seed + 1)
            # The predicted latent goes back through LayerNorm and tanh: it lives where the
            # encoder's outputs do (SPR renormalizes its transition model's outputs likewise).
            transition = nn.Sequential(nn.Linear(dim + agent.action_dim, hidden), nn.LayerNorm(hidden), nn.ReLU(),
                                       nn.Linear(hidden, dim), nn.LayerNorm(dim), nn.Tanh())
            projection = nn.Linear(dim, hidden)
            prediction = nn.Linear(hidden, hidden)
            for net in (transition, projection, prediction):
                net.apply(init_weights)
        nets = {"transition": transition, "projection": projection, "prediction": prediction}
        online = {"target_encoder": agent.encoder, "target_trunk": agent.critic.trunk, "target_projection": projection}
        if target_tau < 1.0:
            nets |= {name: _frozen_copy(net) for name, net in online.items()}
        super().__init__(agent, nets, [*transition.parameters(), *projection.parameters(), *prediction.parameters()])
        self.target = {name: self.nets[name] if name in self.nets else net for name, net in online.items()}
        self.future_steps = steps
        self.weight = weight
        self.target_tau = target_tau
        self._online = [p for net in online.values() for p in net.parameters()]
        self._target = [p for net in self.target.values() for p in net.parameters()] if target_tau < 1.0 else []

    def _sequence(self, agent: "Agent", batch: Mapping[str, torch.Tensor]) -> tuple[torch.Tensor, ...]:
        n, (b, k) = self.future_steps, batch["obs"].shape[:2]
        shapes = {"future_obs": (b, n, k, *agent.obs_shape), "future_action": (b, n, agent.action_dim),
                  "future_valid": (b, n)}
        for key, shape in shapes.items():
            if key not in batch or tuple(batch[key].shape) != shape:
                got = tuple(batch[key].shape) if key in batch else "missing"
                raise ValueError(f"spr needs batch[{key!r}] of shape {shape} (replay.sample(..., future={n})), "
                                 f"got {got}")
        return tuple(batch[key].to(agent.device, non_blocking=True) for key in shapes)

    def joint_loss(self, agent: "Agent", inputs: AuxInputs) -> torch.Tensor:
        future_obs, future_action, valid = self._sequence(agent, inputs.batch)
        b, n = future_action.shape[:2]
        anchor, other = pick_views(b, inputs.obs.shape[1], agent.generator, agent.device)
        rows = torch.arange(b, device=agent.device)
        # With the online networks as target branch, o_{t+1}'s features are the soft target's.
        reuse = int(inputs.next_conv is not None and self.target_tau == 1.0)
        with torch.no_grad():
            views = future_obs[rows, reuse:, other].flatten(0, 1)  # [B*(n-reuse), C, H, W], batch-major
            conv = agent.encode(random_shift(views, agent.config.aug_pad, agent.generator),
                                 self.target["target_encoder"])
            latent = agent.features(self.target["target_trunk"], conv).view(b, n - reuse, -1)
            if reuse:
                first = agent.features(self.target["target_trunk"], inputs.next_conv[rows, other])
                latent = torch.cat([first[:, None], latent], dim=1)
            targets = self.target["target_projection"](latent).transpose(0, 1)  # [n, B, P]
        z = inputs.features[anchor, rows]
        predictions = []
        for j in range(n):
            z = self.nets["transition"](torch.cat([z, future_action[:, j].float()], dim=-1))
            predictions.append(self.nets["prediction"](self.nets["projection"](z)))
        loss = spr_loss(torch.stack(predictions), targets, valid.t())
        self._last = loss.detach()
        self.opt.zero_grad(set_to_none=True)
        return self.weight * loss

    def step(self, agent: "Agent", inputs: AuxInputs) -> dict[str, torch.Tensor]:
        self.opt.step()
        if self._target:
            with torch.no_grad():
                torch._foreach_lerp_(self._target, self._online, self.target_tau)  # see VIBRSAC.update_target
        return {"spr_loss": self._last}


# ---- DBC --------------------------------------------------------------------------------

class GaussianDynamics(nn.Module):
    """DBC's probabilistic transition model: [z, a] -> linear, LayerNorm, ReLU -> the mean
    and the std (sigmoid, scaled into [min_sigma, max_sigma]) of the next latent."""

    def __init__(self, dim: int, action_dim: int, width: int = 512, min_sigma: float = 1e-4,
                 max_sigma: float = 10.0) -> None:
        super().__init__()
        self.body = nn.Sequential(nn.Linear(dim + action_dim, width), nn.LayerNorm(width), nn.ReLU())
        self.mu = nn.Linear(width, dim)
        self.sigma = nn.Linear(width, dim)
        self.min_sigma, self.max_sigma = min_sigma, max_sigma

    def forward(self, z: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = self.body(torch.cat([z, action], dim=-1))
        sigma = self.min_sigma + (self.max_sigma - self.min_sigma) * torch.sigmoid(self.sigma(h))
        return self.mu(h), sigma


class DBC(RepresentationLearner):
    """DBC (Zhang et al. 2021): the bisimulation loss on pairs (the anchor view of state i,
    the other observer's view of state j = a permutation of i), the Gaussian dynamics model's
    NLL of the anchor view's next latent (online encoder, stop-gradient), and a reward model
    on a sample of the predicted next latent; ``bisim_coef`` 0.5 as in DBC. The three join the
    critic's backward; the dynamics and reward models have their own Adam."""

    def __init__(self, agent: "Agent", bisim_coef: float = 0.5, width: int = 512) -> None:
        dim = agent.config.feature_dim
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(agent.config.seed + 1)
            dynamics = GaussianDynamics(dim, agent.action_dim, width)
            reward = nn.Sequential(nn.Linear(dim, width), nn.LayerNorm(width), nn.ReLU(), nn.Linear(width, 1))
            for net in (dynamics, reward):
                net.apply(init_weights)
        super().__init__(agent, {"dynamics": dynamics, "reward": reward},
                         [*dynamics.parameters(), *reward.parameters()])
        self.bisim_coef = bisim_coef

    def joint_loss(self, agent: "Agent", inputs: AuxInputs) -> torch.Tensor:
        k, b = inputs.features.shape[:2]
        anchor, other = pick_views(b, k, agent.generator, agent.device)
        rows = torch.arange(b, device=agent.device)
        perm = torch.randperm(b, device=agent.device, generator=agent.generator)
        z_i, z_j = inputs.features[anchor, rows], inputs.features[other, perm]
        action, reward = inputs.action, inputs.reward
        dynamics = self.nets["dynamics"]
        with torch.no_grad():
            mu, sigma = dynamics(torch.cat([z_i, z_j]), torch.cat([action, action[perm]]))
        bisim = bisimulation_loss(z_i, z_j, reward, reward[perm], mu[:b], sigma[:b], mu[b:], sigma[b:],
                                  agent.config.gamma)
        with torch.no_grad():  # the soft target's pass when it read the online stack
            next_conv = (agent.encode(inputs.next_obs[rows, anchor]) if inputs.next_conv is None
                         else inputs.next_conv[rows, anchor])
            next_z = agent.features(agent.critic.trunk, next_conv)
        mu, sigma = dynamics(z_i, action)
        transition = gaussian_nll(mu, sigma, next_z)
        noise = torch.randn(mu.shape, device=agent.device, generator=agent.generator)
        reward_loss = F.mse_loss(self.nets["reward"](mu + sigma * noise).squeeze(-1), reward)
        self._last = {"bisim_loss": bisim.detach(), "transition_loss": transition.detach(),
                      "reward_loss": reward_loss.detach()}
        self.opt.zero_grad(set_to_none=True)
        return self.bisim_coef * bisim + transition + reward_loss

    def step(self, agent: "Agent", inputs: AuxInputs) -> dict[str, torch.Tensor]:
        self.opt.step()
        return self._last
