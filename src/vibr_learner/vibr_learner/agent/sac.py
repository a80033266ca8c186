"""VIBR-SAC: SAC on pixels (DrQ-v2 layout) whose critic is trained on all K^2 pairs of
views by one of the objectives of `agent.objectives`.

One update, in order:
1. random-shift every view of obs and next_obs (its own shift each);
2. next_obs -> conv features once, under no_grad, shared by the actor (a' ~ pi) and the
   target critic: y^l = r + gamma * d * (min Q_target(o'^l, a') - alpha log pi(a'|o'^l));
   the conv stack is the online one, or its EMA copy with ``target_encoder`` (DrQ);
3. obs (all B*K views in one call) -> conv -> critic -> Q [2, K, B]; the objective turns
   (Q, y, features) into the critic loss, which also trains the conv stack;
4. the actor works on the detached conv features of step 3 and the updated critic;
5. temperature, then the EMA of the critic (trunk and heads, and the conv stack with
   ``target_encoder``) into the target critic.

`update` calls `augment` (1), `update_critic` (2, 3), `update_actor` (4), `update_temperature`
and `update_target` (5); each phase is named for the PyTorch profiler (``vibr::<phase>``).
"""

from __future__ import annotations

import contextlib
import copy
import math
import warnings
from dataclasses import dataclass
from typing import Any, Iterator, Mapping

import numpy as np
import torch

from vibr_learner.agent.allocator import keep_freed_memory
from vibr_learner.agent.augment import random_shift
from vibr_learner.agent.config import AgentConfig
from vibr_learner.agent.networks import Actor, Critic, Encoder, adam, sample_action
from vibr_learner.agent.objectives import CriticTerms, get_objective, residual_terms
from vibr_learner.agent.representation import AuxInputs


@dataclass(frozen=True)
class Views:
    """One augmented batch on the device: obs and next_obs [B*K, C, H, W] (view-major within
    each transition, the conv stack's dtype and memory format), action [B, A], reward and
    discount [B], the temperature alpha (detached) that this update uses, and the batch as
    sampled (for keys beyond these, such as SPR's sequences)."""

    obs: torch.Tensor
    next_obs: torch.Tensor
    action: torch.Tensor
    reward: torch.Tensor
    discount: torch.Tensor
    batch_size: int
    num_views: int
    alpha: torch.Tensor
    batch: Mapping[str, torch.Tensor]
    copies: int = 1  # augmented copies of the sampled batch, copy-major: batch_size is copies x B


def default_device() -> torch.device:
    """CUDA when present, else the CPU."""
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


class VIBRSAC:
    """The agent: networks, optimizers, temperature, and its own random generator."""

    def __init__(self, obs_shape: tuple[int, int, int] = (9, 84, 84), action_dim: int | None = None,
                 num_views: int = 2, config: AgentConfig | None = None,
                 device: str | torch.device | None = None) -> None:
        if action_dim is None or action_dim < 1:
            raise ValueError(f"action_dim must be a positive int, not {action_dim!r}")
        self.config = (config if config is not None else AgentConfig()).for_task(None)  # beta < 0: the default
        self.objective = get_objective(self.config.algo)
        if num_views < self.objective.min_views:
            raise ValueError(f"algo {self.config.algo!r} needs at least {self.objective.min_views} "
                             f"views, got num_views={num_views}")
        self.obs_shape = tuple(obs_shape)
        self.action_dim = int(action_dim)
        self.num_views = int(num_views)
        self.device = torch.device(device) if device is not None else default_device()
        if self.device.type == "cpu":
            keep_freed_memory()
            # torch's private oneDNN query (no public one says whether oneDNN's bf16 kernels run)
            if self.config.precision == "bf16" and not torch.ops.mkldnn._is_mkldnn_bf16_supported():
                capability = torch.backends.cpu.get_cpu_capability()
                warnings.warn(f"precision bf16 on a CPU without native bf16 ({capability}, "
                              "no AVX512-BF16/AMX): its convs run on generic kernels, an update 3-5x slower than "
                              "in fp32 (benchmarks/update_speed.py); use precision fp32 here", RuntimeWarning,
                              stacklevel=2)
        cfg = self.config

        with torch.random.fork_rng(devices=[]):  # seeded init, global RNG untouched
            torch.manual_seed(cfg.seed)
            self.encoder = Encoder(self.obs_shape, cfg.num_filters)
            repr_dim = self.encoder.repr_dim
            self.actor = Actor(repr_dim, self.action_dim, cfg.feature_dim, cfg.hidden_dim,
                               cfg.log_std_min, cfg.log_std_max)
            self.critic = Critic(repr_dim, self.action_dim, cfg.feature_dim, cfg.hidden_dim)
        self.critic_target = copy.deepcopy(self.critic)
        # DrQ's target critic has its own, lagging conv stack, so that the targets do not move
        # with every encoder step; DrQ-v2 (and the paper) read the online stack. docs/results.md
        # compares the two on cartpole_swingup.
        self.encoder_target = copy.deepcopy(self.encoder) if cfg.target_encoder else None
        memory_format = torch.channels_last if cfg.channels_last else torch.contiguous_format
        for net in (self.encoder, self.encoder_target):
            if net is not None:
                net.to(self.device, memory_format=memory_format)
        for net in (self.actor, self.critic, self.critic_target):
            net.to(self.device)
        # (target, online) parameter lists of the EMA, built once for the update's hot path.
        pairs = [(self.critic_target, self.critic)]
        if self.encoder_target is not None:
            pairs.append((self.encoder_target, self.encoder))
        self._ema_target = [p for target, _ in pairs for p in target.parameters()]
        self._ema_online = [p for _, online in pairs for p in online.parameters()]
        for p in self._ema_target:
            p.requires_grad_(False)
        self.log_alpha = torch.tensor(math.log(cfg.init_temperature), device=self.device, requires_grad=True)
        self.target_entropy = float(cfg.target_entropy if cfg.target_entropy is not None else -self.action_dim)

        self._critic_params = [*self.encoder.parameters(), *self.critic.parameters()]
        self.critic_opt = adam(self._critic_params, cfg.lr, self.device)
        self.actor_opt = adam(self.actor.parameters(), cfg.lr, self.device)
        self.alpha_opt = adam([self.log_alpha], cfg.lr, self.device)
        self.generator = torch.Generator(device=self.device)
        self.generator.manual_seed(cfg.seed)
        self.update_count = 0
        self._critic_heads = [*self.critic.q1.parameters(), *self.critic.q2.parameters()]
        self.synchronize_phases = False  # see _phase
        # A representation baseline's learner (CURL, SPR, DBC): its own networks and Adam.
        make = self.objective.representation
        self.representation = make(self) if make is not None else None
        if self.representation is not None and self.config.aug_copies > 1:
            raise ValueError(f"aug_copies > 1 (DrQ's averaging over shifts) is for the critic objectives; "
                             f"{self.config.algo} learns its representation from one shift per view")
        self.future_steps = self.representation.future_steps if self.representation is not None else 0

    # ---- helpers ---------------------------------------------------------------------

    def _autocast(self) -> contextlib.AbstractContextManager:
        if self.config.precision == "bf16":
            return torch.autocast(self.device.type, dtype=torch.bfloat16)
        return contextlib.nullcontext()

    @contextlib.contextmanager
    def _phase(self, name: str) -> Iterator[None]:
        """Names a phase of the update for the PyTorch profiler (``vibr::<name>``). With
        ``synchronize_phases`` each phase ends by waiting for the device, so that on CUDA a
        phase's wall time is its kernels' time (the benchmark's per-phase table)."""
        with torch.profiler.record_function(f"vibr::{name}"):
            yield
            if self.synchronize_phases and self.device.type == "cuda":
                torch.cuda.synchronize(self.device)

    def _conv_input(self, images: torch.Tensor) -> torch.Tensor:
        """uint8 pixels -> the conv stack's input dtype (bf16 holds the raw pixel values
        exactly) and memory format, in one copy."""
        dtype = torch.bfloat16 if self.config.precision == "bf16" else torch.float32
        memory_format = torch.channels_last if self.config.channels_last else torch.contiguous_format
        return images.to(dtype, memory_format=memory_format)

    def encode(self, images: torch.Tensor, encoder: Encoder | None = None) -> torch.Tensor:
        """Pixels (uint8, or already `_conv_input`) -> conv features of `encoder` (the online
        one by default; bf16 under bf16)."""
        with self._autocast():
            return (self.encoder if encoder is None else encoder)(self._conv_input(images))

    def features(self, trunk: torch.nn.Module, conv: torch.Tensor) -> torch.Tensor:
        """A trunk's fp32 features. Under bf16 only the convs and the trunk's linear (nearly
        all of an update's arithmetic) run in bf16; heads, Q values and log-probs stay fp32,
        since a bf16 Q of ~200 is rounded to 1.0, coarser than the TD errors to be learnt."""
        with self._autocast():
            return trunk(conv).float()

    def q_values(self, critic: Critic, conv: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """``critic``'s Q values [2, N] of conv features [N, D] and actions [N, A]."""
        return critic.heads(self.features(critic.trunk, conv), action)

    def sample(self, conv: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """An action drawn from the policy on conv features (the agent's generator), and its log-prob."""
        mu, log_std = self.actor.distribution(self.features(self.actor.trunk, conv))
        noise = torch.randn(mu.shape, device=self.device, generator=self.generator, dtype=mu.dtype)
        return sample_action(mu, log_std, noise)

    def _stacks(self, stacks: np.ndarray | torch.Tensor) -> torch.Tensor:
        obs = torch.as_tensor(stacks, device=self.device)
        if obs.dtype != torch.uint8 or obs.dim() != 4 or tuple(obs.shape[1:]) != self.obs_shape:
            raise ValueError(f"stacks must be [V, {', '.join(map(str, self.obs_shape))}] uint8, "
                             f"got {tuple(obs.shape)} {obs.dtype}")
        return obs

    # ---- acting ----------------------------------------------------------------------

    @torch.no_grad()
    def act(self, stacks: np.ndarray | torch.Tensor, explore: bool) -> np.ndarray:
        """The action for one observation, its V views ``[V, C, H, W]``: see ``act_batch``."""
        return self.act_batch(self._stacks(stacks)[None], explore)[0]

    @torch.no_grad()
    def act_batch(self, stacks: np.ndarray | torch.Tensor, explore: bool) -> np.ndarray:
        """Actions for N observations ``[N, V, C, H, W]`` uint8 in one forward pass -> ``[N, A]``
        in [-1, 1]. Exploring: per observation one sampled candidate per view, the one with the
        highest mean min-Q over that observation's views kept, so the views act as an ensemble.
        Not exploring: the deterministic action of view 0, what the single-camera policy does."""
        obs = torch.as_tensor(stacks, device=self.device)
        if obs.dim() != 5:
            raise ValueError(f"stacks must be [N, V, {', '.join(map(str, self.obs_shape))}], got {tuple(obs.shape)}")
        n, v = obs.shape[:2]
        flat = self._stacks(obs.reshape(n * v, *obs.shape[2:]))  # view-major within each observation
        if not explore:
            conv = self.encode(flat.view(n, v, *flat.shape[1:])[:, 0])
            mu, _ = self.actor.distribution(self.features(self.actor.trunk, conv))
            return torch.tanh(mu).cpu().numpy()
        conv = self.encode(flat)
        candidates, _ = self.sample(conv)  # [N*V, A]
        if v == 1:
            return candidates.cpu().numpy()
        candidates = candidates.view(n, v, -1)
        score = self.critic.mean_min_q(self.features(self.critic.trunk, conv).view(n, v, -1), candidates)
        return candidates[torch.arange(n), score.argmax(dim=1)].cpu().numpy()

    @torch.no_grad()
    def inspect_views(self, stacks: np.ndarray | torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
        """What each of V views of one state makes of it: the deterministic action of each
        view ``[V, A]``, and each view's min-Q ``[V]`` of view 0's action (so the Q values
        differ only by what the critic sees)."""
        conv = self.encode(self._stacks(stacks))
        mu, _ = self.actor.distribution(self.features(self.actor.trunk, conv))
        actions = torch.tanh(mu)
        q = self.q_values(self.critic, conv, actions[:1].expand_as(actions)).min(dim=0).values
        return actions.cpu().numpy(), q.cpu().numpy()

    # ---- learning --------------------------------------------------------------------

    def _check_batch(self, batch: Mapping[str, torch.Tensor]) -> None:
        obs = batch["obs"]
        expected = (self.num_views, *self.obs_shape)
        for key in ("obs", "next_obs"):
            t = batch[key]
            if t.dtype != torch.uint8 or t.dim() != 5 or tuple(t.shape[1:]) != expected:
                raise ValueError(f"batch[{key!r}] must be [B, {', '.join(map(str, expected))}] uint8, "
                                 f"got {tuple(t.shape)} {t.dtype}")
        b = obs.shape[0]
        shapes = {"action": (b, self.action_dim), "reward": (b,), "discount": (b,)}
        for key, shape in shapes.items():
            if tuple(batch[key].shape) != shape:
                raise ValueError(f"batch[{key!r}] must have shape {shape}, got {tuple(batch[key].shape)}")

    @torch.no_grad()
    def soft_target(self, next_obs: torch.Tensor, reward: torch.Tensor, discount: torch.Tensor,
                    alpha: torch.Tensor, next_conv: torch.Tensor | None = None) -> torch.Tensor:
        """y^l = r + gamma * d * (min Q_target(o'^l, a') - alpha log pi(a'|o'^l)), a' ~ pi(o'^l).

        next_obs: [B*K, C, H, W] (view-major within each transition), reward and discount [B]
        -> [B, K]. One conv pass serves the actor's sample and the target critic: with
        ``target_encoder`` both read the lagging stack (DrQ's actor reads the online one, at
        the cost of a second pass; the two differ by the EMA's lag only). ``next_conv``: that
        pass, when the caller has made it."""
        b = reward.shape[0]
        if next_conv is None:
            next_conv = self.encode(next_obs, self.encoder_target)
        next_action, next_log_prob = self.sample(next_conv)
        next_q = self.q_values(self.critic_target, next_conv, next_action).min(dim=0).values
        soft_value = next_q - alpha * next_log_prob.squeeze(-1)
        return reward[:, None] + self.config.gamma * discount[:, None] * soft_value.view(b, -1)

    def update(self, batch: Mapping[str, torch.Tensor]) -> dict[str, float]:
        """One gradient step of critic (and encoder), actor and temperature; then the EMA."""
        return self.update_views(self.augment(batch))

    def update_views(self, views: Views) -> dict[str, float]:
        """`update` on a batch already on the device (what `augment` makes of a sampled one)."""
        metrics, conv = self.update_critic(views)
        conv = conv[: views.batch_size // views.copies * views.num_views]  # the actor sees the first copy, as DrQ's
        actor_metrics, log_prob = self.update_actor(conv, views.alpha)
        metrics |= actor_metrics
        metrics |= self.update_temperature(log_prob)
        self.update_target()
        self.update_count += 1
        with self._phase("metrics"):  # one device-to-host copy for all of them
            return dict(zip(metrics, torch.stack(list(metrics.values())).tolist()))

    def augment(self, batch: Mapping[str, torch.Tensor]) -> Views:
        """The batch on the device, every image of obs and next_obs with its own random shift,
        converted to the conv stack's dtype and memory format. With ``aug_copies`` n > 1 the
        batch is there n times (copy-major), each copy with shifts of its own."""
        self._check_batch(batch)
        with self._phase("augment"):
            dev, n = self.device, self.config.aug_copies
            b, k = batch["obs"].shape[:2]

            def copies(key: str, dtype: torch.dtype | None = None) -> torch.Tensor:
                t = batch[key].to(dev, dtype, non_blocking=True)
                return t if n == 1 else t.repeat(n, *([1] * (t.dim() - 1)))

            shifted = [random_shift(copies(key).flatten(0, 1), self.config.aug_pad, self.generator)
                       for key in ("obs", "next_obs")]
            obs, next_obs = (self._conv_input(images) for images in shifted)
            return Views(obs=obs, next_obs=next_obs, action=copies("action", torch.float32),
                         reward=copies("reward", torch.float32), discount=copies("discount", torch.float32),
                         batch_size=n * b, num_views=k, alpha=self.log_alpha.detach().exp(), batch=batch,
                         copies=n)

    def update_critic(self, views: Views) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
        """One Adam step of the conv stack and the critic on the objective's loss (plus the
        auxiliary loss, if any). Returns the metrics and the (detached) conv features of obs,
        which the actor reuses.

        The backward runs in two stages, critic then conv stack, through a detached copy of the
        conv features that collects their gradient (the same gradient as one backward)."""
        cfg = self.config
        b, k = views.batch_size, views.num_views
        with self._phase("target"), torch.no_grad():
            next_conv = self.encode(views.next_obs, self.encoder_target)
            target = self.soft_target(views.next_obs, views.reward, views.discount, views.alpha, next_conv)
            if views.copies > 1:  # DrQ: each view's target is the mean over its K shifted next views
                target = target.view(views.copies, -1, k).mean(dim=0).repeat(views.copies, 1)
        with self._phase("encoder_forward"):
            conv = self.encode(views.obs)
        with self._phase("critic_forward"):
            conv_leaf = conv.detach().requires_grad_()
            features = self.features(self.critic.trunk, conv_leaf)
            q = self.critic.heads(features, views.action.repeat_interleave(k, dim=0))
            terms = CriticTerms(
                q=q.view(2, b, k).transpose(1, 2),  # [2, K, B]
                target=target.t(),  # [K, B]
                features=features.view(b, k, -1).transpose(0, 1),  # [K, B, D]
            )
            critic_loss = self.objective.loss(terms, cfg.beta, cfg.fm_weight)
            auxiliary = self.auxiliary_loss(views, conv_leaf)
            if self.representation is not None:  # a baseline's loss joins the critic's backward
                aux = AuxInputs.of(views, terms.features, None if self.encoder_target else next_conv)
                joint = self.representation.joint_loss(self, aux)
                if joint is not None:
                    auxiliary = joint if auxiliary is None else auxiliary + joint
            loss = critic_loss if auxiliary is None else critic_loss + auxiliary
        self.critic_opt.zero_grad(set_to_none=True)
        with self._phase("critic_backward"):
            loss.backward()
        with self._phase("encoder_backward"):
            conv.backward(conv_leaf.grad)
        with self._phase("optimizer"):
            # The norm before clipping (logged either way): a spike of it is what precedes an
            # encoder whose activations blow up and a critic whose ReLUs die (docs/results.md).
            grad_norm = torch.nn.utils.clip_grad_norm_(self._critic_params, cfg.critic_grad_clip or math.inf,
                                                       foreach=True)
            self.critic_opt.step()
        metrics = {"critic_loss": critic_loss.detach(), "critic_grad_norm": grad_norm,
                   "q_mean": terms.q.detach().mean(), "target_mean": target.mean(),
                   **residual_terms(terms)}
        if self.representation is not None:
            with self._phase("representation"):
                metrics |= self.representation.step(self, aux)
        if auxiliary is not None:
            metrics["auxiliary_loss"] = auxiliary.detach()
        return metrics, conv.detach()

    def auxiliary_loss(self, views: Views, conv: torch.Tensor) -> torch.Tensor | None:
        """A representation loss added to the critic's, trained with it (None: none).

        views: the augmented batch (obs and next_obs [B*K, C, H, W], view-major within each
        transition); conv: the online conv features of views.obs [B*K, repr_dim], whose
        gradient reaches the conv stack. A subclass returns its scalar loss here; its own
        modules need their own optimizer, or a parameter group of ``critic_opt``."""
        return None

    def update_actor(self, conv: torch.Tensor, alpha: torch.Tensor) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
        """One Adam step of the actor on detached conv features, against the updated critic.
        Returns the metrics and the policy's (detached) log-probabilities, for the temperature."""
        # The critic's trunk runs without grad and its heads are frozen, so only the action
        # carries gradient.
        with self._phase("actor"):
            for p in self._critic_heads:
                p.requires_grad_(False)
            policy_action, log_prob = self.sample(conv)
            with torch.no_grad():
                critic_features = self.features(self.critic.trunk, conv)
            policy_q = self.critic.heads(critic_features, policy_action).min(dim=0).values
            log_prob = log_prob.squeeze(-1)
            actor_loss = (alpha * log_prob - policy_q).mean()
            self.actor_opt.zero_grad(set_to_none=True)
            actor_loss.backward()
            for p in self._critic_heads:
                p.requires_grad_(True)
        with self._phase("optimizer"):
            self.actor_opt.step()
        log_prob = log_prob.detach()
        return {"actor_loss": actor_loss.detach(), "alpha": alpha, "entropy": -log_prob.mean()}, log_prob

    def update_temperature(self, log_prob: torch.Tensor) -> dict[str, torch.Tensor]:
        """One Adam step of log alpha towards the target entropy."""
        with self._phase("temperature"):
            alpha_loss = (self.log_alpha.exp() * (-log_prob - self.target_entropy)).mean()
            self.alpha_opt.zero_grad(set_to_none=True)
            alpha_loss.backward()
        with self._phase("optimizer"):
            self.alpha_opt.step()
        return {"alpha_loss": alpha_loss.detach()}

    @torch.no_grad()
    def update_target(self) -> None:
        """The EMA of the critic (and of the conv stack with ``target_encoder``) into its target."""
        with self._phase("ema"):
            # torch._foreach_lerp_: one multi-tensor kernel (as torch.optim's foreach paths use); torch
            # has no public one, and a loop of Tensor.lerp_ launches one kernel per parameter.
            torch._foreach_lerp_(self._ema_target, self._ema_online, self.config.tau)

    # ---- state -----------------------------------------------------------------------

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to resume: networks, optimizers, temperature, counter, generator, config."""
        return {
            "obs_shape": list(self.obs_shape),
            "action_dim": self.action_dim,
            "num_views": self.num_views,
            "config": self.config.to_dict(),
            "encoder": self.encoder.state_dict(),
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict(),
            "critic_target": self.critic_target.state_dict(),
            **({"encoder_target": self.encoder_target.state_dict()} if self.encoder_target is not None else {}),
            **({"representation": self.representation.state_dict()} if self.representation is not None else {}),
            "log_alpha": self.log_alpha.detach().cpu().clone(),
            "critic_opt": self.critic_opt.state_dict(),
            "actor_opt": self.actor_opt.state_dict(),
            "alpha_opt": self.alpha_opt.state_dict(),
            "update_count": self.update_count,
            "generator": self.generator.get_state(),
            "generator_device": self.device.type,
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restores a state_dict() of an agent with the same shapes."""
        mine = (list(self.obs_shape), self.action_dim, self.num_views)
        theirs = (list(state["obs_shape"]), state["action_dim"], state["num_views"])
        if mine != theirs:
            raise ValueError(f"state is for (obs_shape, action_dim, num_views)={theirs}, this agent is {mine}")
        self.encoder.load_state_dict(state["encoder"])
        self.actor.load_state_dict(state["actor"])
        self.critic.load_state_dict(state["critic"])
        self.critic_target.load_state_dict(state["critic_target"])
        if self.encoder_target is not None:
            if "encoder_target" not in state:
                raise ValueError("state has no encoder_target, this agent has one (config.target_encoder)")
            self.encoder_target.load_state_dict(state["encoder_target"])
        if self.representation is not None:
            if "representation" not in state:
                raise ValueError(f"state has no representation learner, this agent ({self.config.algo}) has one")
            self.representation.load_state_dict(state["representation"])
        with torch.no_grad():
            self.log_alpha.copy_(state["log_alpha"])
        # Optimizer.load_state_dict keeps the given tensors when dtype and device match;
        # copy them so that this agent never shares Adam moments with the state's source.
        self.critic_opt.load_state_dict(copy.deepcopy(state["critic_opt"]))
        self.actor_opt.load_state_dict(copy.deepcopy(state["actor_opt"]))
        self.alpha_opt.load_state_dict(copy.deepcopy(state["alpha_opt"]))
        self.update_count = int(state["update_count"])
        if state.get("generator_device", "cpu") == self.device.type:
            self.generator.set_state(state["generator"])
        else:  # CPU and CUDA generators have different states: continue on a derived seed
            self.generator.manual_seed(self.config.seed + self.update_count)

    @classmethod
    def from_state_dict(cls, state: Mapping[str, Any], device: str | torch.device | None = None) -> "VIBRSAC":
        """Rebuilds an agent (config included) from a state_dict()."""
        agent = cls(tuple(state["obs_shape"]), state["action_dim"], state["num_views"],
                    AgentConfig.from_dict(state["config"]), device)
        agent.load_state_dict(state)
        return agent
