"""Diffusion Policy's observation encoder, loss and samplers (reference:
diffusion_policy/policy/diffusion_unet_hybrid_image_policy.py; LeRobot
``modeling_diffusion.py``).

Global condition: for each of the n_obs observations, the state and, per camera, the 32
spatial-softmax keypoints of a ResNet-18-GroupNorm feature map through Linear + ReLU, all
concatenated. Training: epsilon-prediction MSE at a uniformly drawn DDPM step. Inference:
100 DDPM steps (or DDIM at a chosen count) from Gaussian noise, x_0 clipped to [-1, 1].
"""

from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from ..common.guidance import eps_guidance
from ..common.noise import Generators, normal
from ..common.normalize import Normalizer
from ..common.vision import ResNet18GN, SpatialSoftmax
from .configuration_diffusion import DiffusionConfig
from .schedulers import NoiseSchedule
from .unet import ConditionalUnet1D


class KeypointEncoder(nn.Module):
    """Image (B, 3, H, W) in [0, 1] -> (B, 2 K) features: ResNet-18-GN, spatial softmax,
    Linear(2K, 2K), ReLU (LeRobot's ``DiffusionRgbEncoder``)."""

    def __init__(self, keypoints: int):
        super().__init__()
        self.backbone = ResNet18GN()
        self.pool = SpatialSoftmax(ResNet18GN.width, keypoints)
        self.out = nn.Linear(2 * keypoints, 2 * keypoints)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return torch.relu(self.out(self.pool(self.backbone.feature_map(images)).flatten(1)))


def crop(images: torch.Tensor, size: int, random: bool,
         generator: torch.Generator | None = None) -> torch.Tensor:
    """A size x size crop of (N, 3, H, W): random per image in training (reference:
    ``CropRandomizer``), the centre at inference."""
    height, width = images.shape[-2:]
    if not random:
        top, left = (height - size) // 2, (width - size) // 2
        return images[..., top: top + size, left: left + size]
    tops = torch.randint(0, height - size + 1, (images.shape[0],), generator=generator)
    lefts = torch.randint(0, width - size + 1, (images.shape[0],), generator=generator)
    return torch.stack([image[:, top: top + size, left: left + size]
                        for image, top, left in zip(images, tops.tolist(), lefts.tolist(),
                                                    strict=True)])


class DiffusionPolicyModel(nn.Module):
    def __init__(self, config: DiffusionConfig):
        super().__init__()
        if config.action_dim <= 0 or config.state_dim <= 0:
            raise ValueError("Diffusion Policy config: state_dim and action_dim must be set "
                             "from data")
        self.config = config
        names = ["shared"] if config.shared_encoder else list(config.cameras)
        self.encoders = nn.ModuleDict({name: KeypointEncoder(config.keypoints)
                                       for name in names})
        per_step = config.state_dim + 2 * config.keypoints * len(config.cameras) \
            + (config.env_state_dim if config.use_env_state else 0)
        self.unet = ConditionalUnet1D(config.action_dim, per_step * config.n_obs,
                                      config.step_embed_dim, config.down_dims,
                                      config.kernel_size, config.n_groups)
        self.schedule = NoiseSchedule(config.train_timesteps, config.clip_sample)
        dims = {"state": config.state_dim, "action": config.action_dim}
        if config.use_env_state:
            dims["env_state"] = config.env_state_dim
        self.normalizer = Normalizer(dims, range_eps=config.range_eps)

    def normalizer_margins(self) -> dict[str, tuple[float, tuple[int, ...]]]:
        """The action range's margin (``DiffusionConfig.action_margin``), for the training
        loop's ``fit_normalizer``."""
        return {"action": (self.config.action_margin, self.config.action_margin_dims)}

    def parameter_counts(self) -> dict[str, int]:
        vision = sum(p.numel() for p in self.encoders.parameters())
        unet = sum(p.numel() for p in self.unet.parameters())
        return {"vision_encoder": vision, "action_head": unet, "total": vision + unet}

    def global_condition(self, batch: dict[str, Any]) -> torch.Tensor:
        """(B, n_obs * (S + 2K * cameras)) from states (B, n_obs, S) and images
        {camera: (B, n_obs, 3, H, W)}."""
        state = self.readings(self.normalizer.normalize("state", batch["state"]))
        env_state = self.normalizer.normalize("env_state", batch["env_state"]) \
            if self.config.use_env_state else None
        if state.dim() == 2:  # n_obs = 1 batches come without the step axis
            state = state[:, None]
            env_state = env_state[:, None] if env_state is not None else None
            batch = {**batch, "images": {c: v[:, None] for c, v in
                                         batch.get("images", {}).items()}}
        batch_size, n_obs = state.shape[:2]
        features = [state] if env_state is None else [state, env_state]
        for camera in self.config.cameras:
            frames = batch["images"][camera].flatten(0, 1)  # (B * n_obs, 3, H, W)
            if self.config.crop_size is not None:
                frames = crop(frames, self.config.crop_size, random=self.training)
            encoder = self.encoders["shared" if self.config.shared_encoder else camera]
            features.append(encoder(frames).view(batch_size, n_obs, -1))
        return torch.cat(features, -1).flatten(1)

    def readings(self, state: torch.Tensor) -> torch.Tensor:
        """The normalised state as the model sees it: ``state_drop``'s indices at 0, and in
        training Gaussian noise of ``state_noise`` on ``state_noise_dims`` (the gripper
        ablations; neither by default)."""
        config = self.config
        noisy = self.training and config.state_noise > 0
        if not config.state_drop and not noisy:
            return state
        state = state.clone()
        if noisy:
            dims = list(config.state_noise_dims)
            state[..., dims] += config.state_noise * torch.randn_like(state[..., dims])
        if config.state_drop:
            state[..., list(config.state_drop)] = 0.0
        return state

    def loss(self, batch: dict[str, Any]) -> torch.Tensor:
        actions = self.normalizer.normalize("action", batch["actions"])  # (B, H, A)
        cond = self.global_condition(batch)
        noise = torch.randn_like(actions)
        t = torch.randint(0, self.schedule.timesteps, (actions.shape[0],), device=actions.device)
        predicted = self.unet(self.schedule.add_noise(actions, noise, t), t, cond)
        return F.mse_loss(predicted, noise)  # epsilon prediction

    @torch.no_grad()
    def generate(self, batch: dict[str, Any], steps: int | None = None, sampler: str | None = None,
                 noise: torch.Tensor | None = None,
                 generator: Generators = None,
                 guidance: tuple[torch.Tensor, torch.Tensor, float] | None = None
                 ) -> torch.Tensor:
        """Unnormalised action sequence (B, H, A) covering the n_obs observed steps and
        what follows; the policy executes from index n_obs - 1. ``guidance``: (target,
        weights, max guidance weight) of real-time chunking, the target normalised."""
        config = self.config
        steps = steps or config.inference_steps
        sampler = sampler or config.sampler
        cond = self.global_condition(batch)
        shape = (cond.shape[0], config.horizon, config.action_dim)
        # one generator, or one per row (policies/common/noise.py)
        x = noise if noise is not None else normal(shape, generator, cond.device)
        timesteps = self.schedule.inference_timesteps(steps)
        ratio = self.schedule.timesteps // steps
        for t in timesteps:
            time = torch.full((shape[0],), t, device=cond.device)
            if guidance is None:
                eps = self.unet(x, time, cond)
            else:  # real-time chunking (policies/common/guidance.py)
                target, weights, max_guidance = guidance
                eps = eps_guidance(lambda x_t, time=time: self.unet(x_t, time, cond), x,
                                   float(self.schedule.alphas_cumprod[t]), target, weights,
                                   max_guidance)
            if sampler == "ddim":
                x = self.schedule.ddim_step(eps, t, x, t - ratio)
            else:
                x = self.schedule.ddpm_step(eps, t, x, t - ratio, generator)
        return self.normalizer.unnormalize("action", x)
