"""Diffusion Policy: the noise schedule against its closed form, one DDPM and one DDIM step
against the formulas of their papers, the U-Net, the keypoint encoder and checkpoints."""

from __future__ import annotations

import math

import pytest

torch = pytest.importorskip("torch")

from reactvla_bench.policies.common.checkpoint import save_checkpoint  # noqa: E402
from reactvla_bench.policies.common.vision import SpatialSoftmax  # noqa: E402
from reactvla_bench.policies.diffusion.configuration_diffusion import preset  # noqa: E402
from reactvla_bench.policies.diffusion.modeling_diffusion import (  # noqa: E402
    DiffusionPolicyModel,
    crop,
)
from reactvla_bench.policies.diffusion.schedulers import NoiseSchedule  # noqa: E402
from reactvla_bench.policies.diffusion.unet import ConditionalUnet1D  # noqa: E402


def alpha_bar(s: float) -> float:
    return math.cos((s + 0.008) / 1.008 * math.pi / 2) ** 2


def test_squared_cosine_schedule_matches_the_closed_form():
    schedule = NoiseSchedule(100)
    # abar_t = f((t + 1) / T) / f(0) wherever no beta was capped (all but the last)
    for t in (0, 1, 10, 50, 98):
        assert schedule.alphas_cumprod[t].item() == pytest.approx(
            alpha_bar((t + 1) / 100) / alpha_bar(0), rel=1e-9)
    assert schedule.betas[-1].item() == pytest.approx(0.999)  # f(1) = 0: capped
    assert schedule.betas[0].item() == pytest.approx(1 - alpha_bar(0.01) / alpha_bar(0))
    assert torch.all(schedule.betas[1:] >= schedule.betas[:-1])
    assert schedule.inference_timesteps(100) == list(range(99, -1, -1))
    assert schedule.inference_timesteps(10) == [90, 80, 70, 60, 50, 40, 30, 20, 10, 0]


def test_add_noise_is_the_forward_marginal():
    schedule = NoiseSchedule(100)
    x0, noise = torch.randn(2, 4, 3), torch.randn(2, 4, 3)
    t = torch.tensor([0, 60])
    noisy = schedule.add_noise(x0, noise, t)
    abar = schedule.alphas_cumprod[60].item()
    torch.testing.assert_close(noisy[1], math.sqrt(abar) * x0[1] + math.sqrt(1 - abar) * noise[1])


def test_one_ddpm_step_is_the_posterior_mean_plus_fixed_small_noise():
    schedule = NoiseSchedule(100, clip_sample=None)
    t = 40
    x_t, eps = torch.randn(3, 16, 2, dtype=torch.float64), torch.randn(3, 16, 2,
                                                                       dtype=torch.float64)
    beta, alpha = schedule.betas[t].item(), schedule.alphas[t].item()
    abar, abar_prev = schedule.alphas_cumprod[t].item(), schedule.alphas_cumprod[t - 1].item()
    # Ho et al. 2020, eq. 11: mu = (x_t - beta_t / sqrt(1 - abar_t) eps) / sqrt(alpha_t)
    mean = (x_t - beta / math.sqrt(1 - abar) * eps) / math.sqrt(alpha)
    sigma = math.sqrt((1 - abar_prev) / (1 - abar) * beta)  # beta-tilde, "fixed_small"
    g = torch.Generator().manual_seed(3)
    out = schedule.ddpm_step(eps, t, x_t, t - 1, generator=g)
    z = torch.randn(x_t.shape, generator=torch.Generator().manual_seed(3), dtype=torch.float64)
    torch.testing.assert_close(out, mean + sigma * z)
    torch.testing.assert_close(schedule.ddpm_step(eps, 0, x_t, -1),  # no noise at t = 0
                               schedule.predict_x0(x_t, eps, 0))


def test_one_ddim_step_and_sampling_with_the_true_noise_recover_x0():
    schedule = NoiseSchedule(100, clip_sample=None)
    x0 = torch.rand(2, 16, 3, dtype=torch.float64) * 2 - 1
    noise = torch.randn_like(x0)
    t, prev = 90, 80
    x_t = schedule.add_noise(x0, noise, torch.tensor([t, t]))
    step = schedule.ddim_step(noise, t, x_t, prev)  # Song et al. 2021, eq. 12 with eta = 0
    abar_prev = schedule.alphas_cumprod[prev].item()
    torch.testing.assert_close(step, math.sqrt(abar_prev) * x0 + math.sqrt(1 - abar_prev) * noise)
    for sampler in ("ddim", "ddpm"):
        x = schedule.add_noise(x0, noise, torch.tensor([99, 99]))
        timesteps = schedule.inference_timesteps(10 if sampler == "ddim" else 100)
        ratio = 100 // len(timesteps)
        for t in timesteps:
            abar = schedule.alphas_cumprod[t].item()
            oracle = (x - math.sqrt(abar) * x0) / math.sqrt(1 - abar)  # the true epsilon
            x = (schedule.ddim_step(oracle, t, x, t - ratio) if sampler == "ddim"
                 else schedule.ddpm_step(oracle, t, x, t - ratio))
        torch.testing.assert_close(x, x0)


def test_clipping_bounds_the_x0_estimate():
    schedule = NoiseSchedule(100, clip_sample=1.0)
    x0 = schedule.predict_x0(torch.full((1, 4, 2), 50.0), torch.zeros(1, 4, 2), 10)
    assert x0.abs().max().item() == 1.0


def test_unet_shapes_and_conditioning():
    torch.manual_seed(0)
    unet = ConditionalUnet1D(action_dim=3, global_cond_dim=7, step_embed_dim=16,
                             down_dims=(16, 32, 64), kernel=5, groups=4)
    x = torch.randn(2, 16, 3)
    cond = torch.randn(2, 7)
    out = unet(x, torch.tensor([3, 3]), cond)
    assert out.shape == (2, 16, 3)
    assert not torch.allclose(out, unet(x, torch.tensor([3, 3]), cond + 1))  # FiLM
    assert not torch.allclose(out, unet(x, torch.tensor([50, 50]), cond))  # step embedding


def test_spatial_softmax_finds_a_peak_and_crops_are_placed_right():
    pool = SpatialSoftmax(1, keypoints=1)
    with torch.no_grad():
        pool.keypoints.weight.fill_(1.0)
        pool.keypoints.bias.zero_()
    fmap = torch.zeros(1, 1, 5, 9)
    fmap[0, 0, 4, 0] = 100.0  # bottom-left corner
    point = pool(fmap)[0, 0]
    torch.testing.assert_close(point, torch.tensor([-1.0, 1.0]))  # (x, y) in [-1, 1]
    images = torch.arange(2 * 3 * 6 * 6, dtype=torch.float32).view(2, 3, 6, 6)
    torch.testing.assert_close(crop(images, 4, random=False), images[..., 1:5, 1:5])
    randomly = crop(images, 4, random=True, generator=torch.Generator().manual_seed(0))
    assert randomly.shape == (2, 3, 4, 4)


def tiny_dp() -> DiffusionPolicyModel:
    torch.manual_seed(0)
    return DiffusionPolicyModel(preset("tiny", state_dim=5, action_dim=4))


def dp_batch(config, batch: int = 3) -> dict:
    g = torch.Generator().manual_seed(0)
    size = config.image_size
    return {"state": torch.randn(batch, config.n_obs, config.state_dim, generator=g),
            "actions": torch.randn(batch, config.horizon, config.action_dim, generator=g),
            "images": {c: torch.rand(batch, config.n_obs, 3, size, size, generator=g)
                       for c in config.cameras}}


def test_a_training_step_reduces_the_loss():
    model = tiny_dp()
    batch = dp_batch(model.config, batch=8)
    optimizer = torch.optim.AdamW(model.parameters(), lr=2e-3)
    losses = []
    for _ in range(30):
        torch.manual_seed(0)  # the same noise, steps and crops each iteration
        loss = model.loss(batch)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(loss.item())
    assert losses[-1] < 0.7 * losses[0]


def test_checkpoint_round_trip_gives_identical_actions(tmp_path):
    from reactvla_bench.policies.diffusion.checkpoint import load_checkpoint

    model = tiny_dp().eval()
    batch = dp_batch(model.config)
    noise = torch.randn(3, model.config.horizon, 4)
    save_checkpoint(tmp_path / "ck", model, "diffusion", model.config)
    loaded, _ = load_checkpoint(tmp_path / "ck")
    for sampler, steps in (("ddpm", None), ("ddim", 5)):
        a = model.generate(batch, steps, sampler, noise=noise,
                           generator=torch.Generator().manual_seed(1))
        b = loaded.generate(batch, steps, sampler, noise=noise,
                            generator=torch.Generator().manual_seed(1))
        torch.testing.assert_close(a, b, rtol=0, atol=0)
        assert a.shape == (3, model.config.horizon, 4)


def test_paper_configuration_counts():
    counts = DiffusionPolicyModel(preset("paper", state_dim=14, action_dim=14)
                                  ).parameter_counts()
    assert counts["total"] == counts["vision_encoder"] + counts["action_head"]
    assert counts["action_head"] > 200_000_000  # the 512/1024/2048 U-Net


@pytest.mark.parametrize("channels,length,kernel,batch,stride", [
    (256, 4, 5, 1, 1), (128, 8, 5, 3, 1), (130, 7, 3, 2, 1),  # the matrix product
    (64, 16, 5, 2, 1), (256, 9, 3, 2, 2)])  # nn.Conv1d's own: few channels, a stride
def test_the_window_convolution_is_conv1d(channels, length, kernel, batch, stride):
    """WindowConv1d (unet.py) computes nn.Conv1d's output and gradients, with its
    parameters and state dict."""
    from reactvla_bench.policies.diffusion.unet import WindowConv1d

    torch.manual_seed(0)
    window = WindowConv1d(channels, 24, kernel, stride=stride, padding=kernel // 2)
    conv = torch.nn.Conv1d(channels, 24, kernel, stride=stride, padding=kernel // 2)
    conv.load_state_dict(window.state_dict())
    x = torch.randn(batch, channels, length, requires_grad=True)
    ours, theirs = window(x), conv(x)
    assert ours.shape == theirs.shape
    assert torch.allclose(ours, theirs, atol=1e-5)
    grads = torch.autograd.grad(ours.square().sum(), [x, window.weight, window.bias])
    expected = torch.autograd.grad(theirs.square().sum(), [x, conv.weight, conv.bias])
    for got, want in zip(grads, expected, strict=True):
        assert torch.allclose(got, want, atol=1e-4)
