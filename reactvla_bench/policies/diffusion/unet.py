"""ConditionalUnet1D (reference: diffusion_policy/model/diffusion/conditional_unet1d.py):
a 1-D U-Net over the action horizon whose residual blocks are FiLM-modulated (scale and
bias) by [diffusion-step embedding, global observation features]."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

# Where WindowConv1d takes one matrix product instead of PyTorch's convolution: inputs of
# at least this many values per output position (in_channels x kernel). On the CPU, for the
# U-Net's short sequences (16, 8, 4 steps), PyTorch's conv1d runs its slow im2col path: the
# product is about 4x faster at 256 channels and 4 steps, 2x at 128 and 8, and slower at 64
# (benchmarks/diffusion_conv_speed.py; the same sums, reassociated).
WINDOW_MIN_INPUTS = 640


class StepEmbedding(nn.Module):
    """Sinusoidal embedding of the integer diffusion step, then Linear-Mish-Linear
    (reference: ``SinusoidalPosEmb(dsed)``, ``Linear(dsed, 4 dsed)``, ``Mish``,
    ``Linear(4 dsed, dsed)``)."""

    def __init__(self, dim: int):
        super().__init__()
        half = dim // 2
        self.register_buffer("frequencies", torch.exp(
            -math.log(10000.0) * torch.arange(half) / (half - 1)), persistent=False)
        self.mlp = nn.Sequential(nn.Linear(dim, 4 * dim), nn.Mish(), nn.Linear(4 * dim, dim))

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        angles = t.float()[:, None] * self.frequencies[None]
        return self.mlp(torch.cat([angles.sin(), angles.cos()], -1))


class WindowConv1d(nn.Conv1d):
    """``nn.Conv1d`` (stride 1, zero padding; the same parameters and state dict) computed
    on the CPU, where it has many input channels, as one matrix product of the unfolded
    windows with the flattened kernel (``WINDOW_MIN_INPUTS``)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        kernel, = self.kernel_size
        if x.device.type != "cpu" or self.in_channels * kernel < WINDOW_MIN_INPUTS or \
                self.stride != (1,) or self.dilation != (1,) or self.groups != 1 or \
                self.padding_mode != "zeros" or x.dim() != 3:
            return super().forward(x)
        pad, = self.padding
        batch, _, length = x.shape
        # (B, C, L', k) windows -> (B L', C k), C major as the kernel's (out, C, k) layout
        windows = F.pad(x, (pad, pad)).unfold(2, kernel, 1)
        steps = windows.shape[2]
        rows = windows.permute(0, 2, 1, 3).reshape(batch * steps, -1)
        weight = self.weight.reshape(self.out_channels, -1).t()
        out = rows @ weight if self.bias is None else torch.addmm(self.bias, rows, weight)
        return out.view(batch, steps, self.out_channels).transpose(1, 2)


class ConvBlock(nn.Sequential):
    """Conv1d -> GroupNorm -> Mish (reference: ``Conv1dBlock``)."""

    def __init__(self, inputs: int, outputs: int, kernel: int, groups: int):
        super().__init__(WindowConv1d(inputs, outputs, kernel, padding=kernel // 2),
                         nn.GroupNorm(groups, outputs), nn.Mish())


class ResidualBlock(nn.Module):
    """Two conv blocks with FiLM between them, out = scale * h + bias (reference:
    ``ConditionalResidualBlock1D`` with cond_predict_scale=True)."""

    def __init__(self, inputs: int, outputs: int, cond_dim: int, kernel: int, groups: int):
        super().__init__()
        self.block1 = ConvBlock(inputs, outputs, kernel, groups)
        self.block2 = ConvBlock(outputs, outputs, kernel, groups)
        self.film = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * outputs))
        self.residual = nn.Conv1d(inputs, outputs, 1) if inputs != outputs else nn.Identity()
        self.outputs = outputs

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        scale, bias = self.film(cond).view(-1, 2, self.outputs, 1).unbind(1)
        return self.block2(scale * self.block1(x) + bias) + self.residual(x)


class ConditionalUnet1D(nn.Module):
    def __init__(self, action_dim: int, global_cond_dim: int, step_embed_dim: int = 128,
                 down_dims: tuple[int, ...] = (512, 1024, 2048), kernel: int = 5,
                 groups: int = 8):
        super().__init__()
        self.step_embedding = StepEmbedding(step_embed_dim)
        cond = step_embed_dim + global_cond_dim
        dims = [action_dim, *down_dims]
        pairs = list(zip(dims[:-1], dims[1:], strict=True))
        block = lambda i, o: ResidualBlock(i, o, cond, kernel, groups)  # noqa: E731
        self.down = nn.ModuleList()
        for index, (inputs, outputs) in enumerate(pairs):
            last = index == len(pairs) - 1
            self.down.append(nn.ModuleList([
                block(inputs, outputs), block(outputs, outputs),
                nn.Identity() if last else nn.Conv1d(outputs, outputs, 3, 2, 1)]))
        self.mid = nn.ModuleList([block(down_dims[-1], down_dims[-1]),
                                  block(down_dims[-1], down_dims[-1])])
        # Every up level upsamples: the reference's ``is_last = ind >= num_resolutions - 1``
        # never holds on this path, and the first level's skip goes unused, as there.
        self.up = nn.ModuleList()
        for inputs, outputs in reversed(pairs[1:]):
            self.up.append(nn.ModuleList([
                block(outputs * 2, inputs), block(inputs, inputs),
                nn.ConvTranspose1d(inputs, inputs, 4, 2, 1)]))
        self.final = nn.Sequential(ConvBlock(down_dims[0], down_dims[0], kernel, groups),
                                   nn.Conv1d(down_dims[0], action_dim, 1))

    def forward(self, sample: torch.Tensor, t: torch.Tensor,
                global_cond: torch.Tensor) -> torch.Tensor:
        """sample (B, T, A), t (B,), global_cond (B, G) -> (B, T, A)."""
        x = sample.transpose(1, 2)
        cond = torch.cat([self.step_embedding(t), global_cond], -1)
        skips = []
        for first, second, downsample in self.down:
            x = second(first(x, cond), cond)
            skips.append(x)
            x = downsample(x)
        for module in self.mid:
            x = module(x, cond)
        for first, second, upsample in self.up:
            x = torch.cat([x, skips.pop()], 1)
            x = upsample(second(first(x, cond), cond))
        return self.final(x).transpose(1, 2)
