"""The ResNet-18 backbone with GroupNorm that the light configurations of every learned
policy train from scratch (no ImageNet weights can be downloaded here), its frozen-BatchNorm
form for ImageNet weights a user has on disk (ACT's reference), and the spatial-softmax
keypoint pooling of Diffusion Policy."""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


def group_norm(channels: int) -> nn.GroupNorm:
    # 16 channels a group, the replacement of BatchNorm that Diffusion Policy uses for
    # from-scratch vision encoders (diffusion_policy/model/vision/multi_image_obs_encoder.py).
    return nn.GroupNorm(channels // 16, channels)


class FrozenBatchNorm2d(nn.Module):
    """BatchNorm with fixed statistics and affine parameters, all buffers (DETR's and ACT's
    ``FrozenBatchNorm2d``, eps 1e-5)."""

    def __init__(self, channels: int):
        super().__init__()
        for name, fill in (("weight", 1.0), ("bias", 0.0), ("running_mean", 0.0),
                           ("running_var", 1.0)):
            self.register_buffer(name, torch.full((channels,), fill))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        scale = self.weight * (self.running_var + 1e-5).rsqrt()
        shift = self.bias - self.running_mean * scale
        return x * scale[None, :, None, None] + shift[None, :, None, None]


NORMS = {"group": group_norm, "frozen_batch": FrozenBatchNorm2d}


class BasicBlock(nn.Module):
    """ResNet basic block (He et al., 2016)."""

    def __init__(self, inputs: int, outputs: int, stride: int, norm=group_norm):
        super().__init__()
        self.conv1 = nn.Conv2d(inputs, outputs, 3, stride, 1, bias=False)
        self.norm1 = norm(outputs)
        self.conv2 = nn.Conv2d(outputs, outputs, 3, 1, 1, bias=False)
        self.norm2 = norm(outputs)
        self.shortcut = nn.Identity() if stride == 1 and inputs == outputs else nn.Sequential(
            nn.Conv2d(inputs, outputs, 1, stride, bias=False), norm(outputs))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = torch.relu(self.norm1(self.conv1(x)))
        return torch.relu(self.norm2(self.conv2(y)) + self.shortcut(x))


class ResNet18GN(nn.Module):
    """ResNet-18 (layers 2-2-2-2, widths 64-512) with GroupNorm (or, ``norm="frozen_batch"``,
    frozen BatchNorm for ImageNet weights), no pooling head: an image (B, 3, H, W) in [0, 1]
    becomes its final feature map as tokens (B, H/32 * W/32, 512).

    The layout is torchvision's ``resnet18`` with ``norm_layer`` swapped; it is written out
    here so the light configuration needs only ``torch``. ``load_torchvision`` reads a
    torchvision ``resnet18`` state dict from a local file.
    """

    width = 512

    def __init__(self, norm: str = "group"):
        super().__init__()
        if norm not in NORMS:
            raise ValueError(f"backbone norm must be one of {sorted(NORMS)}, got {norm!r}")
        layer = NORMS[norm]
        self.stem = nn.Sequential(nn.Conv2d(3, 64, 7, 2, 3, bias=False), layer(64),
                                  nn.ReLU(), nn.MaxPool2d(3, 2, 1))
        stages, inputs = [], 64
        for outputs, stride in ((64, 1), (128, 2), (256, 2), (512, 2)):
            stages += [BasicBlock(inputs, outputs, stride, layer),
                       BasicBlock(outputs, outputs, 1, layer)]
            inputs = outputs
        self.stages = nn.Sequential(*stages)
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1),
                             persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1),
                             persistent=False)

    @staticmethod
    def torchvision_name(name: str) -> str:
        """Our parameter name -> torchvision's (``stages.3.norm1.weight`` ->
        ``layer2.1.bn1.weight``)."""
        parts = name.split(".")
        if parts[0] == "stem":
            return {"0": "conv1", "1": "bn1"}[parts[1]] + "." + ".".join(parts[2:])
        stage, block = divmod(int(parts[1]), 2)
        rest = ".".join(parts[2:]).replace("norm", "bn").replace("shortcut", "downsample")
        return f"layer{stage + 1}.{block}.{rest}"

    def load_torchvision(self, path: str | Path) -> None:
        """ImageNet (or any) weights of torchvision's ``resnet18`` from a local ``.pth`` or
        ``.safetensors`` file; the classifier head is ignored, anything else missing is an
        error."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"backbone weights {str(path)!r} do not exist")
        if path.suffix == ".safetensors":
            from safetensors.torch import load_file

            source = load_file(str(path))
        else:
            source = torch.load(path, map_location="cpu", weights_only=True)
        own = self.state_dict()
        missing = [self.torchvision_name(k) for k in own if self.torchvision_name(k) not in source]
        if missing:
            raise ValueError(f"{path} is not a torchvision resnet18 state dict with this "
                             f"backbone's norm layers: missing {missing[:4]}")
        self.load_state_dict({k: source[self.torchvision_name(k)] for k in own})

    def feature_map(self, images: torch.Tensor) -> torch.Tensor:
        return self.stages(self.stem((images - self.mean) / self.std))  # (B, 512, h, w)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.feature_map(images).flatten(2).transpose(1, 2)  # (B, h * w, 512)


class SpatialSoftmax(nn.Module):
    """Keypoints from a feature map (Levine et al., 2016), as Diffusion Policy's robomimic
    encoder pools its ResNet: a 1x1 conv to K maps, a softmax over each map's positions, and
    each map's expected (x, y) in [-1, 1]: (B, C, h, w) -> (B, K, 2)."""

    def __init__(self, channels: int, keypoints: int = 32):
        super().__init__()
        self.keypoints = nn.Conv2d(channels, keypoints, 1)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        maps = self.keypoints(features)  # (B, K, h, w)
        height, width = maps.shape[-2:]
        ys = torch.linspace(-1.0, 1.0, height, device=maps.device, dtype=maps.dtype)
        xs = torch.linspace(-1.0, 1.0, width, device=maps.device, dtype=maps.dtype)
        grid_y, grid_x = torch.meshgrid(ys, xs, indexing="ij")
        weights = maps.flatten(2).softmax(-1)  # (B, K, h * w)
        x = (weights * grid_x.reshape(1, 1, -1)).sum(-1)
        y = (weights * grid_y.reshape(1, 1, -1)).sum(-1)
        return torch.stack([x, y], dim=-1)
