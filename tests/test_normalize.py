"""The min-max normaliser's rules for dimensions that do not vary: on the way in Diffusion
Policy's (a range below ``range_eps``, by default the reference's 1e-4, keeps scale 1 and maps
its value to 0), on the way out LeRobot's (the one value, whatever the model says), and the
rules of older checkpoints, which keep the ones they were trained with."""

from __future__ import annotations

import pytest
import torch
from safetensors.torch import load_file, save_file

from reactvla_bench.policies.common.normalize import RANGE_EPS, Normalizer


def fitted(values: torch.Tensor, **options) -> Normalizer:
    normalizer = Normalizer({"state": values.shape[1]}, **options)
    normalizer.fit("state", values)
    return normalizer


# three dimensions: one that varies over [0, 4], one constant at 2.5, one whose range (5e-5)
# is under the reference's 1e-4
DATA = torch.tensor([[0.0, 2.5, 1.0], [4.0, 2.5, 1.00005], [1.0, 2.5, 1.00002]],
                    dtype=torch.float64)


def test_a_dimension_that_varies_maps_its_range_to_minus_one_one():
    normalizer = fitted(DATA)
    out = normalizer.normalize("state", torch.tensor([[0.0, 2.5, 1.0], [4.0, 2.5, 1.0],
                                                      [3.0, 2.5, 1.0]], dtype=torch.float64))
    assert torch.allclose(out[:, 0], torch.tensor([-1.0, 1.0, 0.5], dtype=torch.float64))


def test_a_constant_dimension_keeps_scale_one_and_maps_its_value_to_zero():
    normalizer = fitted(DATA)
    x = torch.tensor([[1.0, 2.5, 1.0], [1.0, 2.8, 1.3]], dtype=torch.float64)
    out = normalizer.normalize("state", x)
    # the constant 2.5 maps to 0, a deviation of 0.3 stays 0.3 (scale 1), not 0.3 * 2e6
    assert torch.allclose(out[:, 1], torch.tensor([0.0, 0.3], dtype=torch.float64))
    # a range below RANGE_EPS counts as constant: its minimum maps to 0
    assert torch.allclose(out[:, 2], torch.tensor([0.0, 0.3], dtype=torch.float64))
    # on the way out the dimension that varies comes back; the constant ones are their value
    back = normalizer.unnormalize("state", out)
    assert torch.allclose(back[:, 0], x[:, 0])
    assert torch.allclose(back[:, 1:], torch.tensor([[2.5, 1.0], [2.5, 1.0]],
                                                     dtype=torch.float64))


def test_a_constant_dimension_is_its_value_on_the_way_out_whatever_the_model_says():
    normalizer = fitted(DATA)
    model_says = torch.tensor([[0.0, 0.9, -1.0], [1.0, -0.4, 0.7]], dtype=torch.float64)
    out = normalizer.unnormalize("state", model_says)
    assert torch.allclose(out[:, 0], torch.tensor([2.0, 4.0], dtype=torch.float64))
    assert torch.allclose(out[:, 1], torch.tensor([2.5, 2.5], dtype=torch.float64))
    assert torch.allclose(out[:, 2], torch.tensor([1.0, 1.0], dtype=torch.float64))


def test_range_eps_is_a_setting_and_rejects_what_is_not_a_positive_number():
    # an idle joint that wanders by 4e-4 rad: above the reference's threshold it is scaled by
    # 5e3, under range_eps 1e-3 it is constant (scale 1)
    idle = torch.tensor([[0.3, 0.0], [0.3004, 1.0]], dtype=torch.float64)
    moved = torch.tensor([[0.31, 0.5]], dtype=torch.float64)
    assert fitted(idle).normalize("state", moved)[0, 0] > 40
    wide = fitted(idle, range_eps=1e-3)
    assert torch.allclose(wide.normalize("state", moved),
                          torch.tensor([[0.01, 0.0]], dtype=torch.float64))
    assert float(wide.state_dict()["range_eps"]) == 1e-3
    for bad in (0.0, -1e-3, float("nan"), float("inf"), "1e-3"):
        with pytest.raises(ValueError, match="range_eps"):
            Normalizer({"state": 2}, range_eps=bad)


def test_the_threshold_is_the_reference_one():
    assert RANGE_EPS == 1e-4
    # just above it a dimension is scaled as one that varies
    data = torch.tensor([[0.0], [2e-4]], dtype=torch.float64)
    out = fitted(data).normalize("state", data)
    assert torch.allclose(out[:, 0], torch.tensor([-1.0, 1.0], dtype=torch.float64))


def test_the_rule_travels_in_the_checkpoint_and_older_ones_keep_theirs(tmp_path):
    normalizer = fitted(DATA)
    state = {key: value.contiguous() for key, value in normalizer.state_dict().items()}
    assert float(state["range_eps"]) == RANGE_EPS
    save_file(state, tmp_path / "new.safetensors")
    reloaded = Normalizer({"state": 3})
    reloaded.load_state_dict(load_file(str(tmp_path / "new.safetensors")))
    x = torch.tensor([[2.0, 2.6, 1.0]], dtype=torch.float64)
    assert torch.allclose(reloaded.normalize("state", x), normalizer.normalize("state", x))
    assert torch.allclose(reloaded.unnormalize("state", x), normalizer.unnormalize("state", x))
    # saved before the rule for the way out: a constant dimension keeps scale 1 there, as the
    # reference's (the model's output in it passes on)
    before = {key: value for key, value in state.items() if key != "hold_constants"}
    kept = Normalizer({"state": 3})
    missing, unexpected = kept.load_state_dict(before, strict=False)
    assert not missing and not unexpected
    out = kept.normalize("state", torch.tensor([[1.0, 2.8, 1.3]], dtype=torch.float64))
    assert torch.allclose(kept.unnormalize("state", out),
                          torch.tensor([[1.0, 2.8, 1.3]], dtype=torch.float64))
    # a checkpoint saved before the rule was a buffer: a constant dimension (here at 0, where
    # float32 statistics are exact) maps to -1 and its unnormalised output is its value, as
    # it was trained
    zero = fitted(torch.tensor([[0.0, 0.0, 1.0], [4.0, 0.0, 2.0]], dtype=torch.float64))
    old = {key: value for key, value in zero.state_dict().items()
           if key not in ("range_eps", "hold_constants")}
    legacy = Normalizer({"state": 3})
    missing, unexpected = legacy.load_state_dict(old, strict=False)
    assert not missing and not unexpected
    out = legacy.normalize("state", torch.tensor([[2.0, 0.0, 1.5]], dtype=torch.float64))
    assert torch.allclose(out, torch.tensor([[0.0, -1.0, 0.0]], dtype=torch.float64))
    back = legacy.unnormalize("state", torch.tensor([[0.0, -1.0, 0.0]], dtype=torch.float64))
    assert torch.allclose(back, torch.tensor([[2.0, 0.0, 1.5]], dtype=torch.float64), atol=1e-6)
