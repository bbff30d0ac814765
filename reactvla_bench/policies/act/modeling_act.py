"""ACT's network and loss (reference: tonyzhaozh/act ``detr/models/detr_vae.py`` DETRVAE and
``detr/models/transformer.py``; LeRobot ``modeling_act.py``).

Training: a CVAE encoder reads [CLS, state, a_1..a_k] and gives mu, log sigma^2 of a 32-D
style latent z. The policy's transformer encoder reads [z, state, image tokens] (image
tokens: the ResNet's layer-4 map through a 1x1 conv, with 2-D sinusoidal positions), its
decoder k learned queries, one per action of the chunk. Loss: L1 over the real (not padded)
actions + kl_weight * KL(q(z) || N(0, I)). Inference: z = 0.
"""

from __future__ import annotations

import math
from typing import Any

import torch
from torch import nn

from ..common.normalize import Normalizer
from ..common.vision import ResNet18GN
from .configuration_act import ACTConfig


def sinusoid_table(positions: int, dim: int) -> torch.Tensor:
    """1-D sinusoidal positions (positions, dim) (reference: ``get_sinusoid_encoding_table``,
    angle p / 10000^(2 floor(j/2) / dim), sin on even j, cos on odd j)."""
    position = torch.arange(positions, dtype=torch.float64)[:, None]
    j = torch.arange(dim)
    angles = position / torch.pow(10000.0, 2 * torch.div(j, 2, rounding_mode="floor") / dim)
    table = torch.where(j % 2 == 0, torch.sin(angles), torch.cos(angles))
    return table.float()


def sine_position_2d(height: int, width: int, dim: int) -> torch.Tensor:
    """DETR's normalised 2-D sine positions (reference: ``PositionEmbeddingSine`` with
    normalize=True, scale 2 pi, temperature 10000): (dim, height, width), the first dim/2
    channels from y, the rest from x."""
    features = dim // 2
    scale, eps = 2 * math.pi, 1e-6
    y = torch.arange(1, height + 1, dtype=torch.float32)[:, None].expand(height, width)
    x = torch.arange(1, width + 1, dtype=torch.float32)[None, :].expand(height, width)
    y = y / (height + eps) * scale
    x = x / (width + eps) * scale
    dim_t = 10000.0 ** (2 * torch.div(torch.arange(features), 2, rounding_mode="floor")
                        / features)

    def encode(grid: torch.Tensor) -> torch.Tensor:
        angles = grid[..., None] / dim_t  # (h, w, features)
        return torch.stack([angles[..., 0::2].sin(), angles[..., 1::2].cos()],
                           dim=-1).flatten(-2)

    return torch.cat([encode(y), encode(x)], dim=-1).permute(2, 0, 1)


class EncoderLayer(nn.Module):
    """Post-norm transformer encoder layer; positions are added to queries and keys only
    (reference: ``TransformerEncoderLayer.forward_post``)."""

    def __init__(self, d: int, heads: int, ffn: int, dropout: float):
        super().__init__()
        self.attention = nn.MultiheadAttention(d, heads, dropout=dropout, batch_first=True)
        self.ffn = nn.Sequential(nn.Linear(d, ffn), nn.ReLU(), nn.Dropout(dropout),
                                 nn.Linear(ffn, d))
        self.norm1, self.norm2 = nn.LayerNorm(d), nn.LayerNorm(d)
        self.dropout1, self.dropout2 = nn.Dropout(dropout), nn.Dropout(dropout)

    def forward(self, x: torch.Tensor, pos: torch.Tensor,
                padding: torch.Tensor | None = None) -> torch.Tensor:
        q = k = x + pos
        x = self.norm1(x + self.dropout1(self.attention(q, k, x, key_padding_mask=padding,
                                                        need_weights=False)[0]))
        return self.norm2(x + self.dropout2(self.ffn(x)))


class DecoderLayer(nn.Module):
    """Post-norm decoder layer: self-attention over the queries, cross-attention to the
    encoder's memory, FFN (reference: ``TransformerDecoderLayer.forward_post``)."""

    def __init__(self, d: int, heads: int, ffn: int, dropout: float):
        super().__init__()
        self.self_attention = nn.MultiheadAttention(d, heads, dropout=dropout, batch_first=True)
        self.cross_attention = nn.MultiheadAttention(d, heads, dropout=dropout,
                                                     batch_first=True)
        self.ffn = nn.Sequential(nn.Linear(d, ffn), nn.ReLU(), nn.Dropout(dropout),
                                 nn.Linear(ffn, d))
        self.norms = nn.ModuleList(nn.LayerNorm(d) for _ in range(3))
        self.dropouts = nn.ModuleList(nn.Dropout(dropout) for _ in range(3))

    def forward(self, x: torch.Tensor, memory: torch.Tensor, memory_pos: torch.Tensor,
                query_pos: torch.Tensor) -> torch.Tensor:
        q = k = x + query_pos
        x = self.norms[0](x + self.dropouts[0](
            self.self_attention(q, k, x, need_weights=False)[0]))
        x = self.norms[1](x + self.dropouts[1](self.cross_attention(
            x + query_pos, memory + memory_pos, memory, need_weights=False)[0]))
        return self.norms[2](x + self.dropouts[2](self.ffn(x)))


def kl_to_standard_normal(mu: torch.Tensor, log_var: torch.Tensor) -> torch.Tensor:
    """KL(N(mu, sigma^2) || N(0, I)) summed over latent dims, averaged over the batch
    (reference: ``kl_divergence`` in act's ``policy.py``, its ``total_kld``)."""
    return (-0.5 * (1 + log_var - mu.pow(2) - log_var.exp())).sum(-1).mean()


def masked_l1(predicted: torch.Tensor, target: torch.Tensor, is_pad: torch.Tensor) -> torch.Tensor:
    """L1 with padded chunk steps zeroed, averaged over every element (reference:
    ``(all_l1 * ~is_pad.unsqueeze(-1)).mean()``)."""
    return ((predicted - target).abs() * (~is_pad).unsqueeze(-1)).mean()


class ACT(nn.Module):
    def __init__(self, config: ACTConfig):
        super().__init__()
        if config.action_dim <= 0 or config.state_dim <= 0:
            raise ValueError("ACT config: state_dim and action_dim must be set from data")
        self.config = config
        d = config.d_model
        layer = lambda: EncoderLayer(d, config.n_heads, config.ffn_hidden,  # noqa: E731
                                     config.dropout)
        # CVAE encoder over [CLS, state, actions]
        if config.use_vae:
            self.vae_cls = nn.Embedding(1, d)
            self.vae_state = nn.Linear(config.state_dim, d)
            self.vae_action = nn.Linear(config.action_dim, d)
            self.vae_layers = nn.ModuleList(layer() for _ in range(config.n_vae_encoder_layers))
            self.vae_latent = nn.Linear(d, 2 * config.latent_dim)
            self.register_buffer("vae_pos", sinusoid_table(2 + config.chunk_size, d)[None],
                                 persistent=False)
        # policy: one backbone shared by the cameras (reference: backbones[0], "HARDCODED")
        if config.cameras:
            self.backbone = ResNet18GN("frozen_batch" if config.backbone_weights else "group")
            self.image_projection = nn.Conv2d(ResNet18GN.width, d, 1)
        self.latent_projection = nn.Linear(config.latent_dim, d)
        self.state_projection = nn.Linear(config.state_dim, d)
        if config.use_env_state:
            self.env_state_projection = nn.Linear(config.env_state_dim, d)
        # positions of the latent, state (and object-pose) tokens
        self.extra_pos = nn.Embedding(2 + int(config.use_env_state), d)
        self.encoder_layers = nn.ModuleList(layer() for _ in range(config.n_encoder_layers))
        self.decoder_layers = nn.ModuleList(
            DecoderLayer(d, config.n_heads, config.ffn_hidden, config.dropout)
            for _ in range(config.n_decoder_layers))
        self.decoder_norm = nn.LayerNorm(d)
        self.queries = nn.Embedding(config.chunk_size, d)
        self.action_head = nn.Linear(d, config.action_dim)
        dims = {"state": config.state_dim, "action": config.action_dim}
        if config.use_env_state:
            dims["env_state"] = config.env_state_dim
        self.normalizer = Normalizer(dims, mode=config.normalization)
        self._image_pos: dict[tuple[int, int], torch.Tensor] = {}
        # reference: Transformer._reset_parameters, which covers the policy's encoder and
        # decoder but not the CVAE encoder (built apart, with PyTorch's default init)
        for module in (self.encoder_layers, self.decoder_layers):
            for p in module.parameters():
                if p.dim() > 1:
                    nn.init.xavier_uniform_(p)

    def parameter_counts(self) -> dict[str, int]:
        def count(*modules) -> int:
            return sum(p.numel() for m in modules for p in m.parameters())

        vae = count(self.vae_cls, self.vae_state, self.vae_action, self.vae_layers,
                    self.vae_latent) if self.config.use_vae else 0
        total = count(self)
        vision = count(self.backbone) if self.config.cameras else 0
        return {"vision_encoder": vision, "cvae_encoder": vae,
                "action_head": total - vision - vae, "total": total}

    def image_pos(self, height: int, width: int, device) -> torch.Tensor:
        key = (height, width)
        if key not in self._image_pos:
            self._image_pos[key] = sine_position_2d(height, width, self.config.d_model)
        return self._image_pos[key].to(device)

    def encode_latent(self, state: torch.Tensor, actions: torch.Tensor,
                      is_pad: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """mu and log sigma^2 of q(z | state, actions), each (B, latent)."""
        batch = state.shape[0]
        tokens = torch.cat([self.vae_cls.weight.expand(batch, 1, -1),
                            self.vae_state(state)[:, None], self.vae_action(actions)], 1)
        padding = torch.cat([torch.zeros(batch, 2, dtype=torch.bool, device=state.device),
                             is_pad], 1)
        for layer in self.vae_layers:
            tokens = layer(tokens, self.vae_pos, padding)
        stats = self.vae_latent(tokens[:, 0])
        return stats[:, : self.config.latent_dim], stats[:, self.config.latent_dim:]

    def forward(self, batch: dict[str, Any], latent: torch.Tensor) -> torch.Tensor:
        """Normalised action chunk (B, k, d_a) for a latent (B, latent_dim)."""
        state = self.normalizer.normalize("state", batch["state"])
        features, positions = [], []
        for camera in self.config.cameras:
            fmap = self.image_projection(self.backbone.feature_map(batch["images"][camera]))
            features.append(fmap.flatten(2).transpose(1, 2))  # (B, h*w, d)
            positions.append(self.image_pos(*fmap.shape[-2:], fmap.device).flatten(1).T)
        extra = [self.latent_projection(latent)[:, None], self.state_projection(state)[:, None]]
        if self.config.use_env_state:
            extra.append(self.env_state_projection(
                self.normalizer.normalize("env_state", batch["env_state"]))[:, None])
        tokens = torch.cat([*extra, *features], 1)
        pos = torch.cat([self.extra_pos.weight, *positions], 0)[None]
        memory = tokens
        for layer in self.encoder_layers:
            memory = layer(memory, pos)
        query_pos = self.queries.weight[None]
        x = torch.zeros_like(query_pos).expand(state.shape[0], -1, -1)
        for layer in self.decoder_layers:
            x = layer(x, memory, pos, query_pos)
        return self.action_head(self.decoder_norm(x))

    def loss(self, batch: dict[str, Any]) -> torch.Tensor:
        actions = self.normalizer.normalize("action", batch["actions"])
        is_pad = batch["action_is_pad"]
        state = self.normalizer.normalize("state", batch["state"])
        batch_size = actions.shape[0]
        if self.config.use_vae:
            mu, log_var = self.encode_latent(state, actions, is_pad)
            latent = mu + (0.5 * log_var).exp() * torch.randn_like(mu)  # reparametrise
            kl = kl_to_standard_normal(mu, log_var)
        else:
            latent = actions.new_zeros(batch_size, self.config.latent_dim)
            kl = actions.new_zeros(())
        predicted = self(batch, latent)
        return masked_l1(predicted, actions, is_pad) + self.config.kl_weight * kl

    @torch.no_grad()
    def generate(self, batch: dict[str, Any]) -> torch.Tensor:
        """Unnormalised chunk (B, k, d_a) with z = 0, the prior's mean."""
        latent = batch["state"].new_zeros(batch["state"].shape[0], self.config.latent_dim)
        return self.normalizer.unnormalize("action", self(batch, latent))
