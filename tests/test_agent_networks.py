"""Networks, initializations and random-shift augmentation."""

import math

import pytest
import torch
import torch.nn.functional as F
from torch.distributions import Normal, TransformedDistribution
from torch.distributions.transforms import TanhTransform

from vibr_learner.agent.augment import random_shift
from vibr_learner.agent.networks import Actor, Critic, Encoder, sample_action


def test_encoder_matches_the_paper_layout():
    encoder = Encoder((9, 84, 84))
    convs = [m for m in encoder.modules() if isinstance(m, torch.nn.Conv2d)]
    assert [c.stride for c in convs] == [(2, 2), (1, 1), (1, 1), (1, 1)]
    assert all(c.out_channels == 32 and c.kernel_size == (3, 3) for c in convs)
    assert encoder.repr_dim == 32 * 35 * 35
    out = encoder(torch.zeros(2, 9, 84, 84, dtype=torch.uint8))
    assert out.shape == (2, 32 * 35 * 35)


def test_conv_layers_are_delta_orthogonal():
    encoder = Encoder((9, 84, 84))
    for conv in (m for m in encoder.modules() if isinstance(m, torch.nn.Conv2d)):
        w = conv.weight.detach()
        centre = w[:, :, 1, 1]
        off_centre = w.clone()
        off_centre[:, :, 1, 1] = 0
        assert torch.count_nonzero(off_centre) == 0
        # orthonormal columns (out >= in for every layer here)
        assert torch.allclose(centre.t() @ centre, torch.eye(centre.shape[1]), atol=1e-5)
        assert torch.count_nonzero(conv.bias) == 0


def test_linear_layers_are_lecun_uniform():
    torch.manual_seed(0)
    critic = Critic(repr_dim=1000, action_dim=3, feature_dim=50, hidden_dim=512)
    for linear in (m for m in critic.modules() if isinstance(m, torch.nn.Linear)):
        bound = math.sqrt(3.0 / linear.in_features)
        w = linear.weight.detach()
        assert w.abs().max() <= bound
        assert w.abs().max() > 0.9 * bound  # fills the interval
        assert torch.count_nonzero(linear.bias) == 0


def test_log_prob_matches_torch_tanh_gaussian():
    torch.manual_seed(1)
    mu, log_std = torch.randn(6, 3), torch.randn(6, 3) * 0.5
    noise = torch.randn(6, 3)
    action, log_prob = sample_action(mu, log_std, noise)
    dist = TransformedDistribution(Normal(mu, log_std.exp()), [TanhTransform()])
    assert torch.allclose(action, torch.tanh(mu + log_std.exp() * noise))
    assert torch.allclose(log_prob.squeeze(-1), dist.log_prob(action).sum(-1), atol=1e-3)


def test_actor_log_std_stays_in_bounds():
    actor = Actor(repr_dim=20, action_dim=2, feature_dim=8, hidden_dim=16, log_std_min=-10, log_std_max=2)
    _, log_std = actor(torch.randn(5, 20) * 100)
    assert log_std.min() >= -10 and log_std.max() <= 2


def test_mean_min_q_averages_the_min_head_over_views():
    torch.manual_seed(2)
    critic = Critic(repr_dim=10, action_dim=2, feature_dim=4, hidden_dim=8)
    features, candidates = torch.randn(2, 3, 4), torch.randn(2, 5, 2)  # 2 observations, 3 views, 5 candidates
    expected = torch.stack([torch.stack([
        torch.stack([critic.heads(features[n, v:v + 1], candidates[n, c:c + 1]).min() for v in range(3)]).mean()
        for c in range(5)]) for n in range(2)])
    assert torch.allclose(critic.mean_min_q(features, candidates), expected, atol=1e-6)


def test_random_shift_is_a_crop_of_the_replicate_padded_image():
    torch.manual_seed(3)
    images = torch.randint(0, 256, (64, 3, 10, 12), dtype=torch.uint8)
    gen = torch.Generator().manual_seed(4)
    shifted = random_shift(images, pad=4, generator=gen)
    assert shifted.shape == images.shape and shifted.dtype == torch.uint8
    padded = F.pad(images.float(), (4, 4, 4, 4), mode="replicate")
    offsets = set()
    for i in range(len(images)):
        matches = [(dy, dx) for dy in range(9) for dx in range(9)
                   if torch.equal(padded[i, :, dy:dy + 10, dx:dx + 12], shifted[i].float())]
        assert matches, f"image {i} is not a shifted crop"
        offsets.add(matches[0])
    assert len(offsets) > 10  # every image gets its own shift


def test_random_shift_pad_zero_is_the_identity():
    images = torch.randint(0, 256, (2, 3, 8, 8), dtype=torch.uint8)
    assert torch.equal(random_shift(images, pad=0), images)


def test_folded_pixel_scaling_equals_scaling_the_input():
    torch.manual_seed(5)
    encoder = Encoder((9, 24, 24))
    torch.nn.init.normal_(encoder.first.bias)
    pixels = torch.randint(0, 256, (3, 9, 24, 24), dtype=torch.uint8)
    x = pixels.float() / 255.0 - 0.5
    h = torch.relu(F.conv2d(x, encoder.first.weight, encoder.first.bias, stride=2))
    for conv in encoder.rest:
        h = torch.relu(conv(h))
    expected = h.permute(0, 2, 3, 1).flatten(1)
    assert torch.allclose(encoder(pixels), expected, atol=1e-5)
    assert torch.equal(encoder(pixels), encoder(pixels.float()))
    channels_last = encoder.to(memory_format=torch.channels_last)(
        pixels.float().contiguous(memory_format=torch.channels_last))
    assert torch.allclose(channels_last, expected, atol=1e-5)
    with pytest.raises(ValueError, match="too small"):
        Encoder((9, 14, 14))


@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16])
def test_fused_no_grad_path_equals_the_training_path(dtype):
    torch.manual_seed(6)
    encoder = Encoder((9, 24, 24)).to(memory_format=torch.channels_last)
    pixels = torch.randint(0, 256, (4, 9, 24, 24), dtype=torch.uint8).to(dtype, memory_format=torch.channels_last)
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=dtype == torch.bfloat16):
        with_grad = encoder(pixels)
        with torch.no_grad():
            without_grad = encoder(pixels)
    assert with_grad.requires_grad and not without_grad.requires_grad
    assert without_grad.dtype == with_grad.dtype
    atol = 1e-5 if dtype == torch.float32 else 2e-2
    assert torch.allclose(without_grad.float(), with_grad.detach().float(), atol=atol)
