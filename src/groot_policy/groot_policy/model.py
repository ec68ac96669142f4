"""GROOT's network: object point groups as tokens (numbers from the authors' code).

Per step: each task object's point cloud is grouped (FPS centres × kNN neighbourhoods, done outside the model
by :func:`groot_perception.pointcloud.group_points`), each neighbourhood is encoded by a small PointNet plus a
centre embedding into one token, and a random subset of an object's group tokens is kept (masking: always in
training, at inference when ``mask_at_inference``). Those tokens follow the proprioception tokens into the shared
temporal transformer and GMM head (:mod:`groot_policy.trunk`).

Shapes (B batch, T steps, O objects, G groups, K neighbours): ``neighbourhoods`` (B, T, O, G, K, 3),
``centres`` (B, T, O, G, 3), ``joints`` (B, T, 7), ``gripper`` (B, T, 1).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Optional, Tuple

import torch
from torch import nn
from torch.nn import functional as F

from groot_policy.processing import CENTRE_UNIT_M
from groot_policy.trunk import PolicyTrunk, TrunkConfig


@dataclass(frozen=True)
class GrootConfig(TrunkConfig):
    observation: ClassVar[str] = "points"
    num_objects: int = 2
    num_groups: int = 10
    group_size: int = 64
    encoder_widths: Tuple[int, int, int] = (128, 256, 512)   # Conv1d 3→128→256, [local, global] → 512
    centre_hidden: int = 128
    mask_ratio: float = 0.6                                  # 0.75 on the real robot in the authors' config
    mask_at_inference: bool = False                          # the authors mask at inference too (policy_node)
    ee_relative_centres: bool = False    # each group's centre embedding also reads the centre minus the end effector

    @property
    def visible_groups(self) -> int:
        """Group tokens kept per object when masking: the authors' ``G - int(ratio * G)``."""
        return self.num_groups - int(self.mask_ratio * self.num_groups)


class GroupEncoder(nn.Module):
    """Point-MAE's mini-PointNet over one neighbourhood: shared per-point layers 3→c1→c2, max-pool,
    [global, local] → c3 → E, max-pool. The authors write the per-point layers as Conv1d with kernel 1; the same
    maps as Linear over channels-last points are ~2× faster on CPU (mkldnn's 1×1 convolutions are slow here)."""

    def __init__(self, widths: Tuple[int, int, int], embed_dim: int) -> None:
        super().__init__()
        c1, c2, c3 = widths
        self.lift1, self.norm1, self.lift2 = nn.Linear(3, c1), nn.BatchNorm1d(c1), nn.Linear(c1, c2)
        self.lift3, self.norm2, self.lift4 = nn.Linear(2 * c2, c3), nn.BatchNorm1d(c3), nn.Linear(c3, embed_dim)

    @staticmethod
    def _per_point(norm: nn.BatchNorm1d, x: torch.Tensor) -> torch.Tensor:
        return norm(x.reshape(-1, x.shape[-1])).view(x.shape)

    def forward(self, neighbourhoods: torch.Tensor) -> torch.Tensor:
        """(N, K, 3) → (N, E)."""
        x = self.lift2(torch.relu(self._per_point(self.norm1, self.lift1(neighbourhoods))))   # (N, K, c2)
        pooled = x.max(dim=1).values                                                          # (N, c2)
        # lift3 of [pooled, x] per point, as its pooled half once per neighbourhood plus its per-point half: the
        # same function (to float rounding) for half of lift3's per-point multiplications, the largest layer here
        c2 = x.shape[-1]
        x = F.linear(x, self.lift3.weight[:, c2:]) + F.linear(pooled, self.lift3.weight[:, :c2],
                                                              self.lift3.bias)[:, None, :]
        x = self.lift4(torch.relu(self._per_point(self.norm2, x)))                            # (N, K, E)
        return x.max(dim=1).values


class GrootPolicyNet(PolicyTrunk):
    observation_keys = ("neighbourhoods", "centres", "joints", "gripper")

    def build_encoder(self, config: GrootConfig) -> None:
        e = config.embed_dim
        self.group_encoder = GroupEncoder(config.encoder_widths, e)
        if config.ee_relative_centres and config.ee_dim != 3:
            raise ValueError(f"policy configuration {config.name!r}: ee_relative_centres needs the end-effector "
                             f"position (ee_dim 3), ee_dim is {config.ee_dim}")
        centre_inputs = 6 if config.ee_relative_centres else 3
        self.centre_embedding = nn.Sequential(nn.Linear(centre_inputs, config.centre_hidden), nn.GELU(),
                                              nn.Linear(config.centre_hidden, e))
        if config.ee_relative_centres:   # the workspace centre the group centres are taken from (metres), to put
            # the end effector in the same units (set_centre_origin; saved with the weights)
            self.register_buffer("centre_origin", torch.zeros(3))

    def set_centre_origin(self, origin_m) -> None:
        """The point normalize_groups subtracts from the group centres (the workspace centre), in metres."""
        self.centre_origin.copy_(torch.as_tensor(origin_m, dtype=torch.float32).reshape(3))

    @property
    def tokens_per_step(self) -> int:
        return 3 + self.config.num_objects * self.groups_kept()

    def groups_kept(self) -> int:
        masking = self.training or self.config.mask_at_inference
        return self.config.visible_groups if masking else self.config.num_groups

    def encode_step_tokens(self, neighbourhoods: torch.Tensor, centres: torch.Tensor, joints: torch.Tensor,
                           gripper: torch.Tensor, generator: Optional[torch.Generator] = None) -> torch.Tensor:
        """Tokens of each step, before temporal encoding: (B, T, tokens_per_step, E)."""
        return self.tokens_of_groups(*self.select_groups(neighbourhoods, centres, generator), joints, gripper)

    def select_groups(self, neighbourhoods: torch.Tensor, centres: torch.Tensor,
                      generator: Optional[torch.Generator] = None) -> Tuple[torch.Tensor, torch.Tensor]:
        """The groups that are encoded: all, or when masking a random subset of each object's, exactly
        ``groups_kept()``, chosen before encoding (as Point-MAE/GROOT encode only the visible groups: the
        encoder's cost falls with the mask ratio). Groups of another configuration's sizes are refused."""
        c = self.config
        b, t, o, g, k, _ = neighbourhoods.shape
        if (o, g, k) != (c.num_objects, c.num_groups, c.group_size):
            raise ValueError(f"point groups {(o, g, k)}: expected (objects, groups, neighbours) = "
                             f"{(c.num_objects, c.num_groups, c.group_size)} for the '{c.name}' configuration")
        kept = self.groups_kept()
        if kept == g:
            return neighbourhoods, centres
        scores = torch.rand(b, t, o, g, generator=generator, device=neighbourhoods.device)
        index = scores.argsort(dim=-1)[..., :kept]
        return (torch.gather(neighbourhoods, 3, index[..., None, None].expand(-1, -1, -1, -1, k, 3)),
                torch.gather(centres, 3, index[..., None].expand(-1, -1, -1, -1, 3)))

    def tokens_of_groups(self, neighbourhoods: torch.Tensor, centres: torch.Tensor, joints: torch.Tensor,
                         gripper: torch.Tensor) -> torch.Tensor:
        """:meth:`encode_step_tokens` of the selected groups (tensors only: what :class:`TracedInference`
        compiles)."""
        c = self.config
        b, t, o, kept, k, _ = neighbourhoods.shape
        groups = self.group_encoder(neighbourhoods.reshape(-1, k, 3)).view(b, t, o, kept, -1)
        if c.ee_relative_centres:   # the raw arm input ends with the end-effector position in metres
            ee = (joints[..., c.joint_dim:c.joint_dim + 3] - self.centre_origin) / CENTRE_UNIT_M       # (B, T, 3)
            centres = torch.cat([centres, centres - ee[:, :, None, None, :]], dim=-1)
        groups = groups + self.centre_embedding(centres)
        return self.step_tokens(joints, gripper, groups.reshape(b, t, o * kept, -1))
