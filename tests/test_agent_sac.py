"""The VIBR-SAC agent on small images: updates, acting, state, precision, devices."""

import copy

import numpy as np
import pytest
import torch

from vibr_learner.agent import VIBRSAC, AgentConfig, task_defaults
from vibr_learner.agent.objectives import CriticTerms
from vibr_learner.agent.sac import default_device

OBS = (9, 32, 32)


def small_config(**overrides) -> AgentConfig:
    return AgentConfig(**{"hidden_dim": 32, "feature_dim": 8, "num_filters": 8, **overrides})


def make_batch(batch_size: int, num_views: int, seed: int = 0, action_dim: int = 2) -> dict:
    g = torch.Generator().manual_seed(seed)
    return {
        "obs": torch.randint(0, 256, (batch_size, num_views, *OBS), dtype=torch.uint8, generator=g),
        "next_obs": torch.randint(0, 256, (batch_size, num_views, *OBS), dtype=torch.uint8, generator=g),
        "action": torch.rand(batch_size, action_dim, generator=g) * 2 - 1,
        "reward": torch.rand(batch_size, generator=g),
        "discount": (torch.rand(batch_size, generator=g) > 0.1).float(),
    }


def test_task_defaults_follow_the_paper_table():
    assert task_defaults("walker_walk").beta == 5.0
    assert task_defaults("ball_in_cup_catch").beta == 0.1
    for task in ("cartpole_swingup", "cheetah_run", "finger_spin", "reacher_easy"):
        assert task_defaults(task).beta == 1.0
    assert task_defaults("walker_walk", algo="erm").algo == "erm"
    for task in ("humanoid_run", "walker_bot.task:make"):  # a suite or plug-in task: the table's default
        assert task_defaults(task).beta == 1.0
    config = AgentConfig()
    assert (config.lr, config.init_temperature, config.tau, config.hidden_dim, config.feature_dim,
            config.target_encoder, config.critic_grad_clip, config.precision) == (
                3e-4, 0.1, 5e-3, 512, 50, False, 0.0, "fp32")
    assert config.beta < 0 and VIBRSAC(OBS, 1, 2, small_config(), "cpu").config.beta == 1.0  # no task: the default


def test_update_trains_critic_encoder_actor_and_moves_the_target_by_tau():
    agent = VIBRSAC(OBS, 2, 2, small_config(), "cpu")
    before = copy.deepcopy(agent.state_dict())
    metrics = agent.update(make_batch(8, 2))
    assert set(metrics) >= {"critic_loss", "actor_loss", "alpha_loss", "alpha"}
    assert all(np.isfinite(v) for v in metrics.values())
    for name in ("encoder", "critic", "actor"):
        changed = [not torch.equal(before[name][k], v) for k, v in getattr(agent, name).state_dict().items()
                   if v.is_floating_point()]
        assert any(changed), name
    tau = agent.config.tau
    for key, target in agent.critic_target.state_dict().items():
        expected = before["critic_target"][key] * (1 - tau) + agent.critic.state_dict()[key] * tau
        assert torch.allclose(target, expected, atol=1e-6), key
    assert agent.update_count == 1


def test_a_target_encoder_lags_the_online_one_by_tau_and_feeds_the_target():
    shared = VIBRSAC(OBS, 2, 2, small_config(), "cpu")
    assert shared.encoder_target is None and "encoder_target" not in shared.state_dict()
    agent = VIBRSAC(OBS, 2, 2, small_config(target_encoder=True), "cpu")
    assert all(not p.requires_grad for p in agent.encoder_target.parameters())
    before = copy.deepcopy(agent.state_dict())
    agent.update(make_batch(8, 2))
    online = agent.encoder.state_dict()
    for key, target in agent.encoder_target.state_dict().items():
        assert not torch.equal(target, online[key]), key  # the online stack took an Adam step, the copy lags
        expected = before["encoder_target"][key] * (1 - agent.config.tau) + online[key] * agent.config.tau
        assert torch.allclose(target, expected, atol=1e-6), key
    batch = make_batch(4, 2, seed=1)
    next_obs, reward, discount = batch["next_obs"].flatten(0, 1), batch["reward"], batch["discount"]
    alpha = torch.tensor(0.1)

    def target() -> torch.Tensor:
        agent.generator.manual_seed(3)
        return agent.soft_target(next_obs, reward, discount, alpha)

    reference = target()
    with torch.no_grad():
        for p in agent.encoder.parameters():
            p.add_(1.0)  # the online stack moves: the targets do not
    assert torch.equal(target(), reference)
    with torch.no_grad():
        next(agent.encoder_target.parameters()).add_(1.0)
    assert not torch.allclose(target(), reference)
    restored = VIBRSAC.from_state_dict(agent.state_dict(), "cpu")
    assert all(torch.equal(a, b) for a, b in zip(restored.encoder_target.state_dict().values(),
                                                 agent.encoder_target.state_dict().values()))
    with pytest.raises(ValueError, match="encoder_target"):
        agent.load_state_dict(shared.state_dict())


def test_the_critic_step_takes_the_gradient_of_one_backward_through_critic_and_conv_stack():
    # The update backpropagates in two stages (critic, then the conv stack through the conv
    # features' gradient); the gradient must be that of the loss through both at once.
    agent = VIBRSAC(OBS, 2, 2, small_config(), "cpu")
    views = agent.augment(make_batch(8, 2))
    noise_state = agent.generator.get_state()
    params = [*agent.encoder.parameters(), *agent.critic.parameters()]
    target = agent.soft_target(views.next_obs, views.reward, views.discount, views.alpha)
    features = agent.critic.trunk(agent.encoder(views.obs))
    q = agent.critic.heads(features, views.action.repeat_interleave(2, dim=0))
    terms = CriticTerms(q.view(2, 8, 2).transpose(1, 2), target.t(), features.view(8, 2, -1).transpose(0, 1))
    loss = agent.objective.loss(terms, agent.config.beta, agent.config.fm_weight)
    expected = torch.autograd.grad(loss, params)
    agent.generator.set_state(noise_state)  # the same action noise in the target
    metrics, conv = agent.update_critic(views)
    assert metrics["critic_loss"].item() == pytest.approx(loss.item(), rel=1e-6)
    assert not conv.requires_grad and conv.shape == (16, agent.encoder.repr_dim)
    for p, g in zip(params, expected):
        assert p.grad is not None and torch.allclose(p.grad, g, rtol=1e-4, atol=1e-7)


def test_the_logged_residual_terms_are_the_two_terms_of_vibrs_critic_loss():
    """critic_loss = residual_mean + beta * residual_var, for every beta: the beta study reads
    the two apart from updates.csv."""
    for beta in (0.0, 3.0):
        agent = VIBRSAC(OBS, 2, 2, small_config(beta=beta), "cpu")
        metrics = agent.update(make_batch(8, 2))
        assert metrics["residual_var"] > 0
        assert metrics["critic_loss"] == pytest.approx(metrics["residual_mean"] + beta * metrics["residual_var"],
                                                       rel=1e-5)


class WithAuxiliary(VIBRSAC):
    """An agent whose auxiliary loss is half the mean square of the conv features."""

    def auxiliary_loss(self, views, conv):
        self.seen = (views, conv)
        return 0.5 * conv.pow(2).mean()


def test_an_auxiliary_loss_trains_the_conv_stack_beside_the_critic_loss():
    batch = make_batch(8, 2)
    plain, auxiliary = VIBRSAC(OBS, 2, 2, small_config(), "cpu"), WithAuxiliary(OBS, 2, 2, small_config(), "cpu")
    encoder = copy.deepcopy(auxiliary.encoder)  # the weights the hook's loss saw
    plain.update(batch)
    metrics = auxiliary.update(batch)
    views, conv = auxiliary.seen
    assert views.obs.shape == (16, *OBS) and views.next_obs.shape == (16, *OBS)
    assert conv.shape == (16, encoder.repr_dim) and conv.requires_grad
    extra = torch.autograd.grad(0.5 * encoder(views.obs).pow(2).mean(), list(encoder.parameters()))
    assert metrics["auxiliary_loss"] == pytest.approx(0.5 * conv.detach().pow(2).mean().item(), rel=1e-6)
    for mine, theirs, g in zip(auxiliary.encoder.parameters(), plain.encoder.parameters(), extra):
        assert torch.allclose(mine.grad - theirs.grad, g, rtol=1e-3, atol=1e-6)
    for mine, theirs in zip(auxiliary.critic.parameters(), plain.critic.parameters()):
        assert torch.allclose(mine.grad, theirs.grad)  # the critic's own gradient is untouched
    assert "auxiliary_loss" not in plain.update(batch)


def test_an_update_names_its_phases_for_the_profiler():
    agent = VIBRSAC(OBS, 2, 2, small_config(), "cpu")
    with torch.profiler.profile() as profile:
        agent.update(make_batch(4, 2))
    phases = ("augment", "target", "encoder_forward", "critic_forward", "critic_backward", "encoder_backward",
              "actor", "temperature", "optimizer", "ema", "metrics")
    names = {event.name for event in profile.events()}
    assert {f"vibr::{phase}" for phase in phases} <= names


def test_critic_gradient_clipping_bounds_the_step_and_logs_the_norm_before_it():
    batch = make_batch(8, 2)
    free = VIBRSAC(OBS, 2, 2, small_config(), "cpu")
    norm = free.update(batch)["critic_grad_norm"]
    clipped = VIBRSAC(OBS, 2, 2, small_config(critic_grad_clip=norm / 10), "cpu")
    metrics = clipped.update(batch)  # same seed, weights and batch: the same gradient, then clipped
    assert metrics["critic_grad_norm"] == pytest.approx(norm, rel=1e-4)
    grads = torch.cat([p.grad.flatten() for p in [*clipped.encoder.parameters(), *clipped.critic.parameters()]])
    assert grads.norm().item() == pytest.approx(norm / 10, rel=1e-3)
    with pytest.raises(ValueError, match="critic_grad_clip"):
        small_config(critic_grad_clip=-1.0)


@pytest.mark.parametrize("algo", ["erm", "minmax", "drq"])
def test_with_one_view_every_objective_is_sac(algo):
    batch = make_batch(8, 1)
    reference = VIBRSAC(OBS, 2, 1, small_config(algo="vibr", beta=5.0), "cpu").update(batch)
    other = VIBRSAC(OBS, 2, 1, small_config(algo=algo), "cpu").update(batch)
    assert other["critic_loss"] == pytest.approx(reference["critic_loss"], rel=1e-6)


def _critic_gradient(algo: str, batch, **overrides) -> torch.Tensor:
    """The encoder's and critic's gradient of one update (left in .grad by the update)."""
    agent = VIBRSAC(OBS, 2, 2, small_config(algo=algo, **overrides), "cpu")
    metrics = agent.update(batch)
    assert np.isfinite(metrics["critic_loss"]), algo
    return torch.cat([p.grad.flatten() for p in [*agent.encoder.parameters(), *agent.critic.parameters()]])


def test_with_two_views_every_objective_has_its_own_gradient_and_beta_matters():
    """Same weights, batch and augmentation: each objective must move the critic differently."""
    batch = make_batch(8, 2)
    grads = {algo: _critic_gradient(algo, batch, beta=1.0) for algo in ("vibr", "erm", "minmax", "drq", "fm")}
    names = list(grads)
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            relative = (grads[a] - grads[b]).norm() / grads[a].norm()
            assert relative > 1e-3, (a, b, relative.item())
    relative = (_critic_gradient("vibr", batch, beta=5.0) - grads["vibr"]).norm() / grads["vibr"].norm()
    assert relative > 1e-3
    assert torch.allclose(_critic_gradient("vibr", batch, beta=0.0), grads["erm"], rtol=1e-5, atol=1e-7)


def test_drq_with_two_shifts_averages_targets_and_losses_as_drqs_own_code():
    """DrQ's K = M = 2, as its reference code writes it: target = (y(aug1 o') + y(aug2 o')) / 2,
    and the critic regressed onto it from both shifted observations (the mean here, the sum in
    DrQ: a factor of 2). Each view on its own (the drq diagonal). Computed one shift at a time,
    against the agent's batched copies."""
    agent = VIBRSAC(OBS, 2, 2, small_config(algo="drq", aug_copies=2), "cpu")
    b, k = 8, 2
    views = agent.augment(make_batch(b, k))
    assert views.batch_size == 2 * b and views.obs.shape[0] == 2 * b * k
    first, second = views.obs[: b * k], views.obs[b * k:]
    assert not torch.equal(first, second)  # each copy has shifts of its own
    noise_state = agent.generator.get_state()
    params = [*agent.encoder.parameters(), *agent.critic.parameters()]
    y = agent.soft_target(views.next_obs, views.reward, views.discount, views.alpha)  # [2B, K]
    y_mean = (y[:b] + y[b:]) / 2
    action = views.action[:b].repeat_interleave(k, dim=0)
    losses = []
    for obs in (first, second):
        q = agent.critic.heads(agent.critic.trunk(agent.encoder(obs)), action).view(2, b, k)
        losses.append((q - y_mean).pow(2).mean(dim=(1, 2)).sum())  # both heads, as DrQ's two mse terms
    expected = torch.autograd.grad((losses[0] + losses[1]) / 2, params)
    unaveraged = [(agent.critic.heads(agent.critic.trunk(agent.encoder(obs)), action).view(2, b, k) - target)
                  .pow(2).mean(dim=(1, 2)).sum() for obs, target in ((first, y[:b]), (second, y[b:]))]
    own_targets = torch.autograd.grad((unaveraged[0] + unaveraged[1]) / 2, params)
    agent.generator.set_state(noise_state)  # the same action noise in the target
    metrics, conv = agent.update_critic(views)
    assert metrics["critic_loss"].item() == pytest.approx(((losses[0] + losses[1]) / 2).item(), rel=1e-5)
    for p, g in zip(params, expected):  # float32 sums in another order: tolerance on each tensor's scale
        torch.testing.assert_close(p.grad, g, rtol=1e-4, atol=1e-5 * g.abs().max().item())
    flat = torch.cat([p.grad.flatten() for p in params])
    other = torch.cat([g.flatten() for g in own_targets])
    assert (flat - other).norm() / flat.norm() > 1e-3  # the targets' averaging changes the step
    assert conv.shape[0] == 2 * b * k
    with pytest.raises(ValueError, match="aug_copies"):
        VIBRSAC(OBS, 2, 2, small_config(algo="curl", aug_copies=2), "cpu")


def test_unsupported_algo_and_bad_batches_are_clear_errors():
    with pytest.raises(ValueError, match="algo='sac': expected one of vibr, erm"):
        VIBRSAC(OBS, 2, 2, small_config(algo="sac"), "cpu")
    with pytest.raises(ValueError, match="at least 2 views"):
        VIBRSAC(OBS, 2, 1, small_config(algo="fm"), "cpu")
    agent = VIBRSAC(OBS, 2, 2, small_config(), "cpu")
    batch = make_batch(4, 2)
    with pytest.raises(ValueError, match=r"batch\['obs'\]"):
        agent.update({**batch, "obs": batch["obs"][:, :1]})
    with pytest.raises(ValueError, match=r"batch\['action'\]"):
        agent.update({**batch, "action": batch["action"][:, :1]})
    assert agent.update_count == 0


def test_deterministic_acting_uses_the_first_view_only():
    agent = VIBRSAC(OBS, 2, 2, small_config(), "cpu")
    stacks = make_batch(1, 2)["obs"][0].numpy()
    other = stacks.copy()
    other[1] = 255 - other[1]
    first = agent.act(stacks, explore=False)
    assert np.array_equal(first, agent.act(other, explore=False))
    assert np.array_equal(first, agent.act(stacks[:1], explore=False))
    assert first.shape == (2,) and np.all(np.abs(first) <= 1)


def test_exploring_keeps_the_candidate_with_the_highest_mean_q_over_views():
    agent = VIBRSAC(OBS, 2, 3, small_config(), "cpu")
    stacks = torch.randint(0, 256, (3, *OBS), dtype=torch.uint8)
    state = agent.generator.get_state()
    chosen = agent.act(stacks.numpy(), explore=True)
    agent.generator.set_state(state)
    with torch.no_grad():
        conv = agent.encoder(stacks)
        mu, log_std = agent.actor(conv)
        noise = torch.randn(mu.shape, generator=agent.generator)
        candidates = torch.tanh(mu + log_std.exp() * noise)
        features = agent.critic.trunk(conv)
        scores = [torch.stack([agent.critic.heads(features[v:v + 1], candidates[c:c + 1]).min()
                               for v in range(3)]).mean() for c in range(3)]
    best = candidates[int(torch.stack(scores).argmax())].numpy()
    assert np.allclose(chosen, best, atol=1e-6)


def test_state_dict_round_trip_rebuilds_the_same_agent():
    agent = VIBRSAC(OBS, 2, 2, small_config(beta=2.5), "cpu")
    agent.update(make_batch(4, 2))
    clone = VIBRSAC.from_state_dict(agent.state_dict(), "cpu")
    assert clone.config == agent.config and clone.update_count == 1
    batch = make_batch(4, 2, seed=5)
    assert clone.update(batch) == agent.update(batch)
    with pytest.raises(ValueError, match="num_views"):
        VIBRSAC(OBS, 2, 3, small_config(), "cpu").load_state_dict(agent.state_dict())


def test_bf16_update_stays_close_to_fp32():
    batch = make_batch(16, 2)
    fp32 = VIBRSAC(OBS, 2, 2, small_config(), "cpu")
    bf16 = VIBRSAC(OBS, 2, 2, small_config(precision="bf16"), "cpu")
    for _ in range(3):
        a, b = fp32.update(batch), bf16.update(batch)
        assert b["critic_loss"] == pytest.approx(a["critic_loss"], rel=0.05)
    stacks = batch["obs"][0].numpy()
    for explore in (False, True):
        action = bf16.act(stacks, explore)
        assert action.dtype == np.float32 and action.shape == (2,) and np.all(np.abs(action) <= 1)
    assert np.allclose(bf16.act(stacks, False), fp32.act(stacks, False), atol=0.05)


def test_bf16_keeps_q_values_in_fp32():
    # A Q near 200 in bf16 would be rounded to a multiple of 1.0; the heads run in fp32 on
    # the trunk's features, so Q resolves much finer differences than bf16 can.
    agent = VIBRSAC(OBS, 2, 2, small_config(precision="bf16"), "cpu")
    with torch.no_grad():
        agent.critic.q1[-1].bias.fill_(200.0)
        conv = agent.encode(make_batch(4, 2)["obs"][:, 0])
        features = agent.features(agent.critic.trunk, conv)
        action = torch.zeros(4, 2)
        q = agent.q_values(agent.critic, conv, action)
        nudged = agent.q_values(agent.critic, conv, action + 1e-3)
    assert conv.dtype == torch.bfloat16  # the convs do run in bf16
    assert features.dtype == q.dtype == torch.float32
    assert torch.equal(q, agent.critic.heads(features, action))
    assert q[0].min() > 150
    assert 0 < (q - nudged).abs().max() < 0.5  # below bf16's spacing of 1.0 at 200


def test_device_is_cuda_when_present():
    assert default_device().type == ("cuda" if torch.cuda.is_available() else "cpu")
    agent = VIBRSAC(OBS, 2, 2, small_config())
    assert agent.device == default_device()
    assert next(agent.encoder.parameters()).device.type == agent.device.type
