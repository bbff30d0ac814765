"""ReactVLA's inference latency before and after the fast path, against ACT and Diffusion
Policy, at the small and the paper configurations, in one interleaved run.

    python benchmarks/fast_path_latency.py [--configs small paper] [--calls 6] [--rounds 3]

Every model is randomly initialised (latency does not depend on the weights) and every
variant is timed in interleaved rounds, so drift in the machine's load reaches all alike.

- **small**: the policies behind the harness's own call (``policy.infer`` on a RoboIMI
  observation, the overhead camera at 96x96), from saved checkpoints.
- **paper**: the models' own sampling call on a batch of one (``generate``), because the
  paper's frozen encoders cannot be downloaded here: ReactVLA's action head at the paper's
  size (16 Attention-Residual blocks of width 768) behind a randomly initialised SigLIP2
  so400m/16 at 256 px for each of the 3 cameras, with the instruction's 48 text tokens
  encoded once (as at inference: the instruction does not change within an episode, so the
  size of the text model does not enter a call); ACT and Diffusion Policy at their paper
  configurations (ResNet-18 per camera).

ReactVLA variants: **before** (every earlier branch re-stacked and re-normalised in each
sublayer, the instruction encoded at every call, the RoPE tables and time tokens made at
every call), **after** (that work removed, bit for bit the same chunk), **fast** (fused
attention with one q/k/v product, one gate/up product, token-major depth mixing, and one
SigLIP pass for all cameras; equal to float32 rounding) and, at paper size, **fast + bf16
encoders** (the frozen SigLIP in bfloat16, as the authors run it). The small table adds
ReactVLA at one step (the paper's one-step end) for reference; the comparisons with ACT and
DP are at 2 steps. Diffusion Policy samples with 100 DDPM steps (its paper's and the
ReactVLA paper's setting).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).parent))
from policy_latency import header, random_checkpoint  # noqa: E402

from reactvla_bench.policies.act.configuration_act import preset as act_preset  # noqa: E402
from reactvla_bench.policies.act.modeling_act import ACT  # noqa: E402
from reactvla_bench.policies.base import TaskSpec  # noqa: E402
from reactvla_bench.policies.diffusion.configuration_diffusion import (  # noqa: E402
    preset as dp_preset,
)
from reactvla_bench.policies.diffusion.modeling_diffusion import (  # noqa: E402
    DiffusionPolicyModel,
)
from reactvla_bench.policies.reactvla import attnres  # noqa: E402
from reactvla_bench.policies.reactvla.configuration_reactvla import (  # noqa: E402
    preset as reactvla_preset,
)
from reactvla_bench.policies.reactvla.modeling_reactvla import ReactVLA  # noqa: E402
from reactvla_bench.registry import make_policy  # noqa: E402

# Published sizes (model card): the SigLIP2 so400m patch16-256 vision tower.
SIGLIP2_SO400M = dict(hidden_size=1152, intermediate_size=4304, num_hidden_layers=27,
                      num_attention_heads=16, image_size=256, patch_size=16)
TEXT_TOKENS = 48  # the paper configuration's max_text_tokens
STATE_DIM, ACTION_DIM = 16, 16  # RoboIMI's dual arm


@contextlib.contextmanager
def before_fast_path():
    """ReactVLA as it ran before the fast path: every switch of the removed work off."""
    switches = [(attnres.AttnResBackbone, "buffered_inference"),
                (attnres.RotaryEmbedding, "keep_tables"), (ReactVLA, "cache_instructions"),
                (ReactVLA, "keep_time_tokens")]
    saved = [getattr(owner, name) for owner, name in switches]
    for owner, name in switches:
        setattr(owner, name, False)
    try:
        yield
    finally:
        for (owner, name), value in zip(switches, saved, strict=True):
            setattr(owner, name, value)


def timed(call, before: bool = False) -> float:
    with before_fast_path() if before else contextlib.nullcontext():
        start = time.perf_counter()
        call()
        return 1000.0 * (time.perf_counter() - start)


def small_variants(root: str, env_id: str) -> dict:
    """label -> (call, before) for the small configurations, through policy.infer."""
    env = gym.make(env_id, obs_mode="pixels", image_size=96)
    obs, info = env.reset(seed=0)
    task = TaskSpec(env_id, info["instruction"], env.observation_space, env.action_space,
                    50.0, seed=0)
    for name in ("reactvla", "act", "diffusion"):
        random_checkpoint(name, "small", env, info["instruction"], os.path.join(root, name))
    env.close()

    def policy(name: str, **kwargs):
        instance = make_policy(name, checkpoint=os.path.join(root, name), **kwargs)
        instance.reset(task)
        return lambda: instance.infer(obs)

    plain = policy("reactvla", inference_steps=2)
    return {"ReactVLA, 2 steps, before": (plain, True),
            "ReactVLA, 2 steps, after": (plain, False),
            "ReactVLA, 2 steps, fast": (policy("reactvla", inference_steps=2, fast=True),
                                        False),
            # the paper's one-step end, for reference: not part of the 2-step comparisons
            "ReactVLA, 1 step, fast": (policy("reactvla", inference_steps=1, fast=True), False),
            "ACT": (policy("act"), False),
            "Diffusion Policy, 100 DDPM steps": (
                policy("diffusion", sampler="ddpm", inference_steps=100), False)}


def paper_variants() -> dict:
    """label -> (call, before) for the paper configurations, through each model's
    generate on a batch of one."""
    import transformers

    generator = torch.Generator().manual_seed(0)
    torch.manual_seed(0)
    config = reactvla_preset("paper", state_dim=STATE_DIM, action_dim=ACTION_DIM,
                             max_text_tokens=TEXT_TOKENS)
    text = transformers.LlamaConfig(vocab_size=256, hidden_size=64, intermediate_size=128,
                                    num_hidden_layers=1, num_attention_heads=2,
                                    num_key_value_heads=2)
    fast_model = ReactVLA(config, vision_config=transformers.SiglipVisionConfig(
        **SIGLIP2_SO400M), text_config=text).eval()
    batch = {"state": torch.randn(1, STATE_DIM, generator=generator),
             "instruction": ["insert the peg into the socket"],
             "images": {camera: torch.rand(1, 3, 256, 256, generator=generator)
                        for camera in config.cameras}}
    reactvla = ReactVLA(config, vision_config=transformers.SiglipVisionConfig(
        **SIGLIP2_SO400M), text_config=text).eval()
    reactvla.load_state_dict(fast_model.state_dict())
    fast_model.fast_inference()
    half = ReactVLA(config, vision_config=transformers.SiglipVisionConfig(**SIGLIP2_SO400M),
                    text_config=text).eval()
    half.load_state_dict(fast_model.state_dict())
    half.fast_inference().encoders_in(torch.bfloat16)

    def sample(model):
        return lambda: model.generate(batch, steps=2, generator=generator)

    act_config = act_preset("paper", state_dim=STATE_DIM, action_dim=ACTION_DIM)
    act = ACT(act_config).eval()
    dp_config = dp_preset("paper", state_dim=STATE_DIM, action_dim=ACTION_DIM)
    dp = DiffusionPolicyModel(dp_config).eval()

    def frames(cfg, history: int = 1):
        size = cfg.image_size
        shape = (1, history, 3, size, size) if history > 1 else (1, 3, size, size)
        return {"state": torch.randn(1, *((history,) if history > 1 else ()), STATE_DIM),
                "images": {camera: torch.rand(shape) for camera in cfg.cameras}}

    act_batch, dp_batch = frames(act_config), frames(dp_config, dp_config.n_obs)
    return {"ReactVLA, 2 steps, before": (sample(reactvla), True),
            "ReactVLA, 2 steps, after": (sample(reactvla), False),
            "ReactVLA, 2 steps, fast": (sample(fast_model), False),
            "ReactVLA, 2 steps, fast + bf16 encoders": (sample(half), False),
            "ACT": (lambda: act.generate(act_batch), False),
            "Diffusion Policy, 100 DDPM steps": (
                lambda: dp.generate(dp_batch, 100, "ddpm", generator=generator), False)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--configs", nargs="+", default=["small", "paper"],
                        choices=["small", "paper"])
    parser.add_argument("--env", default="RoboIMI-Transfer-v0")
    parser.add_argument("--calls", type=int, default=6, help="timed calls per variant")
    parser.add_argument("--rounds", type=int, default=3, help="interleaved rounds")
    parser.add_argument("--warmup", type=int, default=1)
    args = parser.parse_args()
    print(header("ReactVLA fast path against ACT and Diffusion Policy", "cpu"))
    per_round = max(1, args.calls // args.rounds)
    with tempfile.TemporaryDirectory() as root, torch.inference_mode():
        variants = {}
        for name in args.configs:
            found = small_variants(root, args.env) if name == "small" else paper_variants()
            variants.update({(name, label): entry for label, entry in found.items()})
        for call, before in variants.values():
            for _ in range(args.warmup):
                timed(call, before)
        times: dict = {key: [] for key in variants}
        for _ in range(args.rounds):
            for key, (call, before) in variants.items():
                times[key] += [timed(call, before) for _ in range(per_round)]
    print(f"{per_round * args.rounds} timed calls per variant in {args.rounds} interleaved "
          f"rounds after {args.warmup} warm-up call(s)")
    for name in args.configs:
        rows = {label: values for (config, label), values in times.items() if config == name}
        after = statistics.median(rows["ReactVLA, 2 steps, after"])
        best = min(statistics.median(values) for label, values in rows.items()
                   if label.startswith("ReactVLA, 2 steps"))
        dp = statistics.median(rows["Diffusion Policy, 100 DDPM steps"])
        print(f"\n## {name} configurations\n")
        print("| variant | median ms | p95 ms | DP / this |")
        print("|---|---:|---:|---:|")
        for label, values in rows.items():
            median = statistics.median(values)
            print(f"| {label} | {median:.1f} | {np.percentile(values, 95):.1f} | "
                  f"{dp / median:.1f}x |")
        act = statistics.median(rows["ACT"])
        print(f"\nReactVLA after / before: "
              f"{after / statistics.median(rows['ReactVLA, 2 steps, before']):.2f}; fastest "
              f"ReactVLA against ACT: {best / act:.2f}x ACT's time; DP / fastest ReactVLA: "
              f"{dp / best:.1f}x")


if __name__ == "__main__":
    main()
