"""Critic objectives on examples small enough to compute by hand."""

import pytest
import torch
import torch.nn.functional as F

from vibr_learner.agent.objectives import (
    OBJECTIVES, CriticTerms, drq_loss, feature_matching_loss, get_objective, minmax_loss,
    pairwise_residuals, vibr_loss,
)

# K = 2 views, batch 2, one Q head.
Q = torch.tensor([[[1.0, 2.0], [3.0, 4.0]]])  # [H=1, K, B]
Y = torch.tensor([[0.0, 1.0], [2.0, 2.0]])  # [K, B]
# L(k, l) = mean_b (Q[k, b] - Y[l, b])^2
RESIDUALS = torch.tensor([[[1.0, 0.5], [9.0, 2.5]]])
MEAN = 3.25
VARIANCE = ((1 - MEAN) ** 2 + (0.5 - MEAN) ** 2 + (9 - MEAN) ** 2 + (2.5 - MEAN) ** 2) / 4  # 11.5625


def test_pairwise_residuals_by_hand():
    # (1-0)^2,(2-1)^2 -> 1 ; (1-2)^2,(2-2)^2 -> 0.5 ; (3-0)^2,(4-1)^2 -> 9 ; (3-2)^2,(4-2)^2 -> 2.5
    assert torch.allclose(pairwise_residuals(Q, Y), RESIDUALS)


def test_vibr_loss_is_mean_plus_beta_population_variance():
    assert VARIANCE == pytest.approx(11.5625)
    assert vibr_loss(RESIDUALS, beta=1.0).item() == pytest.approx(MEAN + VARIANCE)
    assert vibr_loss(RESIDUALS, beta=5.0).item() == pytest.approx(MEAN + 5 * VARIANCE)


def test_beta_zero_is_the_plain_mean_and_erm():
    assert vibr_loss(RESIDUALS, beta=0.0).item() == pytest.approx(MEAN)
    terms = CriticTerms(Q, Y, torch.zeros(2, 2, 3))
    assert get_objective("erm").loss(terms, 7.0, 0.0).item() == pytest.approx(MEAN)


def test_minmax_is_the_worst_pair():
    assert minmax_loss(RESIDUALS).item() == pytest.approx(9.0)
    terms = CriticTerms(Q, Y, torch.zeros(2, 2, 3))
    assert get_objective("minmax").loss(terms, 1.0, 0.0).item() == pytest.approx(9.0)


def test_drq_is_the_mean_of_each_views_own_residual():
    # the diagonal of RESIDUALS: L(0, 0) = 1, L(1, 1) = 2.5
    assert drq_loss(Q, Y).item() == pytest.approx((1.0 + 2.5) / 2)
    terms = CriticTerms(Q, Y, torch.zeros(2, 2, 3))
    assert get_objective("drq").loss(terms, 7.0, 0.0).item() == pytest.approx(1.75)


def _gradient(name: str, q: torch.Tensor, y: torch.Tensor, beta: float = 1.0) -> torch.Tensor:
    q = q.clone().requires_grad_(True)
    loss = get_objective(name).loss(CriticTerms(q, y, torch.zeros(q.shape[1], q.shape[2], 3)), beta, 0.0)
    (grad,) = torch.autograd.grad(loss, q)
    return grad


def test_drq_and_erm_have_different_gradients_when_the_views_targets_differ():
    """The property that separates the two baselines: erm's gradient is that of regressing every
    view onto the view-averaged target (all K^2 pairs), drq's that of each view's own target."""
    torch.manual_seed(3)
    q = torch.randn(2, 3, 16)  # [H, K, B]
    y = torch.randn(3, 16)     # per-view targets that differ
    erm, drq = _gradient("erm", q, y), _gradient("drq", q, y)
    assert (erm - drq).abs().max() > 1e-2
    # erm = all-pairs mean = every view regressed onto the mean target (the constant var_l y drops out)
    averaged = q.clone().requires_grad_(True)
    (onto_mean,) = torch.autograd.grad((averaged - y.mean(0)).pow(2).mean(dim=(-2, -1)).sum(), averaged)
    assert torch.allclose(erm, onto_mean, atol=1e-6)
    # drq = each view onto its own target
    own = q.clone().requires_grad_(True)
    (onto_own,) = torch.autograd.grad((own - y).pow(2).mean(dim=(-2, -1)).sum(), own)
    assert torch.allclose(drq, onto_own, atol=1e-6)
    # with identical targets across views the two coincide (the cross terms carry nothing new)
    same = y[:1].expand(3, 16)
    assert torch.allclose(_gradient("erm", q, same), _gradient("drq", q, same), atol=1e-6)


def test_every_objective_has_its_own_gradient_and_beta_moves_vibrs():
    torch.manual_seed(4)
    q = torch.randn(2, 2, 16)
    y = torch.randn(2, 16)
    grads = {name: _gradient(name, q, y) for name in ("vibr", "erm", "drq", "minmax")}
    names = list(grads)
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            assert (grads[a] - grads[b]).abs().max() > 1e-3, (a, b)
    assert (_gradient("vibr", q, y, beta=0.1) - _gradient("vibr", q, y, beta=5.0)).abs().max() > 1e-3
    assert torch.allclose(_gradient("vibr", q, y, beta=0.0), grads["erm"])


def test_feature_matching_by_hand():
    features = torch.tensor([[[0.0, 0.0], [1.0, 1.0]], [[3.0, 4.0], [1.0, 2.0]]])  # [K=2, B=2, D=2]
    assert feature_matching_loss(features).item() == pytest.approx((25 + 1) / 2)
    with pytest.raises(ValueError, match="two views"):
        feature_matching_loss(features[:1])


def test_two_heads_sum_their_losses():
    q2 = torch.cat([Q, Q + 1.0])
    both = vibr_loss(pairwise_residuals(q2, Y), 1.0)
    each = vibr_loss(pairwise_residuals(Q, Y), 1.0) + vibr_loss(pairwise_residuals(Q + 1.0, Y), 1.0)
    assert torch.allclose(both, each)


def test_one_view_gives_the_sac_critic_loss_for_every_objective():
    torch.manual_seed(0)
    q = torch.randn(2, 1, 16)
    y = torch.randn(1, 16)
    sac = F.mse_loss(q[0, 0], y[0]) + F.mse_loss(q[1, 0], y[0])
    for name in ("vibr", "erm", "minmax", "drq"):
        loss = get_objective(name).loss(CriticTerms(q, y, torch.zeros(1, 16, 4)), 3.0, 1.0)
        assert torch.allclose(loss, sac), name


def test_identical_views_make_every_cross_term_equal_its_diagonal():
    torch.manual_seed(1)
    q_one = torch.randn(2, 1, 8)
    y_one = torch.randn(1, 8)
    residuals = pairwise_residuals(q_one.expand(2, 3, 8), y_one.expand(3, 8))  # K = 3 identical views
    diagonal = residuals.diagonal(dim1=-2, dim2=-1)
    assert torch.allclose(residuals, diagonal[..., :1, None].expand_as(residuals))
    assert torch.allclose(vibr_loss(residuals, 10.0), vibr_loss(residuals, 0.0))


def test_gradient_identity_of_appendix_a_matches_autograd():
    """grad L_VIBR = mean_{k,l}[ grad X_kl * (1 + 2 beta (X_kl - mean X)) ], X = L_BR(k, l)."""
    torch.manual_seed(2)
    k, b, d, beta = 3, 5, 4, 0.7
    weight = torch.randn(d, requires_grad=True)
    inputs = torch.randn(k, b, d)  # per-view "observations" of the same b states
    target = torch.randn(k, b)

    def residuals() -> torch.Tensor:
        return pairwise_residuals((inputs @ weight)[None], target)[0]  # [K, K]

    (autograd,) = torch.autograd.grad(vibr_loss(residuals(), beta), weight)
    x = residuals()
    mean = x.mean().detach()
    identity = torch.zeros(d)
    for i in range(k):
        for j in range(k):
            (grad_x,) = torch.autograd.grad(x[i, j], weight, retain_graph=True)
            identity += grad_x * (1 + 2 * beta * (x[i, j].detach() - mean))
    identity /= k * k
    assert torch.allclose(autograd, identity, atol=1e-6)


def test_shape_mismatch_is_a_clear_error():
    with pytest.raises(ValueError, match=r"q \[..., K, B\]"):
        pairwise_residuals(Q, Y[:1])


def test_registry_names_what_is_supported():
    assert set(OBJECTIVES) == {"vibr", "erm", "minmax", "drq", "fm", "curl", "spr", "dbc"}
    with pytest.raises(ValueError, match="unknown algo 'sac'; supported: vibr, erm, minmax, drq, fm, curl, spr, dbc"):
        get_objective("sac")
