"""Speed of Diffusion Policy's U-Net convolutions on the CPU: PyTorch's ``nn.Conv1d`` against
``WindowConv1d`` (``policies/diffusion/unet.py``: one matrix product of the unfolded windows),
at the shapes of the ``state`` configuration (down dims 64, 128, 256 over a horizon of 16),
then the whole U-Net: a DDIM-10 chunk at batch 1 and a training step at batch 64.

    python benchmarks/diffusion_conv_speed.py [--threads 1]

Each timing is the median of alternating repeats of the two versions on the same inputs,
so that a change in the machine's load falls on both; prints their ratio.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time
from datetime import datetime, timezone

import torch

from reactvla_bench.policies.diffusion import unet
from reactvla_bench.policies.diffusion.configuration_diffusion import preset
from reactvla_bench.policies.diffusion.modeling_diffusion import DiffusionPolicyModel


def timed(fn, repeats: int) -> float:
    fn()
    began = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - began) / repeats


def alternate(first, second, rounds: int, repeats: int) -> tuple[float, float]:
    a, b = [], []
    for _ in range(rounds):
        a.append(timed(first, repeats))
        b.append(timed(second, repeats))
    return statistics.median(a), statistics.median(b)


def plain(model: torch.nn.Module) -> None:
    """Every WindowConv1d of ``model`` computed by nn.Conv1d's own forward."""
    for module in model.modules():
        if isinstance(module, unet.WindowConv1d):
            module.forward = torch.nn.Conv1d.forward.__get__(module)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    print(f"# Diffusion Policy convolutions, {datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC, "
          f"{platform.node()}, torch {torch.__version__}, {args.threads} thread(s)")
    print("| what | nn.Conv1d ms | WindowConv1d ms | ratio |")
    print("|---|---:|---:|---:|")
    with torch.no_grad():
        for channels, length in ((64, 16), (128, 8), (256, 4), (512, 4), (256, 8)):
            window = unet.WindowConv1d(channels, channels // 2 if channels > 256 else channels,
                                       5, padding=2)
            x = torch.randn(1, channels, length)
            old, new = alternate(lambda w=window, x=x: torch.nn.Conv1d.forward(w, x),
                                 lambda w=window, x=x: w(x), args.rounds, 50)
            print(f"| conv {channels} channels x {length} steps, batch 1 | {1e3 * old:.3f} | "
                  f"{1e3 * new:.3f} | {new / old:.2f} |")
    config = preset("state", state_dim=16, action_dim=16, env_state_dim=7)
    fast = DiffusionPolicyModel(config).eval()
    slow = DiffusionPolicyModel(config).eval()
    slow.load_state_dict(fast.state_dict())
    plain(slow)
    cond_dim = config.n_obs * (16 + 7)
    batch = {"state": torch.randn(1, config.n_obs, 16),
             "env_state": torch.randn(1, config.n_obs, 7)}
    noise = torch.randn(1, config.horizon, 16)
    old, new = alternate(lambda: slow.generate(batch, 10, "ddim", noise=noise),
                         lambda: fast.generate(batch, 10, "ddim", noise=noise), args.rounds, 5)
    same = torch.allclose(slow.generate(batch, 10, "ddim", noise=noise),
                          fast.generate(batch, 10, "ddim", noise=noise), atol=1e-4)
    print(f"| U-Net, a DDIM-10 chunk, batch 1 (same chunk: {same}) | {1e3 * old:.1f} | "
          f"{1e3 * new:.1f} | {new / old:.2f} |")
    x, c, target = torch.randn(64, config.horizon, 16), torch.randn(64, cond_dim), \
        torch.randn(64, config.horizon, 16)
    steps = torch.randint(0, 100, (64,))

    def train_step(model):
        def run():
            model.zero_grad(set_to_none=True)
            ((model.unet(x, steps, c) - target) ** 2).mean().backward()
        return run

    old, new = alternate(train_step(slow.train()), train_step(fast.train()), args.rounds, 3)
    print(f"| U-Net, forward and backward, batch 64 | {1e3 * old:.0f} | {1e3 * new:.0f} | "
          f"{new / old:.2f} |")


if __name__ == "__main__":
    main()
