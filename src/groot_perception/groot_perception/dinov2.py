"""DINOv2 patch features for correspondence matching, from a local checkpoint in the authors' format only.

The network is the DINOv2 ViT (patch 14, layer scale, one class token) written out here so that the official
``dinov2_vit{s,b,l}14_pretrain.pth`` state dicts (facebookresearch/dinov2 key names: ``patch_embed.proj``,
``blocks.<i>.{norm1,attn.qkv,attn.proj,ls1.gamma,norm2,mlp.fc1,mlp.fc2,ls2.gamma}``, ``norm``, ``cls_token``,
``pos_embed``, ``mask_token``) load with ``torch.load(..., weights_only=True)`` and ``strict=True`` — no torch hub,
no download, no other package. Width, depth and heads are read from the checkpoint.

:class:`Dinov2Matcher` is :class:`~groot_perception.correspondence.GeometryMatcher` with one more cost per
(object, proposal): how unlike their mask-pooled patch features are (``1 - cosine``), as the authors' matcher
compares DINOv2 features; the geometry terms stay, so a physically implausible match is still expensive.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Optional, Sequence

import cv2
import numpy as np

from groot_perception.correspondence import GeometryMatcher, Segment

PATCH = 14
FEATURE_SIZE = 448            # the authors' reference size (448 × 448 → 32 × 32 patches)
IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], np.float32)
W_FEATURE = 4.0               # a cosine distance of 0.25 costs as much as one unit of geometry


def _network(embed_dim: int, depth: int, heads: int, positions: int):
    import torch
    from torch import nn

    class Attention(nn.Module):
        def __init__(self):
            super().__init__()
            self.qkv = nn.Linear(embed_dim, 3 * embed_dim)
            self.proj = nn.Linear(embed_dim, embed_dim)

        def forward(self, x):
            b, n, _ = x.shape
            q, k, v = self.qkv(x).reshape(b, n, 3, heads, embed_dim // heads).permute(2, 0, 3, 1, 4)
            x = nn.functional.scaled_dot_product_attention(q, k, v)
            return self.proj(x.transpose(1, 2).reshape(b, n, embed_dim))

    class LayerScale(nn.Module):
        def __init__(self):
            super().__init__()
            self.gamma = nn.Parameter(torch.ones(embed_dim))

        def forward(self, x):
            return x * self.gamma

    class Mlp(nn.Module):
        def __init__(self):
            super().__init__()
            self.fc1 = nn.Linear(embed_dim, 4 * embed_dim)
            self.fc2 = nn.Linear(4 * embed_dim, embed_dim)

        def forward(self, x):
            return self.fc2(nn.functional.gelu(self.fc1(x)))

    class Block(nn.Module):
        def __init__(self):
            super().__init__()
            self.norm1, self.attn, self.ls1 = nn.LayerNorm(embed_dim, eps=1e-6), Attention(), LayerScale()
            self.norm2, self.mlp, self.ls2 = nn.LayerNorm(embed_dim, eps=1e-6), Mlp(), LayerScale()

        def forward(self, x):
            x = x + self.ls1(self.attn(self.norm1(x)))
            return x + self.ls2(self.mlp(self.norm2(x)))

    class PatchEmbed(nn.Module):
        def __init__(self):
            super().__init__()
            self.proj = nn.Conv2d(3, embed_dim, PATCH, PATCH)

    class DinoV2(nn.Module):
        def __init__(self):
            super().__init__()
            self.patch_embed = PatchEmbed()
            self.cls_token = nn.Parameter(torch.zeros(1, 1, embed_dim))
            self.pos_embed = nn.Parameter(torch.zeros(1, positions, embed_dim))
            self.mask_token = nn.Parameter(torch.zeros(1, embed_dim))
            self.blocks = nn.ModuleList(Block() for _ in range(depth))
            self.norm = nn.LayerNorm(embed_dim, eps=1e-6)

        def patch_tokens(self, image):
            """(B, 3, H, W) normalized → (B, H/14, W/14, D) final-norm patch features."""
            b, _, h, w = image.shape
            x = self.patch_embed.proj(image).flatten(2).transpose(1, 2)
            grid = int(math.sqrt(self.pos_embed.shape[1] - 1))
            patches = self.pos_embed[:, 1:].reshape(1, grid, grid, -1).permute(0, 3, 1, 2)
            patches = nn.functional.interpolate(patches, size=(h // PATCH, w // PATCH), mode="bicubic",
                                                align_corners=False).permute(0, 2, 3, 1).reshape(1, -1, embed_dim)
            x = torch.cat([self.cls_token.expand(b, -1, -1) + self.pos_embed[:, :1], x + patches], dim=1)
            for block in self.blocks:
                x = block(x)
            return self.norm(x)[:, 1:].reshape(b, h // PATCH, w // PATCH, embed_dim)

    return DinoV2()


def load_dinov2(path: Path):
    """The network of a local DINOv2 checkpoint (the authors' state-dict format), in eval mode on the CPU."""
    import torch
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"DINOv2 checkpoint {path}: not found (a local dinov2_vit*14_pretrain.pth; nothing is "
                         f"downloaded)")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:
        raise ValueError(f"DINOv2 checkpoint {path}: unreadable ({type(error).__name__}: {error})") from None
    if isinstance(state, dict) and "model" in state and isinstance(state["model"], dict):
        state = state["model"]
    try:
        embed_dim = int(state["cls_token"].shape[-1])
        depth = 1 + max(int(k.split(".")[1]) for k in state if k.startswith("blocks."))
        positions = int(state["pos_embed"].shape[1])
    except (KeyError, ValueError, TypeError, AttributeError):
        raise ValueError(f"DINOv2 checkpoint {path}: expected the facebookresearch/dinov2 state dict (cls_token, "
                         f"pos_embed, blocks.<i>.*)") from None
    if embed_dim % 64 or tuple(state["patch_embed.proj.weight"].shape[-2:]) != (PATCH, PATCH):
        raise ValueError(f"DINOv2 checkpoint {path}: expected a ViT-*/14 (head width 64, 14-pixel patches)")
    network = _network(embed_dim, depth, embed_dim // 64, positions)
    try:
        network.load_state_dict(state, strict=True)
    except RuntimeError as error:
        raise ValueError(f"DINOv2 checkpoint {path}: does not match the DINOv2 ViT ({str(error)[:300]})") from None
    return network.eval()


class Dinov2Matcher(GeometryMatcher):
    """Geometry plus DINOv2 appearance: each segment's patch features pooled over its mask."""
    name = "dinov2"

    def __init__(self, checkpoint: Path) -> None:
        self.checkpoint = Path(checkpoint)
        self.network = load_dinov2(checkpoint)

    def patch_features(self, frame: np.ndarray) -> np.ndarray:
        import torch
        image = cv2.resize(frame, (FEATURE_SIZE, FEATURE_SIZE), interpolation=cv2.INTER_LINEAR).astype(np.float32)
        image = (image / 255.0 - IMAGENET_MEAN) / IMAGENET_STD
        with torch.inference_mode():
            tokens = self.network.patch_tokens(torch.from_numpy(image).permute(2, 0, 1)[None])[0].numpy()
        return tokens / np.maximum(np.linalg.norm(tokens, axis=-1, keepdims=True), 1e-6)

    def attach_features(self, frame: np.ndarray, segments: Sequence[Segment]) -> None:
        features = self.patch_features(frame)
        grid = features.shape[0]
        for segment in segments:
            # Share of each patch the mask covers; patches mostly inside it (the authors' occupancy > 0.5), or
            # every touched one weighted by its share for a segment smaller than a patch.
            occupancy = cv2.resize(segment.mask.astype(np.float32), (grid, grid), interpolation=cv2.INTER_AREA)
            weights = np.where(occupancy > 0.5, 1.0, 0.0) if (occupancy > 0.5).any() else occupancy
            pooled = (features * weights[..., None]).sum((0, 1))
            segment.feature = pooled / max(float(np.linalg.norm(pooled)), 1e-6)

    def unary_costs(self, references, proposals) -> np.ndarray:
        cost = super().unary_costs(references, proposals)
        for i, r in enumerate(references):
            for j, p in enumerate(proposals):
                if r.feature is None or p.feature is None:
                    raise ValueError("dinov2 matcher: segments without features (attach_features first)")
                cost[i, j] += W_FEATURE * (1.0 - float(r.feature @ p.feature))
        return cost


def save_random_checkpoint(path: Path, embed_dim: int = 384, depth: int = 12, seed: int = 0) -> Path:
    """A randomly initialised DINOv2 ViT-*/14 in the authors' format (plumbing tests; its features mean nothing)."""
    import torch
    torch.manual_seed(seed)
    network = _network(embed_dim, depth, embed_dim // 64, positions=(518 // PATCH) ** 2 + 1)
    for name, parameter in network.named_parameters():
        if parameter.dim() > 1 or name.endswith("token"):
            torch.nn.init.trunc_normal_(parameter, std=0.02)
    torch.save(network.state_dict(), path)
    return Path(path)
