"""The Attention-Residual transformer backbone of ReactVLA.

Attention Residuals replace the additive residual stream (paper, method section; reference:
attnres_transformer_components.py, ``AttnResOperator``/``AttnResSubLayer``). The backbone
keeps a list of branches, starting with the input embedding. Before sublayer ``m`` its input
is a per-token softmax mixture of all branches so far,

    h_m = sum_j alpha_{j,m} v_j,   alpha_{., m} = softmax_j(q_m . RMSNorm(v_j)),

with a learned pseudo-query ``q_m`` initialised to zero (training starts from a uniform
average) and a weightless RMSNorm on the keys. The sublayer applies its own pre-norm,
``f_m(RMSNorm(h_m))``, and its output becomes a new branch; the backbone returns the sum of
all branches. ``attention_residuals=False`` gives the paper's "ReactVLA-Vanilla" ablation:
the same sublayers on a standard pre-norm additive residual stream.

Attention is written as explicit matmul-softmax: PyTorch's fused scaled-dot-product kernels
have no forward-mode AD, and the improved-Mean-Flow loss takes a JVP through this network.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


def rms_normalize(x: torch.Tensor, eps: float) -> torch.Tensor:
    """x / sqrt(mean(x^2) + eps) over the last dimension, with no learned scale."""
    return x * torch.rsqrt(x.pow(2).mean(dim=-1, keepdim=True) + eps)


class RMSNorm(nn.Module):
    """Root-mean-square layer norm (Zhang & Sennrich, 2019) with a learned scale."""

    def __init__(self, dim: int, eps: float = 1e-6):
        super().__init__()
        self.eps = eps
        self.weight = nn.Parameter(torch.ones(dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return rms_normalize(x, self.eps) * self.weight


class RotaryEmbedding(nn.Module):
    """Rotary position embedding (Su et al., 2021) over the whole token sequence."""

    keep_tables = True  # False: a table afresh every call (benchmarks/policy_latency.py)

    def __init__(self, head_dim: int, base: float = 10000.0):
        super().__init__()
        inv_freq = base ** (-torch.arange(0, head_dim, 2, dtype=torch.float32) / head_dim)
        self.register_buffer("inv_freq", inv_freq, persistent=False)

    def forward(self, length: int, device: torch.device, dtype: torch.dtype):
        """(cos, sin), each (L, head_dim / 2). Outside autograd each table is computed
        once per length, device and dtype and kept (it depends on nothing else: the same
        numbers every call); with gradients on, afresh (a table made in inference mode
        cannot be saved for backward)."""
        if torch.is_grad_enabled() or not self.keep_tables:
            return self._table(length, device, dtype)
        key = (length, str(device), dtype, torch.is_inference_mode_enabled())
        cache = self.__dict__.setdefault("_tables", {})
        if key not in cache:
            cache[key] = self._table(length, device, dtype)
        return cache[key]

    def _table(self, length: int, device: torch.device, dtype: torch.dtype):
        positions = torch.arange(length, device=device, dtype=self.inv_freq.dtype)
        angles = torch.outer(positions, self.inv_freq)  # (L, head_dim / 2)
        return angles.cos().to(dtype), angles.sin().to(dtype)


def weights_key(*weights: torch.Tensor) -> tuple | None:
    """What identifies the values of ``weights`` for a cache of something made from them:
    each one's storage and version counter (an optimiser step or ``load_state_dict`` bumps
    it), and whether inference mode is on. None for weights made in inference mode, which keep
    no version: what is made from them is made anew at every call."""
    try:
        return (tuple((w.data_ptr(), w._version) for w in weights),
                torch.is_inference_mode_enabled())
    except RuntimeError:
        return None


def packed_weight(module: nn.Module, *weights: torch.Tensor) -> torch.Tensor:
    """``torch.cat(weights)`` (several projections of one input as one matrix product), kept
    on ``module`` while ``weights_key`` says the weights are unchanged."""
    key = weights_key(*weights)
    if key is None:
        return torch.cat(weights)
    kept = module.__dict__.get("_packed")
    if kept is None or kept[0] != key:
        kept = module.__dict__["_packed"] = (key, torch.cat(weights))
    return kept[1]


def apply_rotary(x: torch.Tensor, cos: torch.Tensor, sin: torch.Tensor) -> torch.Tensor:
    """Rotate channel pairs of x (B, heads, L, head_dim) by the position angles."""
    x1, x2 = x[..., 0::2], x[..., 1::2]
    rotated = torch.stack((x1 * cos - x2 * sin, x1 * sin + x2 * cos), dim=-1)
    return rotated.flatten(-2)


class Attention(nn.Module):
    """Bidirectional multi-head (or grouped-query) self-attention with RoPE, no biases.

    ``fused`` (``ReactVLA.fast_inference``): outside autograd, q, k and v from one matrix
    product, and PyTorch's fused ``scaled_dot_product_attention`` (grouped-query heads without
    copying k and v) instead of the explicit softmax(q k^T) v, which the iMF loss's JVP
    differentiates. Equal to float32 rounding (tests/test_reactvla_inference.py)."""

    fused = False

    def __init__(self, d_model: int, n_heads: int, n_kv_heads: int, dropout: float,
                 rope_base: float):
        super().__init__()
        self.n_heads, self.n_kv_heads = n_heads, n_kv_heads
        self.head_dim = d_model // n_heads
        self.q = nn.Linear(d_model, n_heads * self.head_dim, bias=False)
        self.k = nn.Linear(d_model, n_kv_heads * self.head_dim, bias=False)
        self.v = nn.Linear(d_model, n_kv_heads * self.head_dim, bias=False)
        self.o = nn.Linear(n_heads * self.head_dim, d_model, bias=False)
        self.rope = RotaryEmbedding(self.head_dim, rope_base)
        self.attn_dropout = nn.Dropout(dropout)
        self.out_dropout = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        batch, length, _ = x.shape  # (B, L, D)
        fused = self.fused and not torch.is_grad_enabled()
        if fused:
            qkv = F.linear(x, packed_weight(self, self.q.weight, self.k.weight, self.v.weight))
            q, k, v = qkv.split([self.q.out_features, self.k.out_features,
                                 self.v.out_features], dim=-1)
        else:
            q, k, v = self.q(x), self.k(x), self.v(x)
        q = q.view(batch, length, self.n_heads, self.head_dim).transpose(1, 2)
        k = k.view(batch, length, self.n_kv_heads, self.head_dim).transpose(1, 2)
        v = v.view(batch, length, self.n_kv_heads, self.head_dim).transpose(1, 2)
        cos, sin = self.rope(length, x.device, x.dtype)
        q, k = apply_rotary(q, cos, sin), apply_rotary(k, cos, sin)  # (B, h, L, hd)
        if fused:
            out = F.scaled_dot_product_attention(q, k, v,
                                                 enable_gqa=self.n_kv_heads != self.n_heads)
            return self.o(out.transpose(1, 2).reshape(batch, length, -1))
        if self.n_kv_heads != self.n_heads:
            repeat = self.n_heads // self.n_kv_heads
            k, v = k.repeat_interleave(repeat, dim=1), v.repeat_interleave(repeat, dim=1)
        scores = (q @ k.transpose(-2, -1)) * self.head_dim**-0.5  # (B, h, L, L)
        weights = self.attn_dropout(scores.softmax(dim=-1))
        out = (weights @ v).transpose(1, 2).reshape(batch, length, -1)  # (B, L, D)
        return self.out_dropout(self.o(out))


class SwiGLU(nn.Module):
    """Gated feed-forward layer w_down(silu(w_gate x) * w_up x) (Shazeer, 2020).

    ``fused`` (``ReactVLA.fast_inference``): outside autograd, the gate and up projections as
    one matrix product."""

    fused = False

    def __init__(self, d_model: int, hidden: int, dropout: float):
        super().__init__()
        self.gate = nn.Linear(d_model, hidden, bias=False)
        self.up = nn.Linear(d_model, hidden, bias=False)
        self.down = nn.Linear(hidden, d_model, bias=False)
        self.dropout = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.fused and not torch.is_grad_enabled():
            gate, up = F.linear(x, packed_weight(self, self.gate.weight, self.up.weight)).split(
                [self.gate.out_features, self.up.out_features], dim=-1)
        else:
            gate, up = self.gate(x), self.up(x)
        return self.dropout(self.down(F.silu(gate) * up))


class DepthMixer(nn.Module):
    """Softmax attention over depth: mixes the branches so far with a learned pseudo-query."""

    def __init__(self, d_model: int, eps: float):
        super().__init__()
        self.eps = eps
        self.pseudo_query = nn.Parameter(torch.zeros(d_model))  # zero: uniform at init

    def weights(self, branches: torch.Tensor) -> torch.Tensor:
        """Mixing weights (n, B, L) of branches (n, B, L, D); they sum to 1 over n."""
        keys = rms_normalize(branches, self.eps)
        return torch.einsum("d,nbld->nbl", self.pseudo_query, keys).softmax(dim=0)

    def forward(self, branches: torch.Tensor) -> torch.Tensor:
        return torch.einsum("nbl,nbld->bld", self.weights(branches), branches)


class Sublayer(nn.Module):
    """A pre-normed sublayer f(RMSNorm(h)) with its own depth mixer."""

    def __init__(self, function: nn.Module, d_model: int, eps: float):
        super().__init__()
        self.norm = RMSNorm(d_model, eps)
        self.function = function
        self.mixer = DepthMixer(d_model, eps)

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        return self.function(self.norm(h))


class AttnResBackbone(nn.Module):
    """``n_blocks`` blocks of (attention, SwiGLU), joined by Attention Residuals or, for the
    Vanilla ablation, by additive residuals."""

    # inference through preallocated buffers (False: the training path's form, for
    # benchmarks/reactvla_latency.py --fast-path, which times both)
    buffered_inference = True
    # ReactVLA.fast_inference: the buffers laid out token-major, (B*L, n, D), so that each
    # depth mixture is one batched matrix product rather than two einsums (equal to float32
    # rounding, not bit for bit)
    fused = False

    def __init__(self, d_model: int, n_blocks: int, n_heads: int, n_kv_heads: int,
                 ffn_hidden: int, dropout: float, rope_base: float, eps: float,
                 attention_residuals: bool = True):
        super().__init__()
        self.attention_residuals = attention_residuals
        layers = []
        for _ in range(n_blocks):
            layers.append(Sublayer(Attention(d_model, n_heads, n_kv_heads, dropout, rope_base),
                                   d_model, eps))
            layers.append(Sublayer(SwiGLU(d_model, ffn_hidden, dropout), d_model, eps))
        self.sublayers = nn.ModuleList(layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.attention_residuals:
            for sublayer in self.sublayers:
                x = x + sublayer(x)
            return x
        if self.buffered_inference and not torch.is_grad_enabled():  # the same, less work
            return self._forward_fused(x) if self.fused else self._forward_inference(x)
        branches = [x]  # v_0: the input embedding
        for sublayer in self.sublayers:
            h = sublayer.mixer(torch.stack(branches))  # (B, L, D)
            branches.append(sublayer(h))
        return torch.stack(branches).sum(dim=0)

    def _forward_inference(self, x: torch.Tensor) -> torch.Tensor:
        """``forward`` without re-stacking and re-normalising every earlier branch before
        each sublayer: each branch goes once into a preallocated buffer of values and its
        RMS-normalised keys into another (the training path keeps the plain form, which the
        iMF loss's JVP differentiates)."""
        count = len(self.sublayers) + 1
        values = x.new_empty((count, *x.shape))
        keys = x.new_empty((count, *x.shape))
        values[0] = x
        keys[0] = rms_normalize(x, self.sublayers[0].mixer.eps)
        for m, sublayer in enumerate(self.sublayers, start=1):
            mixer = sublayer.mixer
            weights = torch.einsum("d,nbld->nbl", mixer.pseudo_query, keys[:m]).softmax(dim=0)
            out = sublayer(torch.einsum("nbl,nbld->bld", weights, values[:m]))
            values[m] = out
            keys[m] = rms_normalize(out, mixer.eps)
        return values.sum(dim=0)

    def _forward_fused(self, x: torch.Tensor) -> torch.Tensor:
        """``_forward_inference`` with token-major buffers: for each token, the mixing
        weights are its keys so far times the pseudo-query, and its mixture one (1, m) x
        (m, D) product."""
        batch, length, width = x.shape
        count = len(self.sublayers) + 1
        values = x.new_empty((batch * length, count, width))
        keys = x.new_empty((batch * length, count, width))
        values[:, 0] = x.reshape(-1, width)
        keys[:, 0] = rms_normalize(values[:, 0], self.sublayers[0].mixer.eps)
        for m, sublayer in enumerate(self.sublayers, start=1):
            mixer = sublayer.mixer
            weights = torch.matmul(keys[:, :m], mixer.pseudo_query).softmax(dim=-1)  # (BL, m)
            h = torch.bmm(weights[:, None], values[:, :m])  # (BL, 1, D)
            out = sublayer(h.view(batch, length, width)).reshape(-1, width)
            values[:, m] = out
            keys[:, m] = rms_normalize(out, mixer.eps)
        return values.sum(dim=1).view(batch, length, width)
