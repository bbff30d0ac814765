"""Min-max normalisation of states and actions to [-1, 1], with the dataset's statistics as
buffers, so they travel inside the checkpoint, and so do the rules for constant dimensions
(``range_eps``, ``hold_constants``)."""

from __future__ import annotations

import torch
from torch import nn

# Diffusion Policy's rule for a dimension that does not vary (real-stanford/diffusion_policy,
# diffusion_policy/model/common/normalizer.py, ``_fit(range_eps=1e-4)``): where its range is
# below this, the scale is 1 and its value maps to 0 (x - min), not to a boundary of [-1, 1].
RANGE_EPS = 1e-4
# the rule of checkpoints saved before ``range_eps`` was a buffer (their state dict lacks
# it): the range clamped at 1e-6, so a constant dimension maps to -1 and any deviation from
# it is multiplied by 2e6
LEGACY_RANGE_EPS = 0.0
# On the way out a constant dimension is its one value (LeRobot's min-max rule,
# huggingface/lerobot, policies/normalize.py: (x + 1) / 2 * (max - min) + min, exact where
# max = min): a command the demonstrations never changed is not changed by the model's error
# either. Diffusion Policy's scale 1 would pass that error on, up to the sample clipping's
# +-1 (an idle arm's joint targets, RoboIMI's single-arm tasks: docs/plans/reactivity.md).
# Checkpoints saved before this buffer keep the reference's rule (0: scale 1 on the way out).
LEGACY_HOLD_CONSTANTS = 0.0


class Normalizer(nn.Module):
    """Min-max to [-1, 1] (ReactVLA reference and Diffusion Policy: MIN_MAX for state and
    actions; ACT's mean/std is a config switch of the same module)."""

    def __init__(self, dims: dict[str, int], mode: str = "min_max",
                 range_eps: float = RANGE_EPS):
        super().__init__()
        if mode not in ("min_max", "mean_std"):
            raise ValueError(f"normalisation mode must be min_max or mean_std, got {mode!r}")
        if not (isinstance(range_eps, int | float) and 0 < range_eps < float("inf")):
            raise ValueError(f"range_eps must be a finite number > 0, got {range_eps!r}")
        self.mode = mode
        for key, dim in dims.items():
            # min/max or mean/std, by mode; the names stay the same so checkpoints are uniform
            self.register_buffer(f"{key}_min", -torch.ones(dim))
            self.register_buffer(f"{key}_max", torch.ones(dim))
        self.register_buffer("range_eps", torch.tensor(float(range_eps), dtype=torch.float64))
        self.register_buffer("hold_constants", torch.tensor(1.0, dtype=torch.float64))
        # the buffers' values, read once (not at every call: a GPU sync)
        self._eps, self._hold = float(range_eps), True

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        # a checkpoint from before a rule was saved keeps the rule it was trained with
        eps, hold = prefix + "range_eps", prefix + "hold_constants"
        state_dict.setdefault(eps, torch.tensor(LEGACY_RANGE_EPS, dtype=torch.float64))
        state_dict.setdefault(hold, torch.tensor(LEGACY_HOLD_CONSTANTS, dtype=torch.float64))
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)
        self._eps, self._hold = float(state_dict[eps]), bool(float(state_dict[hold]))

    def keys(self) -> list[str]:
        return [name[: -len("_min")] for name, _ in self.named_buffers() if name.endswith("_min")]

    def fit(self, key: str, values: torch.Tensor) -> None:
        """Statistics of ``values`` (N, dim) for ``key``."""
        if self.mode == "min_max":
            low, high = values.min(0).values, values.max(0).values
        else:
            low, high = values.mean(0), values.std(0)
        getattr(self, f"{key}_min").copy_(low)
        getattr(self, f"{key}_max").copy_(high)

    def widen(self, key: str, margin: float, dims: tuple[int, ...] = ()) -> None:
        """Min-max only: the range of ``key``'s indices ``dims`` (none: every one) grown by
        ``margin`` times its width below and above, so that the fitted extremes map to
        +-1 / (1 + 2 margin) rather than onto the boundary. A dimension the constant rule
        covers (a range under ``range_eps``) is left as it is: widened past the threshold it
        would be scaled up by about 1 / range_eps."""
        if self.mode != "min_max":
            raise ValueError("a margin applies to min-max normalisation only")
        low, high = getattr(self, f"{key}_min"), getattr(self, f"{key}_max")
        index = list(dims) if dims else slice(None)
        width = high[index] - low[index]
        width = torch.where(width < self._eps, torch.zeros_like(width), width)
        low[index] -= margin * width
        high[index] += margin * width

    def set_stats(self, key: str, low: torch.Tensor, high: torch.Tensor) -> None:
        getattr(self, f"{key}_min").copy_(low)
        getattr(self, f"{key}_max").copy_(high)

    def _scale(self, key: str, out: bool = False):
        """(centre, scale) of ``key``: x -> (x - centre) / scale on the way in, and its
        inverse on the way out (``out``), where a held constant dimension has scale 0."""
        first, second = getattr(self, f"{key}_min"), getattr(self, f"{key}_max")
        if self.mode == "min_max":  # x in [low, high] -> [-1, 1]
            eps = self._eps
            if eps == LEGACY_RANGE_EPS:
                span = torch.clamp(second - first, min=1e-6) / 2.0
                return first + span, span
            width = second - first
            constant = width < eps  # scale 1, the value maps to 0 (RANGE_EPS)
            span = torch.where(constant, torch.ones_like(width), width / 2.0)
            if out and self._hold:  # the one value, whatever the model says (LeRobot's)
                span = torch.where(constant, torch.zeros_like(width), span)
            return torch.where(constant, first, first + span), span
        return first, torch.clamp(second, min=1e-2)  # ACT clips std at 1e-2 (act/utils.py)

    def normalize(self, key: str, x: torch.Tensor) -> torch.Tensor:
        centre, scale = self._scale(key)
        return (x - centre) / scale

    def unnormalize(self, key: str, x: torch.Tensor) -> torch.Tensor:
        centre, scale = self._scale(key, out=True)
        return x * scale + centre


def fit_normalizer(normalizer: Normalizer, dataset,
                   margins: dict[str, tuple[float, tuple[int, ...]]] | None = None) -> None:
    """Statistics from a ``DemoDataset``: state, actions, and env_state where loaded; then
    the ``margins`` of a model that widens its ranges (key: (margin, indices),
    ``Normalizer.widen``)."""
    sources = {"state": dataset.states, "action": dataset.actions,
               "env_state": dataset.env_states}
    for key in normalizer.keys():
        if sources.get(key) is None:
            raise ValueError(f"the dataset has no {key!r} to normalise")
        normalizer.fit(key, sources[key])
    for key, (margin, dims) in (margins or {}).items():
        if margin:
            normalizer.widen(key, margin, dims)
