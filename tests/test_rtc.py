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
    GUIDANCE,
    eps_guidance,
    guidance_target,
    sample_diffusion_guided,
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


@pytest.mark.parametrize("guidance", GUIDANCE)
def test_guided_flow_sampling_is_exact_for_the_oracle(guidance):
    # capped = pigdm here: the cap binds only at t = 1 (tau = 0, w = beta), where this
    # oracle's posterior mean does not depend on z (its Jacobian (1 - t) / s_t^2 is 0)
    torch.manual_seed(0)
    noise = torch.randn(256, H, 1)
    check_oracle_samples(sample_flow_guided(flow_oracle, noise, 20, Y, W, UNCLIPPED,
                                            guidance))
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


def oracle_schedule():
    from reactvla_bench.policies.diffusion.schedulers import NoiseSchedule

    return NoiseSchedule(100, clip_sample=None)


@pytest.mark.parametrize("sampler", ["ddim", "ddpm"])
@pytest.mark.parametrize("guidance", GUIDANCE)
def test_the_policies_diffusion_sampler_is_exact_for_the_oracle(sampler, guidance):
    # Diffusion Policy's guided sampler (guidance.sample_diffusion_guided). Measured at 50
    # steps of 100 (leading spacing, first timestep 98, tau = 0.015): capped binds there
    # alone (L w = 1.88 with DDIM, 2.51 with DDPM), where the posterior mean's Jacobian is
    # a = 0.015, and the prefix still lands within 3e-7.
    schedule = oracle_schedule()
    torch.manual_seed(0)
    noise = torch.randn(256, H, 1)

    def eps_fn(x, t):
        return eps_oracle(x, float(schedule.alphas_cumprod[t]))

    samples = sample_diffusion_guided(eps_fn, schedule, noise, 50, sampler, Y, W, UNCLIPPED,
                                      guidance, torch.Generator().manual_seed(0))
    check_oracle_samples(samples, 1e-3)
    if sampler == "ddim" and guidance == "pigdm":  # today's formula, to the last bit
        assert torch.equal(samples, ddim_sample(eps_oracle, noise, 50, (Y, W, UNCLIPPED)))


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


# ----------------------------------------------------- the policies: n_action_steps, guidance


def reactvla_policy(folder, **kwargs):
    """ReactVLA's policy on a tiny randomly initialised model (tests/test_reactvla.py's
    tiny_model: horizon 16), saved to ``folder``; the state alone, no images."""
    from test_reactvla import INSTRUCTION, tiny_model

    from reactvla_bench.policies.base import TaskSpec
    from reactvla_bench.policies.reactvla.checkpoint import save_checkpoint
    from reactvla_bench.policies.reactvla.policy import ReactVLAPolicy

    model = tiny_model(vision_encoder="none", cameras=())
    _stats(model.normalizer)
    save_checkpoint(folder, model, model.config)
    policy = ReactVLAPolicy(str(folder), **kwargs)
    policy.reset(TaskSpec("test", INSTRUCTION, None, None, 50.0, seed=0))
    return policy, {"state": np.linspace(-1, 1, 16, dtype=np.float32)}


def diffusion_policy(folder, **kwargs):
    """Diffusion Policy's on a tiny random model with the reference's horizon 16 and n_obs 2,
    so at most 16 - 2 + 1 = 15 executable actions; the state alone, DDIM's 5 steps."""
    from reactvla_bench.policies.base import TaskSpec
    from reactvla_bench.policies.common.checkpoint import save_checkpoint
    from reactvla_bench.policies.diffusion.configuration_diffusion import preset
    from reactvla_bench.policies.diffusion.modeling_diffusion import DiffusionPolicyModel
    from reactvla_bench.policies.diffusion.policy import DiffusionPolicy

    torch.manual_seed(0)
    config = preset("tiny", state_dim=5, action_dim=4, cameras=(), horizon=16,
                    sampler="ddim", inference_steps=5)
    model = DiffusionPolicyModel(config)
    model.normalizer.set_stats("action", torch.full((4,), -3.0), torch.full((4,), 7.0))
    save_checkpoint(folder, model, "diffusion", config)
    policy = DiffusionPolicy(str(folder), **kwargs)
    policy.reset(TaskSpec("test", "", None, None, 50.0, seed=0))
    return policy, {"state": np.linspace(-1, 1, 5, dtype=np.float32)}


POLICIES = {"reactvla": (reactvla_policy, 16, 16, 16), "diffusion": (diffusion_policy, 15, 16, 4)}


@pytest.mark.parametrize("name", list(POLICIES))
def test_n_action_steps_returns_the_full_horizon_from_infer_and_infer_guided(name, tmp_path):
    make, most, horizon, action_dim = POLICIES[name]
    policy, obs = make(tmp_path / "ck", n_action_steps=most)
    prefix = np.full((3, action_dim), 0.5, np.float32)
    weights = np.array([1.0, 1.0, 0.5], np.float32)
    assert policy.infer(obs).shape == (most, action_dim)
    for guidance in GUIDANCE:
        chunk = policy.infer_guided(obs, prefix, weights, 5.0, guidance=guidance)
        assert chunk.shape == (most, action_dim) and np.isfinite(chunk).all()
    assert policy.infer_guided(obs, prefix, weights, 5.0).shape == (most, action_dim)
    # the checkpoint's default is unchanged
    default, obs = make(tmp_path / "default")
    assert default.infer(obs).shape == (default.config.n_action_steps, action_dim)
    assert default.infer_guided(obs, prefix, weights, 5.0).shape == \
        (default.config.n_action_steps, action_dim)


@pytest.mark.parametrize("name", list(POLICIES))
@pytest.mark.parametrize("bad", [0, -1, "oops", 2.5, True])
def test_n_action_steps_out_of_range_is_refused_in_one_line(name, bad, tmp_path):
    make, most, _, _ = POLICIES[name]
    for value in (bad, most + 1):
        with pytest.raises(ValueError, match=f"n_action_steps must be an integer in 1..{most}") \
                as error:
            make(tmp_path / f"ck{value}", n_action_steps=value)
        assert "\n" not in str(error.value)


@pytest.mark.parametrize("name", list(POLICIES))
def test_an_unknown_guidance_is_refused_in_one_line(name, tmp_path):
    make, _, _, action_dim = POLICIES[name]
    policy, obs = make(tmp_path / "ck")
    noise = policy.generator.get_state()
    with pytest.raises(ValueError, match="guidance must be one of capped, pigdm, got 'pi'"):
        policy.infer_guided(obs, np.zeros((2, action_dim), np.float32), np.ones(2, np.float32),
                            5.0, guidance="pi")
    assert torch.equal(policy.generator.get_state(), noise)  # refused before any draw


@pytest.mark.parametrize("name", list(POLICIES))
@pytest.mark.parametrize("weight, beta, atol", [
    (1.0, 0.0, 1e-5),  # no guidance weight: plain inference, to the autograd's rounding
    # a prefix that weighs nothing, what lets rtc and hard call infer there (hard masking
    # at d_hat = 0): the same draws and the same floats, bit for bit
    (0.0, 5.0, 0.0),
])
def test_guided_inference_that_cannot_pull_is_plain_inference(name, weight, beta, atol,
                                                               tmp_path):
    make, most, _, action_dim = POLICIES[name]
    policy, obs = make(tmp_path / "ck", n_action_steps=most)
    chunks = []
    for guided in (False, True):
        policy.generator.manual_seed(0)
        policy.history.clear()
        chunks.append(policy.infer_guided(obs, np.full((3, action_dim), 9.0, np.float32),
                                          np.full(3, weight, np.float32), beta) if guided
                      else policy.infer(obs))
    np.testing.assert_allclose(chunks[1], chunks[0], rtol=0, atol=atol)


def test_diffusion_pigdm_is_the_models_guided_generate(tmp_path):
    # ``pigdm`` through the policy is DiffusionPolicyModel.generate(guidance=...) exactly;
    # ``capped`` differs where its cap binds: 20 DDIM steps of the tiny schedule's 20 start at
    # tau ~ 0.01, where an unclipped weight makes L w far above 1
    policy, obs = diffusion_policy(tmp_path / "ck", n_action_steps=15, inference_steps=20)
    prefix = np.full((3, 4), 4.0, np.float32)
    weights = np.array([1.0, 1.0, 0.5], np.float32)

    def guided(guidance):
        policy.generator.manual_seed(0)
        policy.history.clear()
        return policy.infer_guided(obs, prefix, weights, UNCLIPPED, guidance=guidance)

    got = guided("pigdm")
    policy.generator.manual_seed(0)
    policy.history.clear()
    target, mask = guidance_target(policy.model.normalizer.normalize, prefix, weights, 16, 1,
                                   torch.device("cpu"))
    sequence = policy.model.generate(policy.batch(obs), 20, "ddim", generator=policy.generator,
                                     guidance=(target, mask, UNCLIPPED))
    np.testing.assert_array_equal(got, sequence[0, 1:16].numpy())
    assert np.abs(guided("capped") - got).max() > 1e-3


@pytest.mark.parametrize("name", list(POLICIES))
def test_the_policies_default_guidance_is_capped(name, tmp_path):
    # where the cap binds (ReactVLA: 1 step, t = 1 -> 0, kappa 5 against 1; Diffusion: 20
    # of 20 steps, the first at tau ~ 0.01 with an unclipped weight), the default is capped
    make, most, _, action_dim = POLICIES[name]
    steps, beta = (1, 5.0) if name == "reactvla" else (20, UNCLIPPED)
    policy, obs = make(tmp_path / "ck", n_action_steps=most, inference_steps=steps)
    prefix = np.full((3, action_dim), 4.0, np.float32)
    weights = np.ones(3, np.float32)
    chunks = {}
    for guidance in (None, *GUIDANCE):
        policy.generator.manual_seed(0)
        policy.history.clear()
        rule = {} if guidance is None else {"guidance": guidance}
        chunks[guidance] = policy.infer_guided(obs, prefix, weights, beta, **rule)
    np.testing.assert_array_equal(chunks[None], chunks["capped"])
    assert np.abs(chunks["capped"] - chunks["pigdm"]).max() > 1e-3
