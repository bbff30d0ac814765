"""ReactVLA's inference path against its training path: the same numbers with less work
(keys normalised once per branch, the instruction encoded once per episode)."""

from __future__ import annotations

import pytest

torch = pytest.importorskip("torch")

from reactvla_bench.policies.reactvla.attnres import AttnResBackbone  # noqa: E402
from reactvla_bench.policies.reactvla.configuration_reactvla import preset  # noqa: E402
from reactvla_bench.policies.reactvla.modeling_reactvla import ReactVLA  # noqa: E402


def backbone() -> AttnResBackbone:
    torch.manual_seed(0)
    model = AttnResBackbone(d_model=32, n_blocks=3, n_heads=4, n_kv_heads=2, ffn_hidden=64,
                            dropout=0.1, rope_base=10000.0, eps=1e-6).eval()
    for sublayer in model.sublayers:  # non-zero queries: unequal weights over depth
        torch.nn.init.normal_(sublayer.mixer.pseudo_query, std=1.0)
    return model


def test_the_inference_backbone_equals_the_training_one():
    """Six sublayers with non-uniform depth weights: the buffered inference path gives the
    plain path's output, and a branch rescaled by 100 (its keys normalised) mixes alike."""
    model = backbone()
    x = torch.randn(2, 7, 32)
    with torch.enable_grad():
        plain = model(x)
    with torch.no_grad():
        fast = model(x)
    torch.testing.assert_close(fast, plain, atol=1e-6, rtol=1e-5)
    with torch.no_grad():
        scaled = model(100 * x)
    with torch.enable_grad():
        scaled_plain = model(100 * x)
    torch.testing.assert_close(scaled, scaled_plain, atol=1e-4, rtol=1e-5)


def test_an_instruction_is_encoded_once_at_inference_and_anew_after_training():
    config = preset("tiny", state_dim=4, action_dim=3, instructions=("open", "close"),
                    cameras=(), vision_encoder="none")
    torch.manual_seed(0)
    model = ReactVLA(config).eval()
    calls = []
    encode = model.text.forward

    def counting(texts, device):
        calls.append(list(texts))
        return encode(texts, device)

    model.text.forward = counting
    with torch.enable_grad():
        plain = model._text_tokens(["close", "open", "close"], torch.device("cpu"))
    with torch.no_grad():
        first = model._text_tokens(["close", "open", "close"], torch.device("cpu"))
        again = model._text_tokens(["open"], torch.device("cpu"))
    torch.testing.assert_close(first, plain)
    torch.testing.assert_close(again, plain[1:2])
    assert sorted(map(tuple, calls[1:])) == [("close",), ("open",)]  # once each
    model.train()  # the weights may change: nothing kept
    with torch.no_grad():
        model.text.embedding.weight.add_(1.0)
    model.eval()
    with torch.no_grad():
        changed = model._text_tokens(["open"], torch.device("cpu"))
    torch.testing.assert_close(changed, plain[1:2] + 1.0)


# ------------------------------------------------------------ the fixed-shape sampling path

def paper_like(seed: int = 0) -> ReactVLA:
    """A tiny ReactVLA with the paper's encoders (random SigLIP and Llama text layers),
    two cameras on the one shared SigLIP, non-zero depth queries, non-identity stats."""
    transformers = pytest.importorskip("transformers")
    vision = transformers.SiglipVisionConfig(hidden_size=32, intermediate_size=64,
                                             num_hidden_layers=1, num_attention_heads=2,
                                             image_size=32, patch_size=16)
    text = transformers.LlamaConfig(vocab_size=256, hidden_size=32, intermediate_size=64,
                                    num_hidden_layers=1, num_attention_heads=2,
                                    num_key_value_heads=2)
    torch.manual_seed(seed)
    config = preset("tiny", state_dim=6, action_dim=3, vision_encoder="siglip",
                    text_encoder="smolvlm", image_size=32, max_text_tokens=8,
                    cameras=("top", "wrist"))
    model = ReactVLA(config, vision_config=vision, text_config=text).eval()
    with torch.no_grad():
        for module in model.modules():
            if hasattr(module, "pseudo_query"):
                module.pseudo_query.normal_()
    model.normalizer.set_stats("action", torch.tensor([-2.0, 0.5, 10.0]),
                               torch.tensor([2.0, 1.5, 14.0]))
    return model


def batch_of(model: ReactVLA, rows: int = 3) -> dict:
    generator = torch.Generator().manual_seed(1)
    return {"state": torch.randn(rows, model.config.state_dim, generator=generator),
            "images": {camera: torch.rand(rows, 3, 32, 32, generator=generator)
                       for camera in model.config.cameras},
            "instruction": ["insert the peg", "move the cube", "insert the peg"][:rows]}


def plain_generate(model: ReactVLA, batch: dict, steps: int, noise: torch.Tensor):
    """generate as it was: the time tokens made at every call, the RoPE tables afresh."""
    from reactvla_bench.policies.reactvla.imf import sample

    for module in model.modules():
        module.__dict__.pop("_tables", None)
    with torch.no_grad():
        condition = model.encode(batch)
        tables = [m for m in model.modules() if hasattr(m, "_table")]
        fresh = {id(m): m.forward for m in tables}
        for m in tables:  # no table kept: each call computes its own
            m.forward = lambda length, device, dtype, m=m: m._table(length, device, dtype)
        try:
            chunk = sample(model.velocity(condition), noise, steps)
        finally:
            for m in tables:
                m.forward = fresh[id(m)]
        return model.normalizer.unnormalize("action", chunk)


@pytest.mark.parametrize("steps", [1, 2, 5])
def test_generate_with_kept_time_tokens_and_rope_tables_is_bit_identical(steps):
    """The grid's time tokens and the RoPE tables, made once and kept, give exactly the
    chunk of the path that makes them at every call, on the first call and the next."""
    model = paper_like()
    batch = batch_of(model)
    noise = torch.randn(3, model.config.horizon, 3, generator=torch.Generator().manual_seed(5))
    expected = plain_generate(model, batch, steps, noise)
    first = model.generate(batch, steps=steps, noise=noise)
    again = model.generate(batch, steps=steps, noise=noise)  # from what was kept
    assert torch.equal(first, expected) and torch.equal(again, expected)


def test_kept_time_tokens_follow_the_weights():
    """An in-place change of the time projection (an EMA update) is seen by the next call:
    nothing stale is kept."""
    model = paper_like()
    batch = batch_of(model)
    noise = torch.randn(3, model.config.horizon, 3, generator=torch.Generator().manual_seed(5))
    before = model.generate(batch, steps=2, noise=noise)
    with torch.no_grad():
        model.transformer.time_projection.weight.mul_(3.0)
    after = model.generate(batch, steps=2, noise=noise)
    assert not torch.equal(before, after)
    assert torch.equal(after, plain_generate(model, batch, 2, noise))


def test_rope_tables_made_in_inference_mode_do_not_reach_training():
    """A table kept from an inference-mode call is not used with gradients on: training
    after inference runs (an inference tensor cannot be saved for backward)."""
    model = paper_like()
    batch = batch_of(model)
    with torch.inference_mode():
        model.generate(batch, steps=2)
    model.train()
    batch["actions"] = torch.rand(3, model.config.horizon, 3)
    model.loss(batch).loss.backward()
    assert model.transformer.head.weight.grad is not None


def test_fast_inference_agrees_to_float32_rounding():
    """Fused attention and one SigLIP pass for both cameras: the chunk of the plain path to
    1e-5 (not bit for bit: a different summation order), and the attention really is the
    fused one (its weights are never formed)."""
    model = paper_like()
    batch = batch_of(model)
    noise = torch.randn(3, model.config.horizon, 3, generator=torch.Generator().manual_seed(5))
    plain = model.generate(batch, steps=2, noise=noise)
    passes, fused = [], []
    siglip = model.vision["shared"]
    hook = siglip.register_forward_hook(lambda module, args, out: passes.append(args[0].shape))
    from reactvla_bench.policies.reactvla import attnres

    sdpa = attnres.F.scaled_dot_product_attention
    attnres.F.scaled_dot_product_attention = lambda q, *a, **k: fused.append(q.shape[-2]) or \
        sdpa(q, *a, **k)
    model.fast_inference()
    try:
        fast = model.generate(batch, steps=2, noise=noise)
    finally:
        attnres.F.scaled_dot_product_attention = sdpa
        hook.remove()
    # every block of the action transformer (its longest sequence), both steps; SigLIP's
    # own attention is fused already
    assert fused.count(max(fused)) == 2 * model.config.n_blocks
    torch.testing.assert_close(fast, plain, atol=1e-5, rtol=1e-5)
    assert passes == [torch.Size([6, 3, 32, 32])]  # both cameras of 3 rows, one pass
    model.fast_inference(False)
    assert torch.equal(model.generate(batch, steps=2, noise=noise), plain)


def test_fast_inference_packs_the_projections_and_follows_weight_updates():
    """In the fast path q/k/v and gate/up are each one product (the separate projections are
    never called) and the depth mixing is token-major; the packed matrices follow in-place
    updates of the weights (an optimiser step, ``load_state_dict``) rather than going stale."""
    from reactvla_bench.policies.reactvla import attnres

    model = paper_like().fast_inference()
    batch = batch_of(model)
    noise = torch.randn(3, model.config.horizon, 3, generator=torch.Generator().manual_seed(5))
    separate = [0]
    projections = [sub.function.q for sub in model.transformer.backbone.sublayers
                   if isinstance(sub.function, attnres.Attention)] + \
        [sub.function.gate for sub in model.transformer.backbone.sublayers
         if isinstance(sub.function, attnres.SwiGLU)]
    hooks = [p.register_forward_hook(lambda *a: separate.__setitem__(0, separate[0] + 1))
             for p in projections]
    token_major = []
    fused_forward = attnres.AttnResBackbone._forward_fused
    attnres.AttnResBackbone._forward_fused = lambda self, x: token_major.append(x.shape) or \
        fused_forward(self, x)
    try:
        fast = model.generate(batch, steps=2, noise=noise)
    finally:
        attnres.AttnResBackbone._forward_fused = fused_forward
        for hook in hooks:
            hook.remove()
    assert separate[0] == 0 and len(token_major) == 2  # both steps, through the packed path
    with torch.no_grad():  # a step's in-place update of one projection of each kind
        for p in projections:
            p.weight.mul_(1.5)
        model.transformer.backbone.sublayers[0].function.v.weight.add_(0.01)
    updated = model.generate(batch, steps=2, noise=noise)
    model.fast_inference(False)
    plain = model.generate(batch, steps=2, noise=noise)
    assert not torch.allclose(updated, fast)
    torch.testing.assert_close(updated, plain, atol=1e-5, rtol=1e-5)


def test_bfloat16_encoders_agree_to_bfloat16_rounding():
    """The frozen encoders in bfloat16 (the authors' setting): float32 tokens, within
    bfloat16's precision of the float32 encoders' conditioning, the trained parts in
    float32."""
    model = paper_like()
    batch = batch_of(model)
    with torch.no_grad():
        plain = model.encode(batch)
        model.encoders_in(torch.bfloat16)
        half = model.encode(batch)
    assert half.dtype == torch.float32
    assert next(model.vision["shared"].model.parameters()).dtype == torch.bfloat16
    assert model.transformer.head.weight.dtype == torch.float32
    scale = plain.abs().max()
    assert (half - plain).abs().max() <= 0.05 * scale
    assert (half - plain).abs().max() > 0  # it did compute in bfloat16


def test_the_policy_options_of_the_fast_path(tmp_path):
    """``--policy-kwargs fast=true encoder_dtype=bfloat16 compile=true`` build; torch.compile
    (Inductor on this CPU; on a GPU with CUDA graphs) gives the eager chunk to float32
    rounding; an unknown dtype is one clear error."""
    from reactvla_bench.policies.reactvla.checkpoint import save_checkpoint
    from reactvla_bench.registry import make_policy

    torch.manual_seed(0)
    config = preset("tiny", state_dim=6, action_dim=3, instructions=("open",),
                    vision_encoder="none", cameras=())
    save_checkpoint(tmp_path / "ck", ReactVLA(config).eval(), config)
    batch = {"state": torch.randn(2, 6), "instruction": ["open", "open"]}

    def chunk(policy):
        generators = [torch.Generator().manual_seed(i) for i in range(2)]
        with torch.inference_mode():
            return policy.generate(batch, generators)

    eager = chunk(make_policy("reactvla", checkpoint=str(tmp_path / "ck")))
    compiled = make_policy("reactvla", checkpoint=str(tmp_path / "ck"), compile=True,
                           fast=True, encoder_dtype="bfloat16")
    torch.testing.assert_close(chunk(compiled), eager, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(chunk(compiled), eager, atol=1e-5, rtol=1e-5)  # compiled again
    with pytest.raises(ValueError, match="encoder_dtype must be one of"):
        make_policy("reactvla", checkpoint=str(tmp_path / "ck"), encoder_dtype="fp8")


def test_a_model_built_in_inference_mode_samples_the_same():
    """Weights made under torch.inference_mode keep no version counter: the time tokens are
    then made at each call, and the chunk is the same."""
    with torch.inference_mode():
        model = paper_like()
        batch = batch_of(model)
        noise = torch.randn(3, model.config.horizon, 3,
                            generator=torch.Generator().manual_seed(5))
        chunk = model.generate(batch, steps=2, noise=noise)
    assert torch.equal(chunk, plain_generate(paper_like(), batch, 2, noise))


def test_kept_rope_tables_are_those_of_each_length():
    """Tables kept for one sequence length are not handed out for another."""
    from reactvla_bench.policies.reactvla.attnres import RotaryEmbedding

    rope = RotaryEmbedding(8)
    with torch.no_grad():
        for length in (5, 7, 5):
            cos, sin = rope(length, torch.device("cpu"), torch.float32)
            fresh = rope._table(length, torch.device("cpu"), torch.float32)
            assert torch.equal(cos, fresh[0]) and torch.equal(sin, fresh[1])
