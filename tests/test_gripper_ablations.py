"""Diffusion Policy's gripper ablations (issue: baselines trained until they stop improving):
the action margin that moves "open" off the clipping boundary, the readings the model does
not see, and the noise on readings in training only; each against a hand-worked case."""

from __future__ import annotations

import pytest

torch = pytest.importorskip("torch")

from reactvla_bench.policies.common.normalize import Normalizer, fit_normalizer  # noqa: E402
from reactvla_bench.policies.diffusion.configuration_diffusion import preset  # noqa: E402
from reactvla_bench.policies.diffusion.modeling_diffusion import (  # noqa: E402
    DiffusionPolicyModel,
)


def model_with(**overrides) -> DiffusionPolicyModel:
    torch.manual_seed(0)
    return DiffusionPolicyModel(preset("tiny", cameras=(), state_dim=4, action_dim=3,
                                       **overrides))


class Demos:  # what fit_normalizer reads of a DemoDataset
    # action 0 over [-2, 2], action 1 over [0, 1] (a gripper, 1 = open), action 2 constant
    actions = torch.tensor([[-2.0, 0.0, 5.0], [2.0, 1.0, 5.0], [0.0, 0.5, 5.0]])
    states = torch.tensor([[0.0, 0.0, 0.0, 0.0], [1.0, 1.0, 1.0, 1.0]])
    env_states = None


def test_a_margin_maps_the_range_inside_the_clipping_on_the_named_indices_only():
    model = model_with(action_margin=0.25, action_margin_dims=(1,))
    fit_normalizer(model.normalizer, Demos(), model.normalizer_margins())
    out = model.normalizer.normalize("action", torch.tensor([[2.0, 1.0, 5.0],
                                                             [-2.0, 0.0, 5.0]]))
    # [0, 1] widened by a quarter of its width each side is [-0.25, 1.25]: 1 (open) maps
    # to (1 - 0.5) / 0.75 = 2/3 = 1 / (1 + 2 * 0.25); index 0, not named, keeps +-1; the
    # constant index keeps its rule (scale 1, maps to 0)
    torch.testing.assert_close(out, torch.tensor([[1.0, 2 / 3, 0.0], [-1.0, -2 / 3, 0.0]]))
    back = model.normalizer.unnormalize("action", out)
    torch.testing.assert_close(back, torch.tensor([[2.0, 1.0, 5.0], [-2.0, 0.0, 5.0]]))


def test_a_margin_on_no_named_index_widens_every_one_and_none_by_default():
    wide = model_with(action_margin=0.5)
    fit_normalizer(wide.normalizer, Demos(), wide.normalizer_margins())
    out = wide.normalizer.normalize("action", torch.tensor([[2.0, 1.0, 5.0]]))
    torch.testing.assert_close(out, torch.tensor([[0.5, 0.5, 0.0]]))
    plain = model_with()
    fit_normalizer(plain.normalizer, Demos(), plain.normalizer_margins())
    out = plain.normalizer.normalize("action", torch.tensor([[2.0, 1.0, 5.0]]))
    torch.testing.assert_close(out, torch.tensor([[1.0, 1.0, 0.0]]))


def test_a_margin_is_refused_for_mean_std_normalisation():
    normalizer = Normalizer({"action": 2}, mode="mean_std")
    with pytest.raises(ValueError, match="min-max"):
        normalizer.widen("action", 0.1)


def condition(model: DiffusionPolicyModel, state: torch.Tensor) -> torch.Tensor:
    return model.global_condition({"state": state, "images": {}})


def test_dropped_readings_do_not_reach_the_model_in_training_or_at_inference():
    model = model_with(state_drop=(1, 3))
    fit_normalizer(model.normalizer, Demos())
    state = torch.rand(5, model.config.n_obs, 4)
    moved = state.clone()
    moved[..., 1] += 0.7
    moved[..., 3] -= 0.4
    other = state.clone()
    other[..., 0] += 0.7
    for mode in (model.train, model.eval):
        mode()
        base = condition(model, state)
        assert torch.equal(condition(model, moved), base)
        assert not torch.equal(condition(model, other), base)
    # the condition's dropped entries are 0, the others the normalised readings
    per_step = condition(model, state).view(5, model.config.n_obs, 4)
    assert torch.equal(per_step[..., [1, 3]], torch.zeros(5, model.config.n_obs, 2))
    torch.testing.assert_close(per_step[..., [0, 2]],
                               model.normalizer.normalize("state", state)[..., [0, 2]])


def test_noise_on_readings_in_training_only_on_the_named_indices_at_its_size():
    model = model_with(state_noise=0.3, state_noise_dims=(2,))
    fit_normalizer(model.normalizer, Demos())
    state = torch.rand(4000, model.config.n_obs, 4)
    clean = model.normalizer.normalize("state", state)
    model.train()
    torch.manual_seed(1)
    noisy = condition(model, state).view(clean.shape)
    gap = noisy - clean
    assert torch.equal(gap[..., [0, 1, 3]], torch.zeros_like(gap[..., [0, 1, 3]]))
    assert abs(gap[..., 2].std().item() - 0.3) < 0.02  # 8000 draws: sd of the sd ~0.0024
    assert abs(gap[..., 2].mean().item()) < 0.02
    model.eval()
    torch.testing.assert_close(condition(model, state).view(clean.shape), clean)


@pytest.mark.parametrize("overrides, message", [
    ({"action_margin": -0.1}, "action_margin must be a finite number >= 0"),
    ({"action_margin": float("nan")}, "action_margin must be a finite number >= 0"),
    ({"state_noise": 0.2}, "needs the state indices"),
    ({"state_drop": (1, 1)}, "names an index twice"),
    ({"state_drop": (4,)}, "beyond the 4 dimensions"),
    ({"action_margin_dims": (-1,)}, "must be indices"),
    ({"state_noise_dims": (0.5,), "state_noise": 0.1}, "must be indices"),
])
def test_ablation_settings_that_cannot_be_are_refused_in_one_line(overrides, message):
    with pytest.raises(ValueError, match=message):
        preset("tiny", cameras=(), state_dim=4, action_dim=3, **overrides)


def test_a_checkpoint_keeps_the_widened_range_and_the_settings(tmp_path):
    from reactvla_bench.policies.common.checkpoint import save_checkpoint
    from reactvla_bench.policies.diffusion.checkpoint import load_checkpoint

    model = model_with(action_margin=0.25, action_margin_dims=(1,), state_drop=(3,))
    fit_normalizer(model.normalizer, Demos(), model.normalizer_margins())
    save_checkpoint(tmp_path / "ck", model, "diffusion", model.config)
    loaded, _ = load_checkpoint(tmp_path / "ck")
    assert loaded.config.state_drop == (3,) and loaded.config.action_margin_dims == (1,)
    action = torch.tensor([[2.0, 1.0, 5.0]])
    torch.testing.assert_close(loaded.normalizer.normalize("action", action),
                               model.normalizer.normalize("action", action))


def test_training_fits_the_widened_range_and_saves_it(tmp_path):
    import h5py

    from reactvla_bench.collect import collect
    from reactvla_bench.policies.diffusion.checkpoint import load_checkpoint
    from reactvla_bench.policies.diffusion.training import train

    demos = tmp_path / "demos.hdf5"
    collect("RoboIMI-Transfer-v0", 1, demos, env_kwargs={"max_episode_steps": 40},
            keep_failed=True, progress=False)
    with h5py.File(demos) as file:
        actions = torch.from_numpy(file["data/demo_0/actions"][()]).float()
    low, high = actions.min(0).values, actions.max(0).values
    width = high - low
    named = tuple(torch.nonzero(width > 1e-3).flatten()[:2].tolist())  # two that move
    assert len(named) == 2
    folder = train([str(demos)], str(tmp_path / "ck"), config_name="tiny", steps=1,
                   progress=False, cameras=(), action_margin=0.2,
                   action_margin_dims=named).checkpoint
    model, _ = load_checkpoint(folder)
    norm = model.normalizer
    for i in range(actions.shape[1]):
        margin = 0.2 * width[i] if i in named else 0.0
        assert norm.action_min[i].item() == pytest.approx((low[i] - margin).item(), abs=1e-6)
        assert norm.action_max[i].item() == pytest.approx((high[i] + margin).item(), abs=1e-6)


def test_a_margin_leaves_a_dimension_under_the_constant_rule_as_it_is():
    normalizer = Normalizer({"action": 2})
    # a range of 9e-5, under the rule's 1e-4: scale 1, maps to (x - min); widened by a
    # quarter each side it would pass 1e-4 and map its extremes to +-2/3
    normalizer.fit("action", torch.tensor([[0.0, 1.0], [9e-5, 3.0]], dtype=torch.float64))
    before = normalizer.normalize("action", torch.tensor([[9e-5, 3.0]], dtype=torch.float64))
    normalizer.widen("action", 0.25)
    after = normalizer.normalize("action", torch.tensor([[9e-5, 3.0]], dtype=torch.float64))
    assert after[0, 0].item() == pytest.approx(before[0, 0].item())
    assert after[0, 1].item() == pytest.approx(2 / 3)


def test_range_eps_makes_an_idle_reading_constant_and_a_constant_command_stays_exact():
    class Idle(Demos):  # state 0 wanders by 4e-4, as RoboIMI's idle arm reads
        states = torch.tensor([[0.3, 0.0, 0.0, 0.0], [0.3004, 1.0, 1.0, 1.0]])

    reference, wide = model_with(), model_with(range_eps=1e-3)
    for model in (reference, wide):
        fit_normalizer(model.normalizer, Idle(), model.normalizer_margins())
    moved = torch.tensor([[0.31, 0.5, 0.5, 0.5]])
    assert reference.normalizer.normalize("state", moved)[0, 0] > 40  # scaled by 5e3
    torch.testing.assert_close(wide.normalizer.normalize("state", moved)[0, 0],
                               torch.tensor(0.01), atol=1e-6, rtol=0)
    # whatever the model samples in the constant command's dimension, it sends 5.0
    sampled = torch.tensor([[[0.0, 1.0, 0.9], [0.5, -1.0, -1.0]]])
    torch.testing.assert_close(wide.normalizer.unnormalize("action", sampled)[..., 2],
                               torch.tensor([[5.0, 5.0]]))
    with pytest.raises(ValueError, match="range_eps"):
        model_with(range_eps=0.0)
