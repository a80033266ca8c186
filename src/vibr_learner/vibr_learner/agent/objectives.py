"""Critic objectives of VIBR and its baselines, as small pure functions on tensors.

They take per-view Q values and per-view soft targets and know nothing about the encoder,
so they serve the conv agent and any low-dimensional multi-view experiment alike.

Shapes: `q` is [H, K, B] (H Q heads, K views, batch B), `target` is [K, B] (the soft target
from each view's next observation), `features` is [K, B, D] (per-view encoder outputs).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import torch

from vibr_learner.agent.representation import CURL, DBC, SPR, RepresentationLearner


def pairwise_residuals(q: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """L_BR(k, l) = mean over the batch of (Q(o^k, a) - y^l)^2.

    q: [..., K, B], target: [K, B] -> [..., K, K] (row k: the view Q sees, column l: the
    view the target comes from).
    """
    if q.shape[-2:] != target.shape:
        raise ValueError(f"q [..., K, B] {tuple(q.shape)} and target [K, B] {tuple(target.shape)} disagree")
    diff = q.unsqueeze(-2) - target.unsqueeze(0)  # [..., K, K, B]
    return diff.pow(2).mean(dim=-1)


def vibr_loss(residuals: torch.Tensor, beta: float) -> torch.Tensor:
    """mean of the K^2 residuals + beta * their population variance (V-REx); summed over any
    leading dims (one VIBR loss per Q head, as SAC sums the two heads' losses)."""
    flat = residuals.flatten(-2)
    mean = flat.mean(dim=-1)
    variance = (flat - mean.unsqueeze(-1)).pow(2).mean(dim=-1)
    return (mean + beta * variance).sum()


def minmax_loss(residuals: torch.Tensor) -> torch.Tensor:
    """The worst pair's residual, per Q head, summed over heads."""
    return residuals.flatten(-2).max(dim=-1).values.sum()


def drq_loss(q: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """The DrQ baseline fed with K views: each view's Q regressed onto the target from the same
    view's next observation, averaged over the views (the diagonal L_BR(k, k) of the residual
    matrix; no cross-view term). Summed over Q heads.

    Averaging the targets over the views instead would not be a different baseline: since
    mean_l (Q_k - y_l)^2 = (Q_k - mean_l y_l)^2 + var_l y_l with detached targets, it has exactly
    erm's gradient."""
    if q.shape[-2:] != target.shape:
        raise ValueError(f"q [..., K, B] {tuple(q.shape)} and target [K, B] {tuple(target.shape)} disagree")
    return (q - target).pow(2).mean(dim=(-2, -1)).sum()


def feature_matching_loss(features: torch.Tensor) -> torch.Tensor:
    """FM: ||phi(x^k(s)) - phi(x^l(s))||^2, averaged over the batch and all view pairs k < l."""
    num_views = features.shape[0]
    if num_views < 2:
        raise ValueError("feature matching needs at least two views of each state")
    first, second = torch.triu_indices(num_views, num_views, offset=1, device=features.device)
    return (features[first] - features[second]).pow(2).sum(dim=-1).mean()


@dataclass(frozen=True)
class CriticTerms:
    """What the agent hands an objective: per-view Q [H, K, B], targets [K, B], features [K, B, D]."""

    q: torch.Tensor
    target: torch.Tensor
    features: torch.Tensor


def residual_terms(terms: CriticTerms) -> dict[str, torch.Tensor]:
    """The two terms of VIBR's loss, apart and detached, for the log of any objective: the mean
    of the K^2 residuals and their population variance, each summed over the Q heads (so vibr's
    loss is ``residual_mean + beta * residual_var``). The beta study weighs the variance term
    against the mean along training; erm's and drq's show how large it is unpenalized."""
    flat = pairwise_residuals(terms.q.detach(), terms.target.detach()).flatten(-2)
    return {"residual_mean": flat.mean(dim=-1).sum(), "residual_var": flat.var(dim=-1, unbiased=False).sum()}


@dataclass(frozen=True)
class Objective:
    """A critic objective by name: the loss on CriticTerms, given beta and the aux-loss weight;
    ``representation``: the auxiliary learner a baseline adds (built from the agent)."""

    name: str
    loss: Callable[[CriticTerms, float, float], torch.Tensor]
    min_views: int = 1
    representation: Callable[..., RepresentationLearner] | None = None


def _drq(t: CriticTerms, beta: float, w: float) -> torch.Tensor:
    return drq_loss(t.q, t.target)


OBJECTIVES: dict[str, Objective] = {
    "vibr": Objective("vibr", lambda t, beta, w: vibr_loss(pairwise_residuals(t.q, t.target), beta)),
    "erm": Objective("erm", lambda t, beta, w: vibr_loss(pairwise_residuals(t.q, t.target), 0.0)),
    "minmax": Objective("minmax", lambda t, beta, w: minmax_loss(pairwise_residuals(t.q, t.target))),
    "drq": Objective("drq", _drq),
    # Representation baselines add an auxiliary loss to the DrQ critic loss (the diagonal).
    "fm": Objective("fm", lambda t, beta, w: drq_loss(t.q, t.target) + w * feature_matching_loss(t.features),
                    min_views=2),
    "curl": Objective("curl", _drq, min_views=2, representation=CURL),
    "spr": Objective("spr", _drq, min_views=2, representation=SPR),
    "dbc": Objective("dbc", _drq, min_views=2, representation=DBC),
}


def get_objective(name: str) -> Objective:
    """The objective called `name`, or a ValueError that lists what is supported."""
    if name in OBJECTIVES:
        return OBJECTIVES[name]
    raise ValueError(f"unknown algo {name!r}; supported: {', '.join(OBJECTIVES)}")
