"""The iMF generator alone on a 2-D multimodal toy: does one- and two-step sampling cover
every mode?

    python benchmarks/imf_toy.py --steps 3000

Data: a mixture of 8 Gaussians on a ring of radius 2 (std 0.1). Model: ReactVLA's own action
transformer (``ActionTransformer``, Attention Residuals) with horizon 1, action dim 2 and
one learned conditioning token, trained twice from the same initialisation: with the
improved-Mean-Flow loss, and with plain flow matching. Samples: iMF with 1 and 2 steps,
flow matching with 2 (and 1) Euler steps. Metrics on 4096 samples: modes covered (a mode
counts when it receives at least 5% of the samples; uniform is 12.5%), the share of samples
within 3 std of some mode ("on a mode"), and the largest gap between a mode's share and 1/8.
"""

from __future__ import annotations

import argparse
import copy
import math
import platform
import time
from datetime import datetime, timezone

import torch
from torch import nn

from reactvla_bench.policies.reactvla.configuration_reactvla import preset, swiglu_hidden
from reactvla_bench.policies.reactvla.imf import (
    flow_matching_loss,
    imf_loss,
    sample,
    sample_euler,
    sample_times,
)
from reactvla_bench.policies.reactvla.modeling_reactvla import ActionTransformer

MODES = 8
RADIUS, STD = 2.0, 0.1


def centres() -> torch.Tensor:
    angles = torch.arange(MODES) * 2 * math.pi / MODES
    return torch.stack([angles.cos(), angles.sin()], dim=1) * RADIUS  # (8, 2)


def draw(batch: int, generator: torch.Generator) -> torch.Tensor:
    which = torch.randint(MODES, (batch,), generator=generator)
    return centres()[which] + STD * torch.randn(batch, 2, generator=generator)


class ToyGenerator(nn.Module):
    """u(z, r, t): the ReactVLA action transformer over a single 2-D "action"."""

    def __init__(self, d_model: int, blocks: int):
        super().__init__()
        config = preset("tiny", d_model=d_model, n_blocks=blocks, n_heads=4, n_kv_heads=4,
                        ffn_hidden=swiglu_hidden(d_model), horizon=1, n_action_steps=1,
                        action_dim=2, state_dim=1, dropout=0.0)
        self.transformer = ActionTransformer(config)
        self.condition = nn.Parameter(torch.zeros(1, 1, d_model))

    def forward(self, z: torch.Tensor, r: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        condition = self.condition.expand(z.shape[0], -1, -1)
        return self.transformer(z[:, None], r, t, condition)[:, 0]


def fit(model: ToyGenerator, objective: str, steps: int, batch: int, seed: int) -> float:
    generator = torch.Generator().manual_seed(seed)
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-3, weight_decay=0.0)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, steps)
    start = time.perf_counter()
    for _ in range(steps):
        x = draw(batch, generator)
        noise = torch.randn(x.shape, generator=generator)
        r, t = sample_times(batch, -0.4, 1.0, 0.5, generator)
        if objective == "imf":
            loss = imf_loss(model, x, noise, r, t).loss
        else:  # flow matching: uniform times, as its usual recipe
            loss = flow_matching_loss(model, x, noise, torch.rand(batch, generator=generator))
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        schedule.step()
    return time.perf_counter() - start


def metrics(samples: torch.Tensor) -> dict[str, float]:
    distances = torch.cdist(samples, centres())  # (N, 8)
    nearest = distances.argmin(dim=1)
    shares = torch.bincount(nearest, minlength=MODES).float() / samples.shape[0]
    on_mode = (distances.min(dim=1).values < 3 * STD).float().mean().item()
    return {"covered": int((shares >= 0.05).sum()), "on_mode": on_mode,
            "max_gap": (shares - 1 / MODES).abs().max().item()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--samples", type=int, default=4096)
    parser.add_argument("--d-model", type=int, default=64)
    parser.add_argument("--blocks", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.manual_seed(args.seed)
    imf_model = ToyGenerator(args.d_model, args.blocks)
    fm_model = copy.deepcopy(imf_model)  # the same initialisation
    imf_s = fit(imf_model, "imf", args.steps, args.batch, args.seed)
    fm_s = fit(fm_model, "fm", args.steps, args.batch, args.seed)
    noise = torch.randn(args.samples, 2, generator=torch.Generator().manual_seed(123))
    imf_model.eval()
    fm_model.eval()
    rows = [
        ("iMF, 1 step", sample(imf_model, noise, 1)),
        ("iMF, 2 steps", sample(imf_model, noise, 2)),
        ("flow matching, 1 Euler step", sample_euler(fm_model, noise, 1)),
        ("flow matching, 2 Euler steps", sample_euler(fm_model, noise, 2)),
        ("flow matching, 50 Euler steps", sample_euler(fm_model, noise, 50)),
    ]
    print(f"# iMF toy, {datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC, {platform.node()}; "
          f"8 Gaussians (radius {RADIUS}, std {STD}); ActionTransformer d={args.d_model}, "
          f"{args.blocks} blocks; {args.steps} steps of batch {args.batch}; "
          f"training {imf_s:.0f} s (iMF) and {fm_s:.0f} s (flow matching)")
    print("| sampler | modes covered (of 8) | samples on a mode | max share gap |")
    print("|---|---|---|---|")
    for name, samples in rows:
        m = metrics(samples)
        print(f"| {name} | {m['covered']} | {m['on_mode']:.1%} | {m['max_gap']:.3f} |")


if __name__ == "__main__":
    main()
