"""The representation baselines CURL, SPR and DBC: their losses on hand-made tensors, the
views they pair, and each one inside the agent (its networks train, live in the state_dict,
and a restored agent continues exactly), exported as the single-view actor."""

import copy
import dataclasses
import math

import numpy as np
import pytest
import torch
from torch.nn import functional as F

from test_agent_sac import OBS, small_config
from vibr_learner.agent import VIBRSAC
from vibr_learner.agent.objectives import OBJECTIVES, get_objective
from vibr_learner.agent.representation import (CURL, DBC, SPR, AuxInputs, bisimulation_loss, curl_logits, curl_loss,
                                               gaussian_w2, pick_views, spr_loss)
from vibr_learner.training.export import export_policy, load_policy
from vibr_learner.training.replay import MultiViewReplay

BASELINES = ("curl", "spr", "dbc")


# ---- the losses on hand-made tensors ----------------------------------------------------

def test_curl_logits_put_the_positive_pair_on_the_diagonal_and_the_loss_falls_when_key_and_query_agree():
    g = torch.Generator().manual_seed(0)
    query, key, w = torch.randn(5, 3, generator=g), torch.randn(5, 3, generator=g), torch.randn(3, 3, generator=g)
    by_hand = torch.tensor([[float(query[i] @ w @ key[j]) for j in range(5)] for i in range(5)])
    logits = curl_logits(query, key, w)
    assert torch.allclose(logits, by_hand - by_hand.max(dim=1, keepdim=True).values, atol=1e-5)
    assert torch.allclose(curl_loss(query, key, w), F.cross_entropy(by_hand, torch.arange(5)), atol=1e-5)

    # Keys equal to the queries (one per state, unit norm): every row's largest logit is its
    # own state's key, and the sharper the agreement the lower the loss.
    unit = torch.eye(4)[:, :3] + 0.1 * torch.randn(4, 3, generator=g)
    unit = F.normalize(unit, dim=1)
    agreeing = curl_logits(unit, unit, torch.eye(3))
    assert torch.equal(agreeing.argmax(dim=1), torch.arange(4))
    assert torch.allclose(agreeing.diagonal(), torch.zeros(4))
    shuffled = unit[torch.tensor([1, 2, 3, 0])]
    assert curl_loss(unit, unit, torch.eye(3)) < curl_loss(unit, shuffled, torch.eye(3))
    losses = [curl_loss(unit, unit, scale * torch.eye(3)).item() for scale in (1.0, 4.0, 16.0)]
    assert losses[0] > losses[1] > losses[2]


def test_spr_loss_is_minus_n_when_predictions_equal_targets():
    g = torch.Generator().manual_seed(1)
    n, b = 5, 8
    predictions = torch.randn(n, b, 16, generator=g, requires_grad=True)
    assert spr_loss(predictions, predictions).item() == pytest.approx(-n)
    assert spr_loss(predictions, 3.0 * predictions).item() == pytest.approx(-n)  # a cosine: scale-free
    assert spr_loss(predictions, -predictions).item() == pytest.approx(n)
    assert spr_loss(predictions, torch.randn(n, b, 16, generator=g)).item() > -n + 0.5
    valid = torch.ones(n, b, dtype=torch.bool)
    valid[3:, :2] = False  # the last two steps of two sequences are past their episode's end
    assert spr_loss(predictions, predictions, valid).item() == pytest.approx(-n + 2 * 2 / b)
    targets = predictions.detach().clone().requires_grad_()
    spr_loss(predictions, targets).backward()
    assert targets.grad is None  # targets are constants: the target branch gets no gradient


def test_dbc_loss_is_zero_when_embedding_distances_equal_the_bisimulation_target():
    g = torch.Generator().manual_seed(2)
    b, d, gamma = 6, 4, 0.99
    mu_i, mu_j = torch.randn(b, d, generator=g), torch.randn(b, d, generator=g)
    sigma_i, sigma_j = torch.rand(b, d, generator=g) + 0.1, torch.rand(b, d, generator=g) + 0.1
    r_i, r_j = torch.rand(b, generator=g), torch.rand(b, generator=g)
    w2 = torch.tensor([math.sqrt(sum((mu_i[k, m] - mu_j[k, m]).item() ** 2 + (sigma_i[k, m] - sigma_j[k, m]).item() ** 2
                                     for m in range(d))) for k in range(b)])
    assert torch.allclose(gaussian_w2(mu_i, sigma_i, mu_j, sigma_j), w2, atol=1e-6)
    target = (r_i - r_j).abs() + gamma * w2
    z_i = torch.randn(b, d, generator=g)
    signs = torch.randint(0, 2, (b, d), generator=g) * 2.0 - 1.0
    z_j = (z_i + signs * (target / d)[:, None]).requires_grad_()  # ||z_i - z_j||_1 = target exactly
    args = (r_i, r_j, mu_i, sigma_i, mu_j, sigma_j, gamma)
    loss = bisimulation_loss(z_i, z_j, *args)
    assert loss.item() == pytest.approx(0.0, abs=1e-10)
    loss.backward()
    assert torch.allclose(z_j.grad, torch.zeros_like(z_j.grad), atol=1e-6)
    off = (z_j.detach() + 0.3).requires_grad_()
    expected = (((z_i - off).abs().sum(-1) - target) ** 2).mean()
    assert bisimulation_loss(z_i, off, *args).item() == pytest.approx(expected.item(), rel=1e-5) and expected > 0.01
    moved = [t.clone().requires_grad_() for t in (mu_i, sigma_i)]
    bisimulation_loss(z_i, off, r_i, r_j, *moved[:1], moved[1], mu_j, sigma_j, gamma).backward()
    assert all(t.grad is None for t in moved)  # the dynamics model's predictions are the fixed target


def test_each_transition_pairs_two_different_observers_uniformly():
    g = torch.Generator().manual_seed(3)
    anchor, other = pick_views(30_000, 3, g, torch.device("cpu"))
    assert not torch.any(anchor == other)
    pairs = torch.bincount(anchor * 3 + other, minlength=9).float() / 30_000
    assert torch.allclose(pairs[torch.tensor([1, 2, 3, 5, 6, 7])], torch.full((6,), 1 / 6), atol=0.01)


# ---- inside the agent -------------------------------------------------------------------

def baseline_batch(agent: VIBRSAC, batch_size: int = 8, seed: int = 0) -> dict:
    """A batch from a real replay of random frames (two short episodes), with the future
    sequences when the agent asks for them."""
    rng = np.random.default_rng(seed)
    side = OBS[1]
    replay = MultiViewReplay(64, agent.num_views, (side, side, 3), agent.action_dim, frame_stack=3, seed=seed)
    for length in (9, 12):
        for t in range(length + 1):
            views = rng.integers(0, 256, (agent.num_views, side, side, 3), dtype=np.uint8)
            replay.add(views, rng.uniform(-1, 1, agent.action_dim), rng.uniform(), 1.0, first=t == 0)
    return replay.sample(batch_size, future=agent.future_steps)


def test_the_baselines_are_registered_by_name_with_the_drq_critic_loss():
    assert {"curl", "spr", "dbc"} <= set(OBJECTIVES)
    classes = {"curl": CURL, "spr": SPR, "dbc": DBC}
    terms = get_objective("drq")
    for name in BASELINES:
        objective = get_objective(name)
        assert objective.representation is classes[name] and objective.min_views == 2
        assert objective.loss is terms.loss
    with pytest.raises(ValueError, match="at least 2 views"):
        VIBRSAC(OBS, 2, 1, small_config(algo="spr"), "cpu")


@pytest.mark.parametrize("algo", BASELINES)
def test_an_update_trains_the_encoder_and_the_baselines_own_networks(algo):
    agent = VIBRSAC(OBS, 2, 2, small_config(algo=algo), "cpu")
    learner = agent.representation
    before = copy.deepcopy((agent.encoder.state_dict(), learner.nets.state_dict()))
    metrics = agent.update(baseline_batch(agent))
    assert all(np.isfinite(v) for v in metrics.values())
    own = {"curl": {"curl_loss"}, "spr": {"spr_loss"}, "dbc": {"bisim_loss", "transition_loss", "reward_loss"}}[algo]
    assert own <= set(metrics)
    assert any(not torch.equal(before[0][k], v) for k, v in agent.encoder.state_dict().items())
    trained = {p for group in learner.opt.param_groups for p in group["params"]}
    names = {id(p): name for name, p in learner.nets.named_parameters()}
    moved = [names[id(p)] for p in trained if id(p) in names
             and not torch.equal(before[1][names[id(p)]], learner.nets.state_dict()[names[id(p)]])]
    assert moved, algo  # the baseline's own heads/models took an Adam step


def test_curl_steps_encoder_and_w_with_its_own_adam_and_its_key_encoder_lags_by_tau():
    agent = VIBRSAC(OBS, 2, 2, small_config(algo="curl"), "cpu")
    learner = agent.representation
    trained = {id(p) for group in learner.opt.param_groups for p in group["params"]}
    assert {id(p) for p in agent.encoder.parameters()} <= trained and id(learner.w) in trained
    assert not any(id(p) in trained for p in agent.critic.q1.parameters())
    before = copy.deepcopy(learner.nets["key_encoder"].state_dict())
    agent.update(baseline_batch(agent))
    online = agent.encoder.state_dict()
    for key, value in learner.nets["key_encoder"].state_dict().items():
        expected = before[key] * (1 - learner.key_tau) + online[key] * learner.key_tau
        assert torch.allclose(value, expected, atol=1e-6), key


def test_spr_needs_the_replays_future_sequences():
    agent = VIBRSAC(OBS, 2, 2, small_config(algo="spr"), "cpu")
    assert agent.future_steps == 5 and VIBRSAC(OBS, 2, 2, small_config(algo="dbc"), "cpu").future_steps == 0
    batch = baseline_batch(agent)
    with pytest.raises(ValueError, match=r"spr needs batch\['future_obs'\].*future=5"):
        agent.update({k: v for k, v in batch.items() if k != "future_obs"})
    with pytest.raises(ValueError, match=r"future_action"):
        agent.update({**batch, "future_action": batch["future_action"][:, :3]})


@pytest.mark.parametrize("algo", ["spr", "dbc"])
def test_reading_the_soft_targets_conv_pass_gives_the_same_loss_as_encoding_again(algo):
    """SPR's first target view is o_{t+1} and DBC's next latent reads o_{t+1}: both may take
    the conv features the soft target computed instead of encoding those views once more."""
    agent = VIBRSAC(OBS, 2, 2, small_config(algo=algo, aug_pad=0), "cpu")  # no shift: the same pixels
    batch = baseline_batch(agent)
    b, k = batch["obs"].shape[:2]
    with torch.no_grad():
        features = agent.features(agent.critic.trunk, agent.encode(batch["obs"].flatten(0, 1)))
        next_conv = agent.encode(batch["next_obs"].flatten(0, 1)).view(b, k, -1)
    inputs = AuxInputs(batch["obs"], batch["next_obs"], features.view(b, k, -1).transpose(0, 1), batch["action"],
                       batch["reward"], batch)
    losses = []
    for given in (None, next_conv):
        agent.generator.manual_seed(7)
        losses.append(agent.representation.joint_loss(agent, dataclasses.replace(inputs, next_conv=given)))
    assert torch.allclose(losses[0], losses[1], rtol=1e-5, atol=1e-6)
    agent.generator.manual_seed(7)
    wrong = agent.representation.joint_loss(agent, dataclasses.replace(inputs, next_conv=next_conv.flip(0)))
    assert not torch.allclose(wrong, losses[0])


@pytest.mark.parametrize("algo", BASELINES)
def test_a_restored_agent_continues_exactly_as_the_uninterrupted_one(algo):
    agent = VIBRSAC(OBS, 2, 2, small_config(algo=algo), "cpu")
    batches = [baseline_batch(agent, seed=s) for s in range(4)]
    for batch in batches[:2]:
        agent.update(batch)
    state = copy.deepcopy(agent.state_dict())
    assert set(state["representation"]) == {"nets", "opt"} and state["representation"]["opt"]["state"]
    restored = VIBRSAC.from_state_dict(state, "cpu")
    for batch in batches[2:]:
        assert restored.update(batch) == agent.update(batch)
    for (name, a), b in zip(agent.representation.nets.state_dict().items(),
                            restored.representation.nets.state_dict().values()):
        assert torch.equal(a, b), name
    plain = VIBRSAC(OBS, 2, 2, small_config(algo="drq"), "cpu")
    with pytest.raises(ValueError, match="representation"):
        VIBRSAC(OBS, 2, 2, small_config(algo=algo), "cpu").load_state_dict(plain.state_dict())


@pytest.mark.parametrize("algo", BASELINES)
def test_the_exported_policy_is_the_single_view_actor(tmp_path, algo):
    agent = VIBRSAC(OBS, 2, 2, small_config(algo=algo), "cpu")
    agent.update(baseline_batch(agent))
    meta = export_policy(agent, tmp_path / "policy.pt", {"task": "walker_walk", "action_low": [-1.0, -1.0],
                                                         "action_high": [1.0, 1.0], "observer": "C0", "step": 1})
    policy = load_policy(tmp_path / "policy.pt", "cpu")
    assert meta["algo"] == algo
    stacks = np.random.default_rng(0).integers(0, 256, (1, *OBS), dtype=np.uint8)
    assert np.allclose(policy.act(stacks), agent.act(stacks, explore=False), atol=1e-5)
