"""The end-to-end baseline: a policy on raw RGB-D images, for the generalization comparison.

What a user would otherwise pick: robomimic's visual BC recipe — a convolutional trunk trained from scratch (no
pretrained weights exist offline, for either method) with a spatial-softmax keypoint head — feeding exactly the
same per-step tokens, block-causal temporal transformer and GMM head as GROOT, trained on the same demonstrations
with the same loop and budget. Input per step: the 84×84 RGB image and depth (metres) of the model-resolution
frame, plus the same proprioception. Training adds a random shift of up to 4 px (robomimic's crop augmentation).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Optional, Tuple

import torch
import torch.nn.functional as F
from torch import nn

from groot_policy.trunk import PolicyTrunk, TrunkConfig

DEPTH_CENTRE_M, DEPTH_SCALE_M = 1.0, 0.5     # depth → (d − 1 m) / 0.5 m: the tabletop range to order one
SHIFT_PX = 4


@dataclass(frozen=True)
class RgbdConfig(TrunkConfig):
    observation: ClassVar[str] = "rgbd"
    image_size: int = 84                              # square input resolution
    image_channels: Tuple[int, ...] = (32, 64, 64, 128)   # conv trunk widths
    image_keypoints: int = 32                         # spatial-softmax keypoints
    image_tokens: int = 4                             # tokens per step the keypoints are projected to


class SpatialSoftmax(nn.Module):
    """Per channel, the softmax-weighted expected (x, y) image position (Levine et al.; robomimic)."""

    def __init__(self, channels: int, keypoints: int) -> None:
        super().__init__()
        self.project = nn.Conv2d(channels, keypoints, 1)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        b, _, h, w = features.shape
        logits = self.project(features).flatten(2)                                # (B, K, H·W)
        weights = torch.softmax(logits, dim=-1)
        ys, xs = torch.meshgrid(torch.linspace(-1, 1, h, device=features.device),
                                torch.linspace(-1, 1, w, device=features.device), indexing="ij")
        grid = torch.stack([xs.reshape(-1), ys.reshape(-1)], -1)                  # (H·W, 2)
        return (weights @ grid).flatten(1)                                        # (B, 2K)


class ImageEncoder(nn.Module):
    """4-channel (RGB + depth) image → ``tokens`` embeddings: conv trunk, spatial softmax, linear projection."""

    def __init__(self, config: RgbdConfig) -> None:
        super().__init__()
        layers, width = [], 4
        for i, channels in enumerate(config.image_channels):
            stride = 2 if i < len(config.image_channels) - 1 else 1
            layers += [nn.Conv2d(width, channels, 3, stride=stride, padding=1), nn.GroupNorm(8, channels), nn.ReLU()]
            width = channels
        self.trunk = nn.Sequential(*layers)
        self.keypoints = SpatialSoftmax(width, config.image_keypoints)
        self.tokens = config.image_tokens
        self.project = nn.Linear(2 * config.image_keypoints, config.image_tokens * config.embed_dim)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """(N, 4, S, S) normalized → (N, tokens, E)."""
        out = self.project(self.keypoints(self.trunk(images)))
        return out.view(images.shape[0], self.tokens, -1)


def normalize_images(rgb: torch.Tensor, depth_m: torch.Tensor) -> torch.Tensor:
    """(…, S, S, 3) uint8 and (…, S, S) metres → (…, 4, S, S) float: RGB in [0, 1], depth about 1 m (0 if invalid)."""
    colour = rgb.float().movedim(-1, -3) / 255.0
    depth = torch.nan_to_num(depth_m.float(), nan=0.0, posinf=0.0, neginf=0.0)
    depth = torch.where(depth > 0, (depth - DEPTH_CENTRE_M) / DEPTH_SCALE_M, torch.zeros_like(depth))
    return torch.cat([colour, depth.unsqueeze(-3)], dim=-3)


def random_shift(images: torch.Tensor, generator: Optional[torch.Generator] = None) -> torch.Tensor:
    """(B, T, C, S, S): one random shift of up to SHIFT_PX per sequence (the same for all its steps)."""
    b, t, c, h, w = images.shape
    padded = F.pad(images.reshape(b, t * c, h, w), [SHIFT_PX] * 4, mode="replicate")
    offsets = torch.randint(0, 2 * SHIFT_PX + 1, (b, 2), generator=generator)
    return torch.stack([padded[i, :, y:y + h, x:x + w] for i, (y, x) in enumerate(offsets.tolist())]).view(
        b, t, c, h, w)


class RgbdPolicyNet(PolicyTrunk):
    observation_keys = ("rgb", "depth", "joints", "gripper")

    def build_encoder(self, config: RgbdConfig) -> None:
        self.image_encoder = ImageEncoder(config)

    @property
    def tokens_per_step(self) -> int:
        return 3 + self.config.image_tokens

    def encode_step_tokens(self, rgb: torch.Tensor, depth: torch.Tensor, joints: torch.Tensor, gripper: torch.Tensor,
                           generator: Optional[torch.Generator] = None) -> torch.Tensor:
        """(B, T, S, S, 3) uint8 RGB and (B, T, S, S) depth in metres → (B, T, 3 + image_tokens, E)."""
        b, t = rgb.shape[:2]
        size = self.config.image_size
        if rgb.shape[2:] != (size, size, 3) or depth.shape[2:] != (size, size):
            raise ValueError(f"images {tuple(rgb.shape[2:])} and depth {tuple(depth.shape[2:])}: expected "
                             f"({size}, {size}, 3) and ({size}, {size}) for the '{self.config.name}' configuration")
        images = normalize_images(rgb, depth)
        if self.training:
            images = random_shift(images, generator)
        tokens = self.image_encoder(images.reshape(b * t, *images.shape[2:])).view(b, t, self.config.image_tokens, -1)
        return self.step_tokens(joints, gripper, tokens)
