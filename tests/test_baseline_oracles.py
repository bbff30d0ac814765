"""ACT and Diffusion Policy against closed forms and hand-computed traces, and both (with
ReactVLA) fitting one demonstration better than holding still.

Like test_reactvla_oracles.py, each test is meant to fail on a one-line bug
(benchmarks/mutation_test.py plants them)."""

from __future__ import annotations

import math

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from reactvla_bench.policies.act.configuration_act import preset as act_preset  # noqa: E402
from reactvla_bench.policies.act.modeling_act import ACT  # noqa: E402
from reactvla_bench.policies.act.policy import ACTPolicy  # noqa: E402
from reactvla_bench.policies.base import TaskSpec  # noqa: E402
from reactvla_bench.policies.common.checkpoint import save_checkpoint  # noqa: E402
from reactvla_bench.policies.diffusion.configuration_diffusion import (  # noqa: E402
    preset as dp_preset,
)
from reactvla_bench.policies.diffusion.modeling_diffusion import (  # noqa: E402
    DiffusionPolicyModel,
)
from reactvla_bench.policies.reactvla.configuration_reactvla import (  # noqa: E402
    preset as reactvla_preset,
)
from reactvla_bench.policies.reactvla.modeling_reactvla import ReactVLA  # noqa: E402

LOW = torch.tensor([-2.0, 0.5, 10.0])
HIGH = torch.tensor([2.0, 1.5, 14.0])


# ------------------------------------------------------------------------------------ ACT


def act_policy(tmp_path, coefficient: float, chunk: int) -> ACTPolicy:
    torch.manual_seed(0)
    model = ACT(act_preset("tiny", state_dim=3, action_dim=2, chunk_size=chunk,
                           n_action_steps=chunk, cameras=("top",)))
    save_checkpoint(tmp_path / "act", model, "act", model.config)
    return ACTPolicy(str(tmp_path / "act"), temporal_ensemble_coeff=coefficient)


def test_act_temporal_ensembling_follows_a_hand_computed_trace(tmp_path):
    """ACT with m = 0.5 and chunks of 3: the chunk predicted at step c says 100 c + j for step
    c + j. The action at step s is sum_i w_i p_i over the chunks still reaching s, oldest
    first, w_i = exp(-m i) / sum_k exp(-m k) (act's imitate_episodes.py, ``exp_weights``)."""
    policy = act_policy(tmp_path, 0.5, chunk=3)
    calls = []

    def scripted(batch):
        c = len(calls)
        calls.append(c)
        return torch.tensor([[[100.0 * c + j] * 2 for j in range(3)]])

    policy.model.generate = scripted
    policy.reset(TaskSpec("X", "", None, None, 10.0, 0))
    obs = {"state": np.zeros(3, np.float32),
           "images": {"top": np.zeros((policy.config.image_size,) * 2 + (3,), np.uint8)}}
    for s in range(6):
        action = policy.infer(obs)
        reaching = [c for c in range(s + 1) if s - c < 3]  # oldest first
        raw = [math.exp(-0.5 * i) for i in range(len(reaching))]
        expected = sum(w / sum(raw) * (100.0 * c + (s - c)) for w, c in zip(raw, reaching,
                                                                               strict=True))
        assert action.shape == (1, 2)
        np.testing.assert_allclose(action[0], [expected] * 2, rtol=1e-6)
    # step 5 by hand: chunks from steps 3, 4, 5 predict 302, 401, 500
    w = np.exp(-0.5 * np.arange(3))
    np.testing.assert_allclose(action[0, 0], (w / w.sum()) @ [302.0, 401.0, 500.0], rtol=1e-6)


def test_act_infers_with_the_prior_mean_and_unnormalises():
    """Inference uses z = 0, and the decoder's output goes back through the action statistics
    (min-max here, to make the map visible)."""
    torch.manual_seed(0)
    model = ACT(act_preset("tiny", state_dim=3, action_dim=3, normalization="min_max",
                           cameras=("top",))).eval()
    model.normalizer.set_stats("action", LOW, HIGH)
    seen = {}
    original = model.forward

    def record(batch, latent):
        seen["latent"] = latent
        out = original(batch, latent)
        seen["out"] = out
        return out

    model.forward = record
    batch = {"state": torch.randn(2, 3),
             "images": {"top": torch.rand(2, 3, model.config.image_size,
                                          model.config.image_size)}}
    chunk = model.generate(batch)
    assert torch.all(seen["latent"] == 0)
    torch.testing.assert_close(chunk, LOW + (seen["out"] + 1) * (HIGH - LOW) / 2)


def test_act_samples_its_training_latent_with_the_posterior_sigma():
    """The reparametrisation: z = mu + sigma eps with sigma = exp(log sigma^2 / 2) of the
    CVAE posterior; in eval mode the reparametrisation noise is the loss's first draw."""
    torch.manual_seed(0)
    model = ACT(act_preset("tiny", state_dim=3, action_dim=2, cameras=("top",),
                           image_size=16)).eval()
    batch = {"state": torch.randn(4, 3), "actions": torch.randn(4, 10, 2),
             "action_is_pad": torch.zeros(4, 10, dtype=torch.bool),
             "images": {"top": torch.rand(4, 3, 16, 16)}}
    seen = {}
    original = model.forward
    model.forward = lambda b, latent: (seen.setdefault("z", latent), original(b, latent))[1]
    torch.manual_seed(7)
    model.loss(batch)
    mu, log_var = model.encode_latent(model.normalizer.normalize("state", batch["state"]),
                                      model.normalizer.normalize("action", batch["actions"]),
                                      batch["action_is_pad"])
    torch.manual_seed(7)
    eps = torch.randn_like(mu)
    assert not torch.allclose(log_var, torch.zeros_like(log_var), atol=1e-3)
    torch.testing.assert_close(seen["z"], mu + torch.exp(0.5 * log_var) * eps)


def test_act_positions_go_to_queries_and_keys_not_values():
    """DETR's post-norm layer: with the positions added to the values as well, the output
    would change; here a position change moves the output only through the attention
    weights, which a constant value sequence makes irrelevant."""
    torch.manual_seed(0)
    model = ACT(act_preset("tiny", state_dim=3, action_dim=2, cameras=("top",),
                           dropout=0.0)).eval()
    layer = model.encoder_layers[0]
    x = torch.randn(1, 1, 32).expand(2, 5, 32)  # every token alike: attention cannot matter
    out_a = layer(x, torch.zeros(1, 5, 32))
    out_b = layer(x, torch.randn(1, 5, 32))
    torch.testing.assert_close(out_a, out_b, rtol=1e-5, atol=1e-6)


# ------------------------------------------------------------------------ Diffusion Policy


class DeltaEps(torch.nn.Module):
    """The exact epsilon-predictor for data that is always the normalised chunk ``x0``:
    eps(x_t, t) = (x_t - sqrt(abar_t) x0) / sqrt(1 - abar_t)."""

    def __init__(self, x0: torch.Tensor, alphas_cumprod: torch.Tensor):
        super().__init__()
        self.x0, self.abar = x0, alphas_cumprod

    def forward(self, x, time, cond):
        abar = self.abar[time].to(x.dtype).view(-1, 1, 1)
        return (x - abar.sqrt() * self.x0) / (1 - abar).sqrt()


def tiny_dp(**overrides) -> DiffusionPolicyModel:
    torch.manual_seed(0)
    # 64 px frames cropped to 56 give the ResNet a 2 x 2 map: at the tiny preset's 32 px the
    # map is 1 x 1 and the spatial softmax returns its centre whatever the image
    config = dp_preset("tiny", state_dim=3, action_dim=3, n_obs=1,
                       **{"cameras": ("top",), "image_size": 64, "crop_size": 56, **overrides})
    return DiffusionPolicyModel(config).eval()


def dp_obs(model, batch: int = 2, seed: int = 0) -> dict:
    g = torch.Generator().manual_seed(seed)
    size = model.config.image_size
    return {"state": torch.randn(batch, 3, generator=g),
            "images": {"top": torch.rand(batch, 3, size, size, generator=g)}}


@pytest.mark.parametrize("sampler,steps", [("ddim", 5), ("ddim", 20), ("ddpm", 20)])
def test_dp_sampling_with_the_exact_eps_returns_the_data_unnormalised(sampler, steps):
    """With the exact epsilon of a point mass at x0 every x_0 estimate is x0, so both
    samplers end exactly on it, from any noise; ``generate`` then undoes the min-max map."""
    model = tiny_dp()
    model.normalizer.set_stats("action", LOW, HIGH)
    x0 = torch.linspace(-0.8, 0.8, model.config.horizon * 3).view(1, -1, 3)
    model.unet = DeltaEps(x0, model.schedule.alphas_cumprod)
    noise = torch.randn(2, model.config.horizon, 3, generator=torch.Generator().manual_seed(1))
    chunk = model.generate(dp_obs(model), steps=steps, sampler=sampler, noise=noise,
                           generator=torch.Generator().manual_seed(2))
    torch.testing.assert_close(chunk, (LOW + (x0 + 1) * (HIGH - LOW) / 2).expand(2, -1, -1),
                               rtol=1e-4, atol=1e-4)


def test_dp_loss_is_zero_for_the_exact_eps_of_the_normalised_actions():
    """The training target is the noise added to the normalised actions: the exact predictor
    of a point mass at those actions scores zero."""
    model = tiny_dp().train()
    model.normalizer.set_stats("action", LOW, HIGH)
    actions = (LOW + torch.rand(1, model.config.horizon, 3) * (HIGH - LOW)).expand(4, -1, -1)
    x0 = (actions[:1] - (LOW + HIGH) / 2) / ((HIGH - LOW) / 2)
    model.unet = DeltaEps(x0, model.schedule.alphas_cumprod)
    loss = model.loss({**dp_obs(model, batch=4), "actions": actions})
    assert loss.item() < 1e-8
    model.unet = DeltaEps(x0 * 0.5, model.schedule.alphas_cumprod)
    assert model.loss({**dp_obs(model, batch=4), "actions": actions}).item() > 1e-3


def test_dp_conditioning_reads_the_image_and_is_deterministic_at_inference():
    """The global condition changes with the image (its keypoint features) and, in eval
    mode (centre crop), is the same on every call; in training the crop is random."""
    model = tiny_dp()
    obs = dp_obs(model)
    other = {**obs, "images": {"top": torch.rand_like(obs["images"]["top"])}}
    cond = model.global_condition(obs)
    torch.testing.assert_close(model.global_condition(obs), cond, rtol=0, atol=0)
    assert not torch.allclose(model.global_condition(other)[:, 3:], cond[:, 3:])
    torch.testing.assert_close(model.global_condition(other)[:, :3], cond[:, :3])
    model.train()
    torch.manual_seed(0)
    first = model.global_condition(obs)
    assert not torch.allclose(model.global_condition(obs), first)


# ---------------------------------------------------------- fitting one demo beats holding


def one_demo(length: int = 40, horizon: int = 8):
    """A smooth 3-joint reach: state s_t, action a_t = s_{t+3} (the position 3 steps ahead),
    as chunks of ``horizon`` actions from every step."""
    t = torch.linspace(0, 1, length + horizon + 3)[:, None]
    path = torch.cat([torch.sin(2.5 * t), 0.5 - 0.8 * t**2, torch.cos(3.0 * t) - t], 1)
    states = path[:length]
    actions = torch.stack([path[i + 3: i + 3 + horizon] for i in range(length)])
    return states, actions


def hold_error(states, actions) -> float:
    """The action error of holding still: every action of the chunk is the current state."""
    return (actions - states[:, None]).abs().mean().item()


def fit(model, loss_of, steps: int, lr: float) -> None:
    optimizer = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=0.0)
    model.train()
    for _ in range(steps):
        loss = loss_of()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    model.eval()


def frames(n: int, size: int) -> torch.Tensor:
    return torch.full((n, 3, size, size), 0.5)


def test_act_fits_one_demo_better_than_holding_still():
    states, actions = one_demo(horizon=10)
    torch.manual_seed(0)
    model = ACT(act_preset("tiny", state_dim=3, action_dim=3, chunk_size=10, n_action_steps=10,
                           cameras=("top",), image_size=16, dropout=0.0, kl_weight=1.0))
    model.normalizer.fit("state", states)
    model.normalizer.fit("action", actions.flatten(0, 1))
    batch = {"state": states, "actions": actions,
             "action_is_pad": torch.zeros(actions.shape[:2], dtype=torch.bool),
             "images": {"top": frames(len(states), 16)}}  # one constant frame: state alone
    fit(model, lambda: model.loss(batch), steps=60, lr=2e-3)
    error = (model.generate(batch) - actions).abs().mean().item()
    assert error < 0.35 * hold_error(states, actions), (error, hold_error(states, actions))


def test_diffusion_policy_fits_one_demo_better_than_holding_still():
    states, actions = one_demo(horizon=8)
    model = tiny_dp(cameras=())  # low-dimensional: the state alone
    model.normalizer.fit("state", states)
    model.normalizer.fit("action", actions.flatten(0, 1))
    batch = {"state": states, "actions": actions, "images": {}}
    fit(model, lambda: model.loss(batch), steps=700, lr=5e-3)
    chunk = model.generate(batch, sampler="ddim", steps=10,
                           generator=torch.Generator().manual_seed(0))
    error = (chunk - actions).abs().mean().item()
    assert error < 0.35 * hold_error(states, actions), (error, hold_error(states, actions))


def test_reactvla_fits_one_demo_better_than_holding_still():
    states, actions = one_demo(horizon=16)
    torch.manual_seed(0)
    instruction = "reach"
    model = ReactVLA(reactvla_preset("tiny", state_dim=3, action_dim=3, vision_encoder="none",
                                     cameras=(), instructions=(instruction,), dropout=0.0))
    model.normalizer.fit("state", states)
    model.normalizer.fit("action", actions.flatten(0, 1))
    batch = {"state": states, "actions": actions, "instruction": [instruction] * len(states)}
    fit(model, lambda: model.loss(batch).loss, steps=250, lr=3e-3)
    chunk = model.generate(batch, generator=torch.Generator().manual_seed(0))
    error = (chunk - actions).abs().mean().item()
    assert error < 0.4 * hold_error(states, actions), (error, hold_error(states, actions))


# ------------------------------------------------- the state goes through its statistics


def test_every_model_normalises_its_state_input():
    """A model with state statistics (centre c, scale k) reads state s exactly as the same
    model with identity statistics reads (s - c) / k."""
    torch.manual_seed(0)
    centre, scale = torch.tensor([0.5, -1.0, 2.0]), torch.tensor([2.0, 0.5, 4.0])
    state = torch.randn(2, 3)
    image = torch.rand(2, 3, 16, 16)
    act = ACT(act_preset("tiny", state_dim=3, action_dim=2, cameras=("top",),
                         image_size=16)).eval()
    dp = tiny_dp(cameras=())
    rv = ReactVLA(reactvla_preset("tiny", state_dim=3, action_dim=2, vision_encoder="none",
                                  cameras=(), instructions=("x",))).eval()
    zero = torch.zeros(2, act.config.latent_dim)
    readers = [
        (act, lambda s: act({"state": s, "images": {"top": image}}, zero)),
        (dp, lambda s: dp.global_condition({"state": s, "images": {}})),
        (rv, lambda s: rv.encode({"state": s, "instruction": ["x", "x"]})),
    ]
    for model, read in readers:
        normalizer = model.normalizer
        if normalizer.mode == "mean_std":  # identity: mean 0, std 1
            normalizer.set_stats("state", torch.zeros(3), torch.ones(3))
            plain = read((state - centre) / scale)
            normalizer.set_stats("state", centre, scale)
        else:  # min-max to [-1, 1], identity: [-1, 1]
            normalizer.set_stats("state", -torch.ones(3), torch.ones(3))
            plain = read((state - centre) / scale)
            normalizer.set_stats("state", centre - scale, centre + scale)
        torch.testing.assert_close(read(state), plain, rtol=1e-5, atol=1e-6)
