"""The paper configuration of ReactVLA: parameter counts, and a forward pass and a training
step on the CPU.

    python benchmarks/reactvla_paper_config.py

Counts the parameters of the paper's action head (16 Attention-Residual blocks of width 768,
8 heads, SwiGLU 2048) and of its encoders at their published sizes (SigLIP2 so400m/16 at
256 px: width 1152; SmolVLM's text model: width 2048), built on PyTorch's meta device so
no weights are needed. Then builds the full paper action head with tiny randomly initialised
SigLIP/SmolVLM configs (no download possible here) and times one forward pass (2-step
sampling) and one improved-Mean-Flow training step (with the JVP) at batch 2.
"""

from __future__ import annotations

import platform
import time
from datetime import datetime, timezone

import torch
from transformers import LlamaConfig, LlamaModel, SiglipVisionConfig, SiglipVisionModel

from reactvla_bench.policies.reactvla.configuration_reactvla import PAPER
from reactvla_bench.policies.reactvla.modeling_reactvla import ReactVLA

# Published encoder sizes (model cards): SigLIP2 so400m patch16-256 vision tower, and the
# text model of SmolVLM (Idefics3 on a 2048-wide Llama-style decoder, 24 layers).
SIGLIP2_SO400M = SiglipVisionConfig(hidden_size=1152, intermediate_size=4304,
                                    num_hidden_layers=27, num_attention_heads=16,
                                    image_size=256, patch_size=16)
SMOLVLM_TEXT = LlamaConfig(vocab_size=49155, hidden_size=2048, intermediate_size=8192,
                           num_hidden_layers=24, num_attention_heads=32,
                           num_key_value_heads=32)
TINY_SIGLIP = SiglipVisionConfig(hidden_size=64, intermediate_size=128, num_hidden_layers=1,
                                 num_attention_heads=2, image_size=64, patch_size=16)
TINY_TEXT = LlamaConfig(vocab_size=256, hidden_size=64, intermediate_size=128,
                        num_hidden_layers=1, num_attention_heads=2, num_key_value_heads=2)


def count(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def main() -> None:
    config = PAPER.with_overrides(state_dim=16, action_dim=16, image_size=64)
    with torch.device("meta"):
        siglip = count(SiglipVisionModel(SIGLIP2_SO400M))
        text = count(LlamaModel(SMOLVLM_TEXT))
    torch.manual_seed(0)
    model = ReactVLA(config, vision_config=TINY_SIGLIP, text_config=TINY_TEXT)
    counts = model.parameter_counts()
    # The W_c projections are sized by the encoder width: count them at the real widths.
    head = count(model.transformer) + 1152 * 768 + 768 + 2048 * 768 + 768 + 16 * 768 + 768
    print(f"# ReactVLA paper configuration, {datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC, "
          f"{platform.node()}, torch {torch.__version__}")
    print(f"action transformer (16 blocks x 768, AttnRes): {count(model.transformer):,}")
    print(f"action head incl. conditioning projections at real widths: {head:,}")
    print(f"vision encoder SigLIP2 so400m/16 @256 (frozen): {siglip:,}")
    print(f"text encoder SmolVLM text model, width 2048 (frozen): {text:,}")
    print(f"total with those encoders: {head + siglip + text:,}")
    # Table 1 of the paper lists "0.39B" under "# Params" without saying what it counts; it
    # matches neither count above (nor the frozen encoders alone), so it stays unreconciled.
    print("the paper's Table 1 lists 0.39B for ReactVLA without saying what it counts: "
          f"unreconciled with both counts here ({head / 1e9:.2f}B action head, "
          f"{(head + siglip + text) / 1e9:.2f}B with the encoders)")
    batch = {"state": torch.randn(2, 16), "instruction": ["insert the peg"] * 2,
             "images": {c: torch.rand(2, 3, 64, 64) for c in config.cameras},
             "actions": torch.randn(2, 16, 16)}
    tokens = model.encode(batch).shape[1]
    model.eval()
    start = time.perf_counter()
    chunk = model.generate(batch, steps=2)
    forward_s = time.perf_counter() - start
    model.train()
    optimizer = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=1e-4)
    start = time.perf_counter()
    loss = model.loss(batch).loss
    loss.backward()
    optimizer.step()
    step_s = time.perf_counter() - start
    print(f"with tiny encoders ({tokens} conditioning tokens, batch 2, CPU): 2-step "
          f"sampling {forward_s:.2f} s, chunk {tuple(chunk.shape)}; one iMF training step "
          f"{step_s:.2f} s, loss {loss.item():.4f}, all of it finite: "
          f"{bool(torch.isfinite(chunk).all() and torch.isfinite(loss))}; "
          f"trainable parameters {sum(p.numel() for p in model.parameters() if p.requires_grad):,}"
          f" (model total with tiny encoders {counts['total']:,})")


if __name__ == "__main__":
    main()
