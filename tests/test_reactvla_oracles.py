"""ReactVLA against closed forms: a Gaussian whose Mean Flow is known exactly, Attention
Residuals computed by hand, the token layout, the time distribution, and unnormalisation.

Each test here is meant to fail on a one-line bug in imf.py, attnres.py or
modeling_reactvla.py (benchmarks/mutation_test.py plants them and reports which test caught
which)."""

from __future__ import annotations

import math

import pytest

torch = pytest.importorskip("torch")

from reactvla_bench.policies.reactvla.attnres import (  # noqa: E402
    AttnResBackbone,
    DepthMixer,
    rms_normalize,
)
from reactvla_bench.policies.reactvla.configuration_reactvla import preset  # noqa: E402
from reactvla_bench.policies.reactvla.imf import imf_loss, sample, sample_times  # noqa: E402
from reactvla_bench.policies.reactvla.modeling_reactvla import ReactVLA  # noqa: E402


class GaussianFlow:
    """The flow z_t = (1 - t) x + t e of data x ~ N(0, s^2) and noise e ~ N(0, 1), per
    coordinate. z_t ~ N(0, sigma(t)^2) with sigma(t)^2 = (1 - t)^2 s^2 + t^2, and

        v(z, t)    = E[e - x | z_t = z] = (t - (1 - t) s^2) / sigma(t)^2 * z,
        flow map   z_r = z_t * sigma(r) / sigma(t)   (the ODE dz/dt = v is linear in z),
        u(z, r, t) = (z - z_r) / (t - r) = z (1 - sigma(r) / sigma(t)) / (t - r),

    with u(z, t, t) = v(z, t) as its limit."""

    def __init__(self, s: float):
        self.s2 = s * s

    def sigma(self, t: torch.Tensor) -> torch.Tensor:
        return torch.sqrt((1 - t) ** 2 * self.s2 + t**2)

    def v(self, z: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        t = t.view(-1, *([1] * (z.dim() - 1)))
        return (t - (1 - t) * self.s2) / self.sigma(t) ** 2 * z

    def u(self, z: torch.Tensor, r: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        gap = (t - r).view(-1, *([1] * (z.dim() - 1)))
        r_b, t_b = r.view_as(gap), t.view_as(gap)
        # away from r = t the closed form; at r = t its limit v (no 0/0 in the chosen branch)
        safe_gap = torch.where(gap.abs() > 1e-9, gap, torch.ones_like(gap))
        average = z * (1 - self.sigma(r_b) / self.sigma(t_b)) / safe_gap
        return torch.where(gap.abs() > 1e-9, average, self.v(z, t))


@pytest.fixture
def flow():
    return GaussianFlow(s=0.3)


def test_the_compound_velocity_of_the_exact_average_velocity_is_the_instantaneous_one(flow):
    """iMF's V = u + (t - r) du/dt, du/dt along (v, 0, 1), equals v(z_t, t) when u is exact:
    the Mean Flow identity. A tangent along r, or along the sample's own e - x (the original
    MeanFlow target), or a wrong sign breaks it."""
    g = torch.Generator().manual_seed(0)
    x = torch.randn(64, 4, 3, generator=g, dtype=torch.float64) * 0.3
    noise = torch.randn(64, 4, 3, generator=g, dtype=torch.float64)
    t = torch.rand(64, generator=g, dtype=torch.float64) * 0.9 + 0.05
    r = t * torch.rand(64, generator=g, dtype=torch.float64)
    terms = imf_loss(lambda z, r_, t_: flow.u(z.double(), r_.double(), t_.double()),
                     x.double(), noise.double(), r, t)
    z_t = (1 - t.view(-1, 1, 1)) * x + t.view(-1, 1, 1) * noise
    torch.testing.assert_close(terms.compound.double(), flow.v(z_t, t), rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(terms.u.double(), flow.u(z_t, r, t), rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(terms.target.double(), noise - x)


@pytest.mark.parametrize("steps", [1, 2, 5])
def test_the_sampler_reproduces_the_exact_flow_map(flow, steps):
    """With the exact u, Mean Flow sampling from t = 1 lands on z_0 = e * sigma(0) / sigma(1)
    = s e at any step count; Euler on v (the instantaneous sampler) does not at few steps."""
    noise = torch.randn(32, 4, 3, generator=torch.Generator().manual_seed(1),
                        dtype=torch.float64)
    out = sample(lambda z, r, t: flow.u(z, r.double(), t.double()), noise, steps)
    torch.testing.assert_close(out, noise * 0.3, rtol=1e-6, atol=1e-9)
    if steps <= 2:
        euler = sample(lambda z, r, t: flow.u(z, r.double(), t.double()), noise, steps,
                       instantaneous=True)
        assert (euler - noise * 0.3).abs().max() > 0.05


def test_time_sampling_follows_the_reference_distribution():
    """r = t is set before the sort (reference ``_sample_tr``): on the flow-matching half t
    is a single logit-normal draw with the configured mu and sigma; on the other half (r, t)
    is a sorted pair of independent draws."""
    n = 40_000
    r, t = sample_times(n, -0.4, 1.0, 0.5, torch.Generator().manual_seed(0))
    assert torch.all(r <= t)
    half = n // 2
    assert torch.all(r[:half] == t[:half]) and torch.all(r[half:] < t[half:])
    logits = torch.logit(t[:half].double())
    assert abs(logits.mean().item() + 0.4) < 0.03  # standard error 0.007
    assert abs(logits.std().item() - 1.0) < 0.03
    # The sorted pair: max and min of two N(mu, 1) draws, means mu +- 1/sqrt(pi).
    assert abs(torch.logit(t[half:].double()).mean().item() - (-0.4 + 1 / math.sqrt(math.pi))
               ) < 0.03
    assert abs(torch.logit(r[half:].double()).mean().item() - (-0.4 - 1 / math.sqrt(math.pi))
               ) < 0.03
    # Another sigma shows up in the spread.
    _, wide = sample_times(n, -0.4, 2.0, 0.5, torch.Generator().manual_seed(0))
    assert abs(torch.logit(wide[:half].double()).std().item() - 2.0) < 0.06


def nonzero_backbone(seed: int = 0) -> AttnResBackbone:
    torch.manual_seed(seed)
    backbone = AttnResBackbone(8, 2, 2, 2, 16, 0.0, 10000.0, 1e-6).double().eval()
    with torch.no_grad():
        for layer in backbone.sublayers:
            layer.mixer.pseudo_query.normal_(std=1.0)
    return backbone


def test_attention_residuals_by_hand():
    """The backbone against the formula with non-zero pseudo-queries: before sublayer m,
    h_m = sum_j softmax_j(q_m . RMSNorm(v_j)) v_j over the branches so far; each sublayer's
    output f_m(RMSNorm(h_m)) is a new branch; the output is the sum of all branches."""
    backbone = nonzero_backbone()
    x = torch.randn(2, 5, 8, dtype=torch.float64)
    branches = [x]
    for layer in backbone.sublayers:
        q = layer.mixer.pseudo_query
        logits = torch.stack([(rms_normalize(v, 1e-6) * q).sum(-1) for v in branches])
        alpha = torch.softmax(logits, dim=0)  # (n, B, L)
        h = sum(a[..., None] * v for a, v in zip(alpha, branches, strict=True))
        branches.append(layer.function(layer.norm(h)))
    torch.testing.assert_close(backbone(x), sum(branches), rtol=1e-10, atol=1e-12)


def test_depth_weights_ignore_the_scale_of_a_branch():
    """The keys are RMS-normalised, so rescaling one branch leaves the weights unchanged (and
    the mixture changes only through that branch's value)."""
    mixer = DepthMixer(8, 1e-9).double()
    with torch.no_grad():
        mixer.pseudo_query.normal_(generator=torch.Generator().manual_seed(3))
    branches = torch.randn(4, 2, 3, 8, dtype=torch.float64)
    scaled = branches.clone()
    scaled[2] *= 37.0
    torch.testing.assert_close(mixer.weights(scaled), mixer.weights(branches))
    weights = mixer.weights(branches)
    assert not torch.allclose(weights, torch.full_like(weights, 0.25), atol=1e-3)
    expected = (weights[..., None] * scaled).sum(0)
    torch.testing.assert_close(mixer(scaled), expected)


INSTRUCTION = "insert the peg"


def state_model(**overrides) -> ReactVLA:
    torch.manual_seed(0)
    config = preset("tiny", state_dim=4, action_dim=3, instructions=(INSTRUCTION,),
                    vision_encoder="none", cameras=(), **overrides)
    return ReactVLA(config).double().eval()


def state_batch(batch: int = 2) -> dict:
    return {"state": torch.randn(batch, 4, dtype=torch.float64,
                                 generator=torch.Generator().manual_seed(5)),
            "instruction": [INSTRUCTION] * batch}


def test_the_token_sequence_is_r_then_t_then_conditioning_then_actions():
    """The backbone reads [phi(r), phi(t), W_c C, W_a z_t] (paper, method section)."""
    model = state_model()
    seen = {}
    handle = model.transformer.backbone.register_forward_pre_hook(
        lambda module, args: seen.setdefault("tokens", args[0]))
    batch = state_batch()
    condition = model.encode(batch)
    z = torch.randn(2, model.config.horizon, 3, dtype=torch.float64)
    r, t = torch.tensor([0.1, 0.2], dtype=torch.float64), torch.tensor([0.7, 0.9],
                                                                       dtype=torch.float64)
    model.transformer(z, r, t, condition)
    handle.remove()
    tokens = seen["tokens"]
    transformer = model.transformer
    phi = lambda times: transformer.time_projection(transformer.time_embedding(times))  # noqa
    torch.testing.assert_close(tokens[:, 0], phi(r))
    torch.testing.assert_close(tokens[:, 1], phi(t))
    torch.testing.assert_close(tokens[:, 2:2 + condition.shape[1]], condition)
    torch.testing.assert_close(tokens[:, -model.config.horizon:],
                               transformer.action_projection(z))


def test_generate_samples_the_flow_map_and_unnormalises(flow):
    """With the network replaced by the Gaussian's exact u, ``generate`` returns the exact
    flow map of its noise, s e, mapped back through non-identity action statistics:
    low + (s e + 1) (high - low) / 2 (min-max to [-1, 1] undone)."""
    model = state_model()
    low = torch.tensor([-2.0, 0.5, 10.0], dtype=torch.float64)
    high = torch.tensor([2.0, 1.5, 14.0], dtype=torch.float64)
    model.normalizer.set_stats("action", low, high)
    # the network itself replaced: generate's every path to it (the grid's time tokens
    # included) ends in the exact u of the times it is given
    model.transformer.forward = lambda z, r, t, condition, time_tokens=None: flow.u(z, r, t)
    noise = torch.randn(2, model.config.horizon, 3, dtype=torch.float64,
                        generator=torch.Generator().manual_seed(2))
    for steps in (1, 2):
        chunk = model.generate(state_batch(), steps=steps, noise=noise)
        torch.testing.assert_close(chunk, low + (0.3 * noise + 1) * (high - low) / 2)


def test_the_loss_normalises_the_actions_it_regresses():
    """The training target is e - x with x the min-max normalised actions."""
    model = state_model().float()
    low, high = torch.tensor([-2.0, 0.5, 10.0]), torch.tensor([2.0, 1.5, 14.0])
    model.normalizer.set_stats("action", low, high)
    batch = {**state_batch(), "state": state_batch()["state"].float()}
    actions = low + torch.rand(2, model.config.horizon, 3) * (high - low)
    batch["actions"] = actions
    generator = torch.Generator().manual_seed(0)
    terms = model.loss(batch, generator)
    generator.manual_seed(0)
    torch.randn(2, 2, generator=generator)  # the time draws come first
    noise = torch.randn(actions.shape, generator=generator)
    normalised = (actions - (low + high) / 2) / ((high - low) / 2)
    torch.testing.assert_close(terms.target, noise - normalised, rtol=1e-5, atol=1e-5)


def test_the_paper_preset_samples_times_as_the_paper_says():
    """Paper, appendix (training): r, t logit-normal with mu = -0.4, sigma = 1.0, r = t with
    probability 0.5; the model draws its times from these fields."""
    config = preset("paper")
    assert (config.time_mu, config.time_sigma, config.flow_matching_fraction) == (-0.4, 1.0,
                                                                                  0.5)
    model = state_model()
    seen = {}
    original = model.transformer.forward

    def record(z, r, t, condition):
        seen.setdefault("r", r), seen.setdefault("t", t)
        return original(z, r, t, condition)

    model.transformer.forward = record
    batch = {**state_batch(1024), "state": state_batch(1024)["state"].float()}
    batch["actions"] = torch.zeros(1024, model.config.horizon, 3)
    model.float().loss(batch, torch.Generator().manual_seed(0))
    # the first call is v_theta = u(z, t, t): t of the whole batch
    logits = torch.logit(seen["t"][:512].double())
    assert abs(logits.mean().item() - config.time_mu) < 0.12
    assert abs(logits.std().item() - config.time_sigma) < 0.12
