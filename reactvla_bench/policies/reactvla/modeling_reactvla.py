"""ReactVLA: an improved-Mean-Flow action generator on an Attention-Residual transformer.

The action transformer reads the token sequence (paper, method section)

    X = [phi(r), phi(t), W_c C, W_a z_t]

where phi is a sinusoidal embedding followed by a linear projection (one token per time;
reference: one projection shared by r and t), C the conditioning tokens
[E_vis(cam_1), ..., E_vis(cam_n), E_text(instruction), E_prop(state)] and z_t the noisy
action chunk (H x d_a). After the backbone, the last H tokens go through RMSNorm and a
linear layer to d_a: the average velocity u(z_t, r, t | C).
"""

from __future__ import annotations

import math
from typing import Any

import torch
from torch import nn

from ..common.guidance import sample_flow_guided
from ..common.noise import Generators, normal
from ..common.normalize import Normalizer
from .attnres import Attention, AttnResBackbone, RMSNorm, SwiGLU, weights_key
from .configuration_reactvla import ReactVLAConfig
from .encoders import InstructionEmbedding, ResNet18GN, SiglipEncoder, SmolVLMTextEncoder
from .imf import grid as imf_grid
from .imf import imf_loss, sample, sample_times


class SinusoidalTime(nn.Module):
    """t in [0, 1] -> (B, d): [sin(t f_i), cos(t f_i)], f_i = 10000^(-i / (d/2 - 1))
    (reference: utils.py ``SinusoidalPosEmb``; times are not scaled by 1000)."""

    def __init__(self, dim: int):
        super().__init__()
        half = dim // 2
        frequencies = torch.exp(-math.log(10000.0) * torch.arange(half) / max(half - 1, 1))
        self.register_buffer("frequencies", frequencies, persistent=False)

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        angles = t.to(self.frequencies.dtype)[:, None] * self.frequencies[None]  # (B, d / 2)
        return torch.cat([angles.sin(), angles.cos()], dim=-1)


class ActionTransformer(nn.Module):
    """u(z_t, r, t | C): the part of ReactVLA the improved-Mean-Flow JVP goes through."""

    def __init__(self, config: ReactVLAConfig):
        super().__init__()
        d = config.d_model
        self.horizon = config.horizon
        self.time_embedding = SinusoidalTime(d)
        self.time_projection = nn.Linear(d, d)  # phi: shared by r and t
        self.action_projection = nn.Linear(config.action_dim, d)  # W_a
        self.embedding_dropout = nn.Dropout(config.dropout)
        self.backbone = AttnResBackbone(
            d, config.n_blocks, config.n_heads, config.n_kv_heads, config.ffn_hidden,
            config.dropout, config.rope_base, config.rms_eps, config.attention_residuals)
        self.out_norm = RMSNorm(d, config.rms_eps)
        self.head = nn.Linear(d, config.action_dim)

    def time_tokens(self, r: torch.Tensor, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The tokens of r and t, each (B, 1, D): phi(sinusoid(.)), one projection shared."""
        return (self.time_projection(self.time_embedding(r))[:, None],
                self.time_projection(self.time_embedding(t))[:, None])

    def forward(self, z: torch.Tensor, r: torch.Tensor, t: torch.Tensor,
                condition: torch.Tensor,
                time_tokens: tuple[torch.Tensor, torch.Tensor] | None = None) -> torch.Tensor:
        """``time_tokens``: those of (r, t), made beforehand (``ReactVLA.generate``)."""
        time_r, time_t = time_tokens if time_tokens is not None else self.time_tokens(r, t)
        actions = self.action_projection(z)  # (B, H, D)
        tokens = torch.cat([time_r, time_t, condition, actions], dim=1)  # (B, 2 + Tc + H, D)
        hidden = self.backbone(self.embedding_dropout(tokens))
        return self.head(self.out_norm(hidden[:, -self.horizon:]))  # (B, H, d_a)


class ReactVLA(nn.Module):
    """Encoders, conditioning projections and the action transformer, with the iMF loss and
    the few-step sampler."""

    def __init__(self, config: ReactVLAConfig, vision_config=None, text_config=None):
        super().__init__()
        if config.action_dim <= 0 or config.state_dim <= 0:
            raise ValueError("ReactVLA config: state_dim and action_dim must be set from data")
        self.config = config
        d = config.d_model
        self.vision = self._vision_encoders(config, vision_config)
        self.text = self._text_encoder(config, text_config)
        projections = {"prop": nn.Linear(config.state_dim, d)}  # E_prop (with bias), one token
        if self.vision is not None:
            width = config.vision_width if config.vision_encoder == "resnet18_gn" else \
                next(iter(self.vision.values())).width
            projections["vision"] = nn.Linear(width, d)
        if self.text is not None:
            projections["text"] = nn.Linear(self.text.width, d)
        if config.use_env_state:
            projections["env"] = nn.Linear(config.env_state_dim, d)
        self.condition_projections = nn.ModuleDict(projections)  # W_c, one block a modality
        self.transformer = ActionTransformer(config)
        dims = {"state": config.state_dim, "action": config.action_dim}
        if config.use_env_state:
            dims["env_state"] = config.env_state_dim
        self.normalizer = Normalizer(dims)
        self.apply(self._init_weights)

    @staticmethod
    def _init_weights(module: nn.Module) -> None:
        # Reference (imf_transformer1d.py): Linear weights N(0, 0.02), zero biases. The
        # depth mixers' pseudo-queries stay zero, as the paper requires.
        if isinstance(module, nn.Linear):
            if getattr(module, "_frozen_pretrained", False):
                return
            nn.init.normal_(module.weight, std=0.02)
            if module.bias is not None:
                nn.init.zeros_(module.bias)

    @staticmethod
    def _vision_encoders(config: ReactVLAConfig, vision_config) -> nn.ModuleDict | None:
        if config.vision_encoder == "none":
            return None
        if config.vision_encoder == "resnet18_gn":  # one encoder per camera
            return nn.ModuleDict({camera: ResNet18GN() for camera in config.cameras})
        shared = SiglipEncoder(config.vision_path, vision_config)
        for module in shared.modules():
            module._frozen_pretrained = True
        return nn.ModuleDict({"shared": shared})

    @staticmethod
    def _text_encoder(config: ReactVLAConfig, text_config) -> nn.Module | None:
        if config.text_encoder == "none":
            return None
        if config.text_encoder == "instruction_embedding":
            return InstructionEmbedding(config.instructions, config.text_width)
        encoder = SmolVLMTextEncoder(config.text_path, text_config, config.max_text_tokens)
        for module in encoder.modules():
            module._frozen_pretrained = True
        return encoder

    # ------------------------------------------------------------------------- parameters

    def parameter_counts(self) -> dict[str, int]:
        """Parameters of the action head (transformer and projections) and of each encoder."""
        def count(module: nn.Module | None) -> int:
            return sum(p.numel() for p in module.parameters()) if module is not None else 0

        return {
            "action_head": count(self.transformer) + count(self.condition_projections),
            "vision_encoder": count(self.vision),
            "text_encoder": count(self.text),
            "total": count(self),
        }

    # --------------------------------------------------------------------------- encoding

    # ----------------------------------------------------------------- faster inference

    shared_vision_pass = False  # fast_inference: every camera in one pass of the encoder

    def fast_inference(self, enabled: bool = True) -> ReactVLA:
        """Inference with less work, equal to float32 rounding (not bit for bit): in the
        action transformer, fused attention with one q/k/v product
        (``attnres.Attention.fused``), one gate/up product (``attnres.SwiGLU.fused``) and
        token-major depth mixing (``attnres.AttnResBackbone.fused``); with one shared image
        encoder (SigLIP), every camera's frames in one pass of it."""
        for module in self.modules():
            if isinstance(module, (Attention, SwiGLU, AttnResBackbone)):
                module.fused = enabled
        self.shared_vision_pass = enabled
        return self

    def encoders_in(self, dtype: torch.dtype) -> ReactVLA:
        """The frozen pretrained encoders (SigLIP, SmolVLM's text layers) computing in
        ``dtype`` (the authors' bfloat16); their tokens come back as float32, and everything
        trained stays in float32. The light encoders, trained with the rest, are left as
        they are."""
        for encoder in ([*self.vision.values()] if self.vision is not None else []) + [
                self.text]:
            if isinstance(encoder, (SiglipEncoder, SmolVLMTextEncoder)):
                encoder.model.to(dtype)
        self.__dict__.pop("_text_cache", None)
        return self

    def encode(self, batch: dict[str, Any]) -> torch.Tensor:
        """Conditioning tokens W_c C, (B, Tc, D), from an observation batch: ``state`` (B, S),
        ``images`` {camera: (B, 3, H, W) in [0, 1]}, ``instruction`` [str] * B, and
        ``env_state`` (B, E) where the config uses it."""
        state = batch["state"]
        device = state.device
        tokens = []
        cameras = self.config.cameras
        if self.vision is not None and self.shared_vision_pass and "shared" in self.vision \
                and len(cameras) > 1:
            frames = torch.cat([batch["images"][camera] for camera in cameras])
            encoded = self.condition_projections["vision"](self.vision["shared"](frames))
            tokens.extend(encoded.chunk(len(cameras)))  # camera by camera, as below
        elif self.vision is not None:
            for camera in self.config.cameras:
                encoder = self.vision[camera] if camera in self.vision else self.vision["shared"]
                tokens.append(self.condition_projections["vision"](
                    encoder(batch["images"][camera])))  # (B, tokens, D)
        if self.text is not None:
            tokens.append(self.condition_projections["text"](
                self._text_tokens(list(batch["instruction"]), device)))
        tokens.append(self.condition_projections["prop"](
            self.normalizer.normalize("state", state))[:, None])
        if self.config.use_env_state:
            tokens.append(self.condition_projections["env"](
                self.normalizer.normalize("env_state", batch["env_state"]))[:, None])
        return torch.cat(tokens, dim=1)

    cache_instructions = True  # False: encode every call (benchmarks/reactvla_latency.py)
    keep_time_tokens = True  # False: the time tokens made at every call (the same numbers)

    def _text_tokens(self, instructions: list[str], device: torch.device) -> torch.Tensor:
        """The text encoder's tokens of each instruction; at inference (eval mode, no
        gradients) each instruction is encoded once and kept (its tokens are padded to a
        fixed length, so a row never depends on the others), as an episode's instruction
        does not change from call to call."""
        if self.training or torch.is_grad_enabled() or not self.cache_instructions:
            return self.text(instructions, device)
        cache = self.__dict__.setdefault("_text_cache", {})
        keys = [(text, str(device)) for text in instructions]
        for key in set(keys) - cache.keys():
            cache[key] = self.text([key[0]], device)
        return torch.cat([cache[key] for key in keys])

    def train(self, mode: bool = True):
        self.__dict__.pop("_text_cache", None)  # the weights may change now
        return super().train(mode)

    def load_state_dict(self, *args, **kwargs):
        self.__dict__.pop("_text_cache", None)
        return super().load_state_dict(*args, **kwargs)

    def velocity(self, condition: torch.Tensor):
        """u(., r, t | C) with the conditioning closed over: the function the JVP takes."""
        return lambda z, r, t: self.transformer(z, r, t, condition)

    def grid_velocity(self, condition: torch.Tensor, steps: int):
        """``velocity`` for ``imf.sample``'s grid of ``steps`` steps, called once a step in
        order: the time tokens of each step are made once per grid and batch size (the same
        computation on the same times, kept), not at every call."""
        tokens = iter(self._grid_time_tokens(steps, condition.shape[0], condition.device))
        return lambda z, r, t: self.transformer(z, r, t, condition, time_tokens=next(tokens))

    def _grid_time_tokens(self, steps: int, batch: int, device: torch.device) -> list:
        projection = self.transformer.time_projection

        def make() -> list:
            grid, ones = imf_grid(steps, batch, device)
            return [self.transformer.time_tokens(ones * r, ones * t)
                    for t, r in zip(grid[:-1], grid[1:], strict=True)]

        # in-place updates of phi (an EMA copy in training) change its key
        versions = weights_key(projection.weight, projection.bias)
        if versions is None:  # weights made in inference mode keep no versions: made anew
            return make()
        key = (steps, batch, str(device), versions)
        cache = self.__dict__.setdefault("_time_cache", {})
        if key not in cache:
            if len(cache) > 64:
                cache.clear()
            cache[key] = make()
        return cache[key]

    # ---------------------------------------------------------------------- train and act

    def loss(self, batch: dict[str, Any], generator: torch.Generator | None = None):
        """The iMF loss (``imf.imf_loss``) of a batch with ``actions`` (B, H, d_a)."""
        actions = self.normalizer.normalize("action", batch["actions"])
        condition = self.encode(batch)
        batch_size = actions.shape[0]
        r, t = sample_times(batch_size, self.config.time_mu, self.config.time_sigma,
                            self.config.flow_matching_fraction, generator, actions.device)
        noise = torch.randn(actions.shape, generator=generator, device=actions.device)
        return imf_loss(self.velocity(condition), actions, noise, r, t, self.config.loss,
                        self.config.huber_delta)

    @torch.no_grad()
    def generate(self, batch: dict[str, Any], steps: int | None = None,
                 noise: torch.Tensor | None = None,
                 generator: Generators = None) -> torch.Tensor:
        """An unnormalised action chunk (B, H, d_a); the observation is encoded once.
        ``generator``: one, or one per row (policies/common/noise.py)."""
        condition = self.encode(batch)
        shape = (condition.shape[0], self.config.horizon, self.config.action_dim)
        if noise is None:
            noise = normal(shape, generator, condition.device)
        steps = steps or self.config.inference_steps
        velocity = self.grid_velocity(condition, steps) if self.keep_time_tokens else \
            self.velocity(condition)
        chunk = sample(velocity, noise, steps)
        return self.normalizer.unnormalize("action", chunk)

    @torch.no_grad()
    def generate_guided(self, batch: dict[str, Any], target: torch.Tensor,
                        weights: torch.Tensor, max_guidance: float, steps: int | None = None,
                        noise: torch.Tensor | None = None,
                        generator: Generators = None) -> torch.Tensor:
        """``generate`` with real-time chunking's guidance towards ``target`` (normalised,
        (B, H, d_a)) under ``weights`` ((B, H, 1)); policies/common/guidance.py."""
        condition = self.encode(batch)
        shape = (condition.shape[0], self.config.horizon, self.config.action_dim)
        if noise is None:
            noise = normal(shape, generator, condition.device)
        chunk = sample_flow_guided(self.velocity(condition), noise,
                                   steps or self.config.inference_steps, target, weights,
                                   max_guidance)
        return self.normalizer.unnormalize("action", chunk)
