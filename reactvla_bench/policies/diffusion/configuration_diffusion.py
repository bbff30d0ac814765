"""Diffusion Policy hyperparameters. "Reference" is real-stanford/diffusion_policy (the
``train_diffusion_unet_hybrid_workspace`` config, ``conditional_unet1d.py``,
``diffusion_unet_hybrid_image_policy.py``) as LeRobot restates it in
``lerobot/policies/diffusion/configuration_diffusion.py``."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

from ..common.config import TrainedPolicyConfig, pick_preset
from ..common.normalize import RANGE_EPS

SAMPLERS = ("ddpm", "ddim")


@dataclass(frozen=True)
class DiffusionConfig(TrainedPolicyConfig):
    TUPLE_FIELDS = ("cameras", "instructions", "betas", "down_dims", "state_drop",
                    "state_noise_dims", "action_margin_dims")

    # --- horizons (reference: n_obs_steps 2, horizon 16, n_action_steps 8; the executed
    # actions start at the newest observation, index n_obs_steps - 1 of the horizon)
    n_obs: int = 2
    horizon: int = 16
    n_action_steps: int = 8
    # samples leave out each demo's last horizon - n_action_steps - n_obs + 1 = 7 steps
    # (LeRobot: drop_n_last_frames; the reference's sampler pads at most n_action_steps - 1)
    drop_last: int = 7
    # --- ConditionalUnet1D (reference: down_dims 512/1024/2048, kernel 5, 8 groups,
    # diffusion_step_embed_dim 128, FiLM predicting scale and bias)
    down_dims: tuple[int, ...] = (512, 1024, 2048)
    kernel_size: int = 5
    n_groups: int = 8
    step_embed_dim: int = 128
    # --- observation encoder (reference: ResNet-18 with GroupNorm, 32 spatial-softmax
    # keypoints, one encoder per camera, random crop to 84x84 of 96x96 frames in training
    # and the centre crop at inference; LeRobot's Linear(64, 64) + ReLU after the keypoints)
    cameras: tuple[str, ...] = ("top", "left_wrist", "right_wrist")
    image_size: int = 96
    crop_size: int | None = 84
    keypoints: int = 32
    shared_encoder: bool = False
    # the privileged object poses in the global condition (the reference's low-dimensional
    # variant conditions on the state vector alone; with no cameras, this is it)
    use_env_state: bool = False
    # --- DDPM (reference: 100 training steps, squaredcos_cap_v2, epsilon prediction, sample
    # clipping to [-1, 1]; 100 inference steps, DDIM optional)
    train_timesteps: int = 100
    beta_schedule: str = "squaredcos_cap_v2"
    clip_sample: float = 1.0
    prediction: str = "epsilon"
    sampler: str = "ddpm"
    inference_steps: int = 100
    # --- the gripper ablations (ours, not the reference's; all off by default). RoboIMI's
    # gripper readings are state indices 7 and 15 and its gripper commands action indices
    # 7 and 15 (envs/roboimi/env.py), "open" the largest command, so on the boundary of
    # min-max normalisation, where the sample clipping to [-1, 1] lets errors only close it.
    # state_drop: state indices the model does not see (0 after normalisation, in training
    # and at inference); state_noise: the standard deviation, in normalised units, of the
    # Gaussian noise added to the state indices state_noise_dims in training only;
    # action_margin: the fraction of each action range added below and above it before
    # min-max normalisation (indices action_margin_dims; none named: every one), so that the
    # data's extremes map to +-1 / (1 + 2 margin), inside the clipping
    state_drop: tuple[int, ...] = ()
    # a range below range_eps makes a dimension constant for the normaliser (scale 1 on the
    # way in, its one value on the way out: common/normalize.py); the reference's 1e-4
    # (diffusion_policy/model/common/normalizer.py, range_eps) by default. RoboIMI's idle arm
    # reads joint angles that wander by up to 4e-4 rad over the demos: above 1e-4 they are
    # scaled by up to 1e4, and the model's own small errors in closed loop put them far
    # outside [-1, 1] (docs/plans/reactivity.md, "Why Diffusion Policy never succeeded")
    range_eps: float = RANGE_EPS
    state_noise: float = 0.0
    state_noise_dims: tuple[int, ...] = ()
    action_margin: float = 0.0
    action_margin_dims: tuple[int, ...] = ()

    LABEL = "Diffusion Policy"

    def checks(self) -> list[tuple[bool, str]]:
        widths_ok = isinstance(self.down_dims, tuple) and len(self.down_dims) >= 2 and all(
            isinstance(d, int) and d > 0 for d in self.down_dims)
        if not widths_ok:  # the checks below need valid widths
            return [(False, f"down_dims must be two or more positive widths, got "
                            f"{self.down_dims!r}")]
        return [
            (self.sampler in SAMPLERS, f"sampler must be one of {SAMPLERS}"),
            (self.prediction == "epsilon", "only epsilon prediction is implemented"),
            (self.beta_schedule == "squaredcos_cap_v2", "only squaredcos_cap_v2 is implemented"),
            (1 <= self.inference_steps <= self.train_timesteps,
             "need 1 <= inference_steps <= train_timesteps"),
            (self.n_obs - 1 + self.n_action_steps <= self.horizon,
             "need n_obs - 1 + n_action_steps <= horizon"),
            (self.horizon % 2 ** (len(self.down_dims) - 1) == 0,
             "horizon must be divisible by 2^(levels - 1)"),
            (self.crop_size is None or self.crop_size <= self.image_size,
             "crop_size must not exceed image_size"),
            *_index_checks("state_drop", self.state_drop, self.state_dim),
            *_index_checks("state_noise_dims", self.state_noise_dims, self.state_dim),
            *_index_checks("action_margin_dims", self.action_margin_dims, self.action_dim),
            (_finite_at_least_0(self.state_noise),
             f"state_noise must be a finite number >= 0, got {self.state_noise!r}"),
            (self.state_noise == 0 or bool(self.state_noise_dims),
             "state_noise needs the state indices it applies to (state_noise_dims)"),
            (_finite_at_least_0(self.action_margin),
             f"action_margin must be a finite number >= 0, got {self.action_margin!r}"),
            (_finite_at_least_0(self.range_eps) and self.range_eps > 0,
             f"range_eps must be a finite number > 0, got {self.range_eps!r}"),
        ]

    @property
    def uses_images(self) -> bool:
        return bool(self.cameras)


def _finite_at_least_0(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and \
        math.isfinite(value) and value >= 0


def _index_checks(name: str, indices: Any, size: int) -> list[tuple[bool, str]]:
    """Whole numbers >= 0, each once, below ``size`` once the data has set it (0 before)."""
    whole = isinstance(indices, tuple) and all(
        isinstance(i, int) and not isinstance(i, bool) and i >= 0 for i in indices)
    if not whole:
        return [(False, f"{name} must be indices (whole numbers >= 0), got {indices!r}")]
    return [(len(set(indices)) == len(indices), f"{name} names an index twice: {indices}"),
            (size <= 0 or all(i < size for i in indices),
             f"{name} {indices} has an index beyond the {size} dimensions of the data")]


# Training as the reference: AdamW lr 1e-4, betas (0.95, 0.999), weight decay 1e-6, cosine
# with 500 warm-up steps (the shared defaults), batch 64; EMA at 0.999 (see README.md).
PAPER = DiffusionConfig(batch_size=64)

# Trains on 2 CPU cores in well under an hour: U-Net widths 128/256/512 and the overhead
# camera alone (the small ReactVLA's input); everything else as the paper configuration.
SMALL = replace(PAPER, name="small", down_dims=(128, 256, 512), cameras=("top",),
                warmup_steps=200, batch_size=16)

TINY = replace(SMALL, name="tiny", down_dims=(16, 32), step_embed_dim=16, n_groups=4,
               keypoints=4, cameras=("top", "left_wrist"), image_size=32, crop_size=28,
               train_timesteps=20, inference_steps=20, horizon=8, n_action_steps=4, drop_last=3,
               warmup_steps=2, batch_size=4)

# Low-dimensional (the reference's lowdim policies: the observation vector as the global
# condition, U-Net 256/512/1024): joint state and object poses, no camera, at the reference's
# batch 64. Sized for the 8 CPU-hour low-dimensional reproduction: U-Net 64/128/256, a step of
# about 0.16 s on one CPU core; and DDIM with 10 inference steps over the 100 trained, as the
# Diffusion Policy paper runs its real-robot policies (its "Accelerating Inference for
# Real-time Control": 100 training and 10 inference iterations), so that the rollouts of
# checkpoint selection fit the budget too.
STATE = replace(SMALL, name="state", cameras=(), use_env_state=True, batch_size=64,
                down_dims=(64, 128, 256), sampler="ddim", inference_steps=10)

PRESETS = {config.name: config for config in (PAPER, SMALL, STATE, TINY)}


def preset(name: str, **overrides: Any) -> DiffusionConfig:
    return pick_preset(PRESETS, "Diffusion Policy", name, **overrides)
