"""Real-time chunking: the soft mask and the guidance weight against the authors' formulas,
and the guided samplers against a closed-form oracle, a unit Gaussian prior, for which
RTC's guidance (a pseudo-inverse guidance whose constant is that prior's posterior
variance) is exact: guided to the prefix with the weight unclipped, every sample's first
actions equal the prefix, and the rest keep the prior."""

from __future__ import annotations

import math

import numpy as np
import pytest

from reactvla_bench.executors.rtc import guidance_weight, prefix_weights

torch = pytest.importorskip("torch")

from reactvla_bench.policies.common.guidance import (  # noqa: E402
    eps_guidance,
    guidance_target,
    sample_flow_guided,
)

E = math.e


def test_prefix_weights_follow_the_reference_docstring_and_schedules():
    # real-time-chunking-kinetix src/model.py get_prefix_weights: start=2, end=6, total=10
    linear = [1, 1, 4 / 5, 3 / 5, 2 / 5, 1 / 5, 0, 0, 0, 0]
    np.testing.assert_allclose(prefix_weights(2, 6, 10, "linear"), linear)
    np.testing.assert_allclose(prefix_weights(2, 6, 10, "exp"),
                               [w * (math.exp(w) - 1) / (E - 1) for w in linear])
    np.testing.assert_allclose(prefix_weights(2, 6, 10, "ones"), [1] * 6 + [0] * 4)
    np.testing.assert_allclose(prefix_weights(2, 6, 10, "zeros"), [1, 1] + [0] * 8)
    # end below start: start is pushed down to end; end 0 ignores the prefix
    np.testing.assert_allclose(prefix_weights(5, 3, 6, "exp"), [1, 1, 1, 0, 0, 0])
    np.testing.assert_allclose(prefix_weights(3, 0, 4, "exp"), [0, 0, 0, 0])
    # no delay: the first weight is not 1 (the reference's own edge case)
    np.testing.assert_allclose(prefix_weights(0, 8, 8, "linear"),
                               [8 / 9, 7 / 9, 6 / 9, 5 / 9, 4 / 9, 3 / 9, 2 / 9, 1 / 9])
    with pytest.raises(ValueError, match="schedule"):
        prefix_weights(1, 2, 3, "cosine")


def test_guidance_weight_is_the_papers_clipped_constant():
    # tau = 0, .2, .4, .6, .8 (the reference's 5 flow steps) with beta = 5
    expected = [5.0, 4.25, 13 / 6, 13 / 6, 4.25]
    got = [guidance_weight(tau, 5.0) for tau in (0.0, 0.2, 0.4, 0.6, 0.8)]
    np.testing.assert_allclose(got, expected, rtol=1e-12)
    assert guidance_weight(0.5, 1.0) == 1.0  # clipped: 1 * (0.25 + 0.25) / 0.25 = 2
    assert guidance_weight(1.0, 5.0) == 5.0  # the constant's limit, clipped
    assert guidance_weight(0.3, 1e9) == pytest.approx(guidance_weight(0.7, 1e9))


H, P = 8, 4
MU = torch.linspace(-1.0, 1.0, H)[None, :, None]  # the prior's mean, N(MU, I)
Y = torch.tensor([2.0, -1.5, 0.5, 1.0, 0.0, 0.0, 0.0, 0.0])[None, :, None]
W = torch.zeros(1, H, 1)
W[0, :P] = 1.0
UNCLIPPED = 1e9


def flow_oracle(z, r, t):
    """E[noise - x | z_t] for x ~ N(MU, I), z_t = (1 - t) x + t e (ReactVLA's convention)."""
    t = t[:, None, None]
    mean = MU + (1 - t) * (z - (1 - t) * MU) / ((1 - t) ** 2 + t ** 2)
    return (z - mean) / t


def check_oracle_samples(samples: torch.Tensor, tolerance: float = 1e-4) -> None:
    x = samples[..., 0]
    assert (x[:, :P] - Y[0, :P, 0]).abs().max() < tolerance  # the prefix, every sample
    assert (x[:, P:].mean(0) - MU[0, P:, 0]).abs().max() < 0.2  # the rest: the prior
    assert 0.75 < x[:, P:].std(0).mean() < 1.2


def test_guided_flow_sampling_is_exact_for_the_oracle():
    torch.manual_seed(0)
    noise = torch.randn(256, H, 1)
    check_oracle_samples(sample_flow_guided(flow_oracle, noise, 20, Y, W, UNCLIPPED))
    # unguided (beta 0), the prefix is the prior's: nowhere near Y
    free = sample_flow_guided(flow_oracle, noise, 20, Y, W, 0.0)[..., 0]
    assert (free[:, :P] - Y[0, :P, 0]).abs().mean() > 0.5


def ddim_sample(eps_fn, noise, steps: int, guidance=None):
    from reactvla_bench.policies.diffusion.schedulers import NoiseSchedule

    schedule = NoiseSchedule(100, clip_sample=None)
    x = noise
    ratio = schedule.timesteps // steps
    for t in schedule.inference_timesteps(steps):
        abar = float(schedule.alphas_cumprod[t])
        if guidance is None:
            eps = eps_fn(x, abar)
        else:
            eps = eps_guidance(lambda x_t, abar=abar: eps_fn(x_t, abar), x, abar, *guidance)
        x = schedule.ddim_step(eps, t, x, t - ratio)
    return x


def eps_oracle(x, abar):
    """E[eps | x_t] for x0 ~ N(MU, I), x_t = a x0 + b eps (a^2 + b^2 = 1)."""
    a, b = abar ** 0.5, (1 - abar) ** 0.5
    mean = MU + a * (x - a * MU)
    return (x - a * mean) / b


def test_guided_diffusion_sampling_is_exact_for_the_oracle():
    torch.manual_seed(0)
    noise = torch.randn(256, H, 1)
    check_oracle_samples(ddim_sample(eps_oracle, noise, 50, (Y, W, UNCLIPPED)), 1e-3)
    free = ddim_sample(eps_oracle, noise, 50)[..., 0]
    assert (free[:, :P] - Y[0, :P, 0]).abs().mean() > 0.5


def test_the_target_is_normalised_and_placed_at_the_executed_index():
    from reactvla_bench.policies.common.normalize import Normalizer

    normalizer = Normalizer({"action": 2})
    normalizer.set_stats("action", torch.tensor([0.0, -4.0]), torch.tensor([2.0, 0.0]))
    prefix = np.array([[1.0, -2.0], [2.0, 0.0], [0.0, -4.0]], np.float32)
    weights = np.array([1.0, 0.5, 0.25], np.float32)
    target, mask = guidance_target(normalizer.normalize, prefix, weights, horizon=6,
                                   offset=1, device=torch.device("cpu"))
    assert target.shape == (1, 6, 2) and mask.shape == (1, 6, 1)
    np.testing.assert_allclose(target[0, 1:4].numpy(), [[0, 0], [1, 1], [-1, -1]])
    np.testing.assert_allclose(mask[0, :, 0].numpy(), [0, 1, 0.5, 0.25, 0, 0])
    assert not target[0, [0, 4, 5]].any()
    # a prefix longer than the horizon is cut
    target, mask = guidance_target(normalizer.normalize, np.ones((9, 2)), np.ones(9), 4, 1,
                                   torch.device("cpu"))
    assert mask[0, :, 0].tolist() == [0, 1, 1, 1]


def _stats(normalizer):
    # a non-trivial normalisation: a policy that forgot to normalise the prefix (or to
    # unnormalise the result) misses the prefix by far
    normalizer.set_stats("action", torch.full((16,), -3.0), torch.full((16,), 7.0))


def test_reactvla_guided_generation_meets_the_prefix_in_env_units():
    from test_reactvla import obs_batch, tiny_model

    model = tiny_model(vision_encoder="none", cameras=()).eval()
    _stats(model.normalizer)
    horizon = model.config.horizon
    mean = torch.zeros(1, horizon, 16)

    def oracle(condition):  # the unit Gaussian around 0 in the model's normalised space
        def velocity(z, r, t):
            t = t[:, None, None]
            return (z - (mean + (1 - t) * (z - (1 - t) * mean) / ((1 - t) ** 2 + t ** 2))) / t
        return velocity

    model.velocity = oracle
    prefix = torch.linspace(-2.0, 6.0, 3 * 16).view(1, 3, 16)  # env units
    weights = torch.zeros(1, horizon, 1)
    weights[0, :3] = 1.0
    target = torch.zeros(1, horizon, 16)
    target[:, :3] = model.normalizer.normalize("action", prefix)
    chunk = model.generate_guided(obs_batch(model.config, batch=1), target, weights,
                                  UNCLIPPED, steps=20,
                                  generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(chunk[:, :3], prefix, atol=1e-3, rtol=0)


def test_diffusion_guided_generation_meets_the_prefix_in_env_units():
    from test_diffusion import dp_batch, tiny_dp

    model = tiny_dp().eval()
    model.normalizer.set_stats("action", torch.full((4,), -3.0), torch.full((4,), 7.0))
    model.schedule.clip_sample = None  # the oracle's samples are not bounded
    cfg = model.config
    schedule = model.schedule

    class Oracle(torch.nn.Module):
        def forward(self, x, time, cond):
            abar = float(schedule.alphas_cumprod[int(time[0])])
            a, b = abar ** 0.5, (1 - abar) ** 0.5
            return (x - a * (a * x)) / b  # x0 ~ N(0, I)

    model.unet = Oracle()
    prefix = torch.linspace(-2.0, 6.0, 3 * 4).view(1, 3, 4)
    weights = torch.zeros(1, cfg.horizon, 1)
    weights[0, 1:4] = 1.0
    target = torch.zeros(1, cfg.horizon, 4)
    target[:, 1:4] = model.normalizer.normalize("action", prefix)
    sequence = model.generate(dp_batch(cfg, batch=1), cfg.train_timesteps, "ddim",
                              generator=torch.Generator().manual_seed(0),
                              guidance=(target, weights, UNCLIPPED))
    torch.testing.assert_close(sequence[:, 1:4], prefix, atol=1e-2, rtol=0)
