"""The GROOT policy network (DESIGN §7, numbers from the authors' code; notes/reference-codebases.md §1.2).

Per step: each task object's point cloud is grouped (FPS centres × kNN neighbourhoods, done outside the model
by :func:`groot_perception.pointcloud.group_points`), each neighbourhood is encoded by a small PointNet plus a
centre embedding into one token, a random subset of an object's group tokens is kept (masking, training
only by default), and the step's tokens are ``[action, joints, gripper, visible groups of every object]``.
A block-causal transformer over the history (a step sees its own and earlier steps) reads the action token,
and a GMM head gives the action distribution.

Shapes (B batch, T steps, O objects, G groups, K neighbours): ``neighbourhoods`` (B, T, O, G, K, 3),
``centres`` (B, T, O, G, 3), ``joints`` (B, T, 7), ``gripper`` (B, T, 1).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import asdict, dataclass, replace
from typing import Dict, List, Optional, Tuple

import torch
from torch import nn
from torch.nn import functional as F

#: Point units of the network's inputs. Group centres are taken relative to the workspace centre in 10 cm units and
#: neighbourhood offsets in 2 cm units, so both are of order one. (Scaling both by the workspace size, as an
#: earlier version did, left the offsets at ~0.03 and the trained network ignored its observations.)
CENTRE_UNIT_M = 0.1
NEIGHBOURHOOD_UNIT_M = 0.02


@dataclass(frozen=True)
class PolicyConfig:
    name: str = "paper"
    num_objects: int = 2
    num_groups: int = 10
    group_size: int = 64
    encoder_widths: Tuple[int, int, int] = (128, 256, 512)   # Conv1d 3→128→256, [local, global] → 512
    embed_dim: int = 64
    centre_hidden: int = 128
    mask_ratio: float = 0.6                                  # 0.75 on the real robot in the authors' config
    mask_at_inference: bool = False                          # the authors mask at inference too; see README
    history: int = 10
    layers: int = 4
    heads: int = 6
    head_dim: int = 64
    mlp_dim: int = 256
    dropout: float = 0.1
    temporal_frequency_factor: float = 10.0
    gmm_modes: int = 5
    gmm_hidden: Tuple[int, int] = (1024, 1024)
    gmm_min_std: float = 1e-4
    action_dim: int = 7
    joint_dim: int = 7
    gripper_dim: int = 1
    ee_dim: int = 0                      # end-effector position (/robot/ee_pose) joined to the joint token's input
    ee_relative_centres: bool = False    # each group's centre embedding also reads the centre minus the end effector
    observation: str = "points"          # "points": GROOT; "rgbd": the end-to-end image baseline (baseline.py)
    image_size: int = 84                 # rgbd: square input resolution
    image_channels: Tuple[int, ...] = (32, 64, 64, 128)   # rgbd: conv trunk widths
    image_keypoints: int = 32            # rgbd: spatial-softmax keypoints
    image_tokens: int = 4                # rgbd: tokens per step the keypoints are projected to

    @property
    def visible_groups(self) -> int:
        """Group tokens kept per object when masking: the authors' ``G - int(ratio * G)``."""
        return self.num_groups - int(self.mask_ratio * self.num_groups)

    def to_dict(self) -> Dict:
        return asdict(self)


#: Named configurations. ``cpu`` narrows only the point encoder (the cost that dominates a CPU step) and keeps
#: every interface, token count and the temporal model of ``paper``.
CONFIGS = {
    "paper": PolicyConfig(),
    # The CPU configuration also gives the joint token the end-effector position: with the paper's joints-only
    # proprioception a 100-epoch CPU run had to learn forward kinematics and ignored the object tokens (README).
    # and its GMM components keep a standard deviation of at least 0.05: the demonstrated gripper (exactly ±1)
    # and rotation (≈ 0) let a 1e-4 floor sharpen without bound, which dominated the NLL; overfitting 16 lift
    # windows for 150 steps reached a mode MSE of 0.055 with the 0.05 floor against 0.08–0.27 with 1e-4.
    "cpu": PolicyConfig(name="cpu", encoder_widths=(32, 64, 128), ee_dim=3, gmm_min_std=0.05),
    # ``cpu`` whose group tokens also carry their centre relative to the end effector: the stack policy closed
    # 2-4 cm beside the cube with ``cpu`` (README), having to subtract the end-effector position (joint token)
    # from the centres (group tokens) across attention; here the offset the expert acts on is an input.
    "cpu-ee": PolicyConfig(name="cpu-ee", encoder_widths=(32, 64, 128), ee_dim=3, gmm_min_std=0.05,
                           ee_relative_centres=True),
    # The end-to-end baseline a user would otherwise pick: RGB-D images through a conv trunk with spatial
    # softmax (robomimic's visual encoder, from scratch), the same tokens, temporal transformer and GMM head.
    "rgbd-cpu": PolicyConfig(name="rgbd-cpu", observation="rgbd", num_objects=0, ee_dim=3, gmm_min_std=0.05),
}


def build_network(config: PolicyConfig) -> "GrootPolicyNet":
    """The network class a configuration names (GROOT on point groups, or the RGB-D baseline)."""
    if config.observation == "rgbd":
        from groot_policy.baseline import RgbdPolicyNet
        return RgbdPolicyNet(config)
    if config.observation != "points":
        raise ValueError(f"policy observation {config.observation!r}: expected 'points' or 'rgbd'")
    return GrootPolicyNet(config)


def config_named(name: str, **overrides) -> PolicyConfig:
    if name not in CONFIGS:
        raise ValueError(f"policy configuration {name!r}: expected one of {', '.join(CONFIGS)}")
    return replace(CONFIGS[name], **overrides)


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


class SinusoidalTemporalEncoding(nn.Module):
    """LIBERO's SinusoidalPositionEncoding: one code per step (added to every token of that step)."""

    def __init__(self, dim: int, factor: float) -> None:
        super().__init__()
        inv_freq = 1.0 / (factor ** (torch.arange(0, dim, 2).float() / dim))
        self.register_buffer("inv_freq", inv_freq, persistent=False)

    def forward(self, steps: int) -> torch.Tensor:
        t = torch.arange(steps, device=self.inv_freq.device, dtype=self.inv_freq.dtype)
        angles = t[:, None] * self.inv_freq[None, :]
        return torch.cat([angles.sin(), angles.cos()], dim=-1)               # (T, dim)


class TransformerBlock(nn.Module):
    """Pre-norm attention (heads × head_dim inner width) + GELU MLP, as LIBERO's TransformerDecoder layer."""

    def __init__(self, dim: int, heads: int, head_dim: int, mlp_dim: int, dropout: float) -> None:
        super().__init__()
        self.heads, self.head_dim = heads, head_dim
        self.norm1 = nn.LayerNorm(dim)
        self.qkv = nn.Linear(dim, 3 * heads * head_dim, bias=False)
        self.out = nn.Sequential(nn.Linear(heads * head_dim, dim), nn.Dropout(dropout))
        self.attn_dropout = dropout
        self.norm2 = nn.LayerNorm(dim)
        self.mlp = nn.Sequential(nn.Linear(dim, mlp_dim), nn.GELU(), nn.Dropout(dropout), nn.Linear(mlp_dim, dim),
                                 nn.Dropout(dropout))

    def forward(self, x: torch.Tensor, allowed: Optional[torch.Tensor]) -> torch.Tensor:
        """(B, N, E) → (B, N, E), each token attending where ``allowed`` says."""
        return self.attend(x, *self.keys_values(x), allowed)

    def keys_values(self, x: torch.Tensor):
        """Queries, keys and values of (B, N, E) tokens, each (B, heads, N, head_dim)."""
        b, n, _ = x.shape
        return self.qkv(self.norm1(x)).view(b, n, 3, self.heads, self.head_dim).permute(2, 0, 3, 1, 4).unbind(0)

    def attend(self, x: torch.Tensor, q: torch.Tensor, k: torch.Tensor, v: torch.Tensor,
               allowed: Optional[torch.Tensor]) -> torch.Tensor:
        """The block's output for the tokens ``x`` whose queries are ``q``, attending to keys ``k`` / values ``v``."""
        attended = F.scaled_dot_product_attention(q, k, v, attn_mask=allowed,
                                                  dropout_p=self.attn_dropout if self.training else 0.0)
        x = x + self.out(attended.transpose(1, 2).reshape(x.shape[0], x.shape[1], -1))
        return x + self.mlp(self.norm2(x))


def block_causal_mask(steps: int, tokens_per_step: int, device=None) -> torch.Tensor:
    """(T·N, T·N) bool, True where attention is allowed: every token sees its own step and earlier steps."""
    step_of = torch.arange(steps * tokens_per_step, device=device) // tokens_per_step
    return step_of[None, :] <= step_of[:, None]


class GMMHead(nn.Module):
    """5-mode Gaussian mixture over the action: 2×1024 ReLU MLP, tanh means, softplus std (+ min std)."""

    def __init__(self, dim: int, config: PolicyConfig) -> None:
        super().__init__()
        layers, width = [], dim
        for hidden in config.gmm_hidden:
            layers += [nn.Linear(width, hidden), nn.ReLU(inplace=True)]
            width = hidden
        self.trunk = nn.Sequential(*layers)
        self.modes, self.action_dim, self.min_std = config.gmm_modes, config.action_dim, config.gmm_min_std
        self.means = nn.Linear(width, self.modes * self.action_dim)
        self.stds = nn.Linear(width, self.modes * self.action_dim)
        self.logits = nn.Linear(width, self.modes)

    def forward(self, x: torch.Tensor) -> Dict[str, torch.Tensor]:
        h = self.trunk(x)
        shape = (*x.shape[:-1], self.modes, self.action_dim)
        return {"means": torch.tanh(self.means(h)).view(shape),
                "stds": (F.softplus(self.stds(h)) + self.min_std).view(shape),
                "logits": self.logits(h)}


def gmm_log_prob(params: Dict[str, torch.Tensor], actions: torch.Tensor) -> torch.Tensor:
    """log p(action) under the mixture of diagonal Gaussians; ``actions`` (..., A) → (...)."""
    a = actions.unsqueeze(-2)                                                 # (..., 1, A)
    z = (a - params["means"]) / params["stds"]
    per_mode = (-0.5 * z.pow(2) - params["stds"].log() - 0.5 * math.log(2 * math.pi)).sum(-1)
    return torch.logsumexp(torch.log_softmax(params["logits"], dim=-1) + per_mode, dim=-1)


def gmm_sample(params: Dict[str, torch.Tensor], generator: Optional[torch.Generator] = None,
               mode: bool = False) -> torch.Tensor:
    """A sample of the mixture, or with ``mode=True`` the mean of its most likely component."""
    if mode:
        best = params["logits"].argmax(-1)
        return torch.gather(params["means"], -2, best[..., None, None].expand(*best.shape, 1,
                                                                            params["means"].shape[-1])).squeeze(-2)
    probabilities = torch.softmax(params["logits"], dim=-1)
    flat = probabilities.reshape(-1, probabilities.shape[-1])
    component = torch.multinomial(flat, 1, generator=generator).view(probabilities.shape[:-1])
    index = component[..., None, None].expand(*component.shape, 1, params["means"].shape[-1])
    mean = torch.gather(params["means"], -2, index).squeeze(-2)
    std = torch.gather(params["stds"], -2, index).squeeze(-2)
    noise = torch.randn(mean.shape, generator=generator, device=mean.device, dtype=mean.dtype)
    return mean + std * noise


class GrootPolicyNet(nn.Module):
    def __init__(self, config: PolicyConfig) -> None:
        super().__init__()
        self.config = config
        e = config.embed_dim
        self.group_encoder = GroupEncoder(config.encoder_widths, e)
        if config.ee_relative_centres and config.ee_dim != 3:
            raise ValueError(f"policy configuration {config.name!r}: ee_relative_centres needs the end-effector "
                             f"position (ee_dim 3), ee_dim is {config.ee_dim}")
        centre_inputs = 6 if config.ee_relative_centres else 3
        self.centre_embedding = nn.Sequential(nn.Linear(centre_inputs, config.centre_hidden), nn.GELU(),
                                              nn.Linear(config.centre_hidden, e))
        self.action_token = nn.Parameter(torch.zeros(e))
        nn.init.normal_(self.action_token, std=0.02)
        self.joint_token = nn.Linear(config.joint_dim + config.ee_dim, e)
        self.gripper_token = nn.Linear(config.gripper_dim, e)
        self.temporal = SinusoidalTemporalEncoding(e, config.temporal_frequency_factor)
        self.blocks = nn.ModuleList(TransformerBlock(e, config.heads, config.head_dim, config.mlp_dim,
                                                     config.dropout) for _ in range(config.layers))
        self.norm = nn.LayerNorm(e)
        self.head = GMMHead(e, config)
        # Proprioception is z-scored with the training set's statistics (set_proprio_statistics), kept as buffers
        # so a checkpoint carries them: joint angles vary by tenths of a radian around the home pose.
        self.register_buffer("proprio_mean", torch.zeros(self.arm_dim + config.gripper_dim))
        self.register_buffer("proprio_std", torch.ones(self.arm_dim + config.gripper_dim))
        if config.ee_relative_centres:   # the workspace centre the group centres are taken from (metres), to put
            # the end effector in the same units (set_centre_origin; saved with the weights)
            self.register_buffer("centre_origin", torch.zeros(3))

    def set_centre_origin(self, origin_m) -> None:
        """The point normalize_groups subtracts from the group centres (the workspace centre), in metres."""
        self.centre_origin.copy_(torch.as_tensor(origin_m, dtype=torch.float32).reshape(3))

    @property
    def arm_dim(self) -> int:
        """Width of the 'joints' input: the joint angles, then the end-effector position when ee_dim > 0."""
        return self.config.joint_dim + self.config.ee_dim

    def set_proprio_statistics(self, joints: torch.Tensor, gripper: torch.Tensor) -> None:
        """From (N, arm_dim) and (N, gripper_dim) training samples; a near-constant input keeps unit scale."""
        values = torch.cat([torch.as_tensor(joints, dtype=torch.float32).reshape(-1, self.arm_dim),
                            torch.as_tensor(gripper, dtype=torch.float32).reshape(-1, self.config.gripper_dim)], 1)
        std = values.std(0)
        self.proprio_mean.copy_(values.mean(0))
        self.proprio_std.copy_(torch.where(std > 1e-6, std, torch.ones_like(std)))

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
        action = self.action_token.expand(b, t, 1, -1)
        joints, gripper = self.normalized_proprio(joints, gripper)
        return torch.cat([action, self.joint_token(joints)[:, :, None], self.gripper_token(gripper)[:, :, None],
                          groups.reshape(b, t, o * kept, -1)], dim=2)

    def temporal_forward(self, step_tokens: torch.Tensor) -> torch.Tensor:
        """(B, T, N, E) step tokens → (B, T, E) action-token outputs, block-causal over T."""
        b, t, n, e = step_tokens.shape
        x = (step_tokens + self.temporal(t)[None, :, None, :]).reshape(b, t * n, e)
        allowed = block_causal_mask(t, n, device=x.device)
        for block in self.blocks:
            x = block(x, allowed)
        return self.norm(x).view(b, t, n, e)[:, :, 0]

    def newest_action_token(self, step_tokens: torch.Tensor) -> torch.Tensor:
        """``temporal_forward(step_tokens)[:, -1]`` for inference, cheaper: the earlier steps as a prefix cache,
        then only the newest step's tokens (and, in the last block, its action token alone) through the blocks."""
        return self.newest_action_token_after(step_tokens[:, -1:], self.prefix_cache(step_tokens[:, :-1]))

    def prefix_cache(self, step_tokens: torch.Tensor) -> List[Tuple[torch.Tensor, torch.Tensor]]:
        """Every block's keys and values for ``step_tokens`` (B, P, N, E), taken as the first P steps of a
        window — what :meth:`newest_action_token_after` needs to append one step. Block-causal attention makes
        this exact: no step sees a later one, so the first P steps' keys and values do not depend on the step
        that follows them. The last block's are its input's (the earlier blocks' outputs)."""
        if step_tokens.shape[1] == 0:
            empty = step_tokens.new_zeros(step_tokens.shape[0], self.config.heads, 0, self.config.head_dim)
            return [(empty, empty) for _ in self.blocks]
        return self.prefix_kernel(*self.timed_prefix(step_tokens))

    def timed_prefix(self, step_tokens: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        """(B, P, N, E) steps → their tokens with the temporal code (B, P·N, E) and the block-causal mask."""
        b, p, n, e = step_tokens.shape
        x = (step_tokens + self.temporal(p)[None, :, None, :]).reshape(b, p * n, e)
        return x, block_causal_mask(p, n, device=x.device)

    def prefix_kernel(self, x: torch.Tensor, allowed: torch.Tensor) -> List[Tuple[torch.Tensor, torch.Tensor]]:
        """:meth:`prefix_cache` once the tokens carry their temporal code: (B, P·N, E) and their block-causal
        mask in, every block's keys and values out (tensors only: what :class:`TracedInference` compiles)."""
        cache = []
        for index, block in enumerate(self.blocks):
            q, k, v = block.keys_values(x)
            cache.append((k, v))
            if index < len(self.blocks) - 1:
                x = block.attend(x, q, k, v, allowed)
        return cache

    def newest_action_token_after(self, step: torch.Tensor, cache: List[Tuple[torch.Tensor, torch.Tensor]]
                                  ) -> torch.Tensor:
        """``newest_action_token`` of a window whose first P steps are in ``cache`` (:meth:`prefix_cache`) and
        whose last is ``step`` (B, 1, N, E): only the newest step's N tokens pass through the blocks."""
        return self.newest_kernel(self.timed_newest_step(step, cache), cache)

    def head_after(self, step: torch.Tensor, cache: List[Tuple[torch.Tensor, torch.Tensor]]) -> Dict[str, torch.Tensor]:
        """The GMM parameters of :meth:`newest_action_token_after` (what ``Policy.act`` samples)."""
        return self.head(self.newest_action_token_after(step, cache))

    def timed_newest_step(self, step: torch.Tensor, cache: List[Tuple[torch.Tensor, torch.Tensor]]) -> torch.Tensor:
        """The newest step's tokens (B, 1, N, E) with the temporal code of its place after the cached steps:
        (B, N, E)."""
        p = cache[0][0].shape[2] // step.shape[2]   # steps in the cache
        return step[:, 0] + self.temporal(p + 1)[p][None, None, :]

    def newest_kernel(self, x: torch.Tensor, cache: List[Tuple[torch.Tensor, torch.Tensor]]) -> torch.Tensor:
        """:meth:`newest_action_token_after` once the newest step carries its temporal code (tensors only)."""
        for index, (block, (k_prefix, v_prefix)) in enumerate(zip(self.blocks, cache)):
            q, k, v = block.keys_values(x)
            k, v = torch.cat([k_prefix, k], dim=2), torch.cat([v_prefix, v], dim=2)
            if index == len(self.blocks) - 1:   # the action token (first of the step) sees every token
                x, q = x[:, :1], q[:, :, :1]
            x = block.attend(x, q, k, v, None)   # the newest step sees all earlier steps and all of its own
        return self.norm(x)[:, 0]

    #: the batch keys a step's observation is made of, in encode_step_tokens' argument order
    observation_keys = ("neighbourhoods", "centres", "joints", "gripper")

    def normalized_proprio(self, joints: torch.Tensor, gripper: torch.Tensor):
        j = self.arm_dim
        return (joints - self.proprio_mean[:j]) / self.proprio_std[:j], (gripper - self.proprio_mean[j:]) / self.proprio_std[j:]

    def forward(self, batch: Dict[str, torch.Tensor], generator: Optional[torch.Generator] = None
                ) -> Dict[str, torch.Tensor]:
        tokens = self.encode_step_tokens(*(batch[k] for k in self.observation_keys), generator=generator)
        return self.head(self.temporal_forward(tokens))

    def loss(self, batch: Dict[str, torch.Tensor], generator: Optional[torch.Generator] = None) -> torch.Tensor:
        """Mean GMM negative log-likelihood of ``batch['actions']`` (B, T, A) over steps where ``batch['valid']``."""
        log_prob = gmm_log_prob(self(batch, generator), batch["actions"])
        valid = batch.get("valid")
        if valid is None:
            return -log_prob.mean()
        return -(log_prob * valid).sum() / valid.sum().clamp(min=1)


class _StepTokensPass(nn.Module):
    def __init__(self, net: GrootPolicyNet) -> None:
        super().__init__()
        self.net = net

    def forward(self, neighbourhoods: torch.Tensor, centres: torch.Tensor, joints: torch.Tensor,
                gripper: torch.Tensor) -> torch.Tensor:
        return self.net.tokens_of_groups(neighbourhoods, centres, joints, gripper)


class _PrefixPass(nn.Module):
    def __init__(self, net: GrootPolicyNet) -> None:
        super().__init__()
        self.net = net

    def forward(self, x: torch.Tensor, allowed: torch.Tensor) -> Tuple[torch.Tensor, ...]:
        return tuple(t for pair in self.net.prefix_kernel(x, allowed) for t in pair)


class _NewestPass(nn.Module):
    def __init__(self, net: GrootPolicyNet) -> None:
        super().__init__()
        self.net = net

    def forward(self, x: torch.Tensor, *cache: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        params = self.net.head(self.net.newest_kernel(x, list(zip(cache[0::2], cache[1::2]))))
        return params["means"], params["stds"], params["logits"]


def _frozen_trace(module: nn.Module, inputs: Tuple[torch.Tensor, ...]) -> torch.jit.ScriptModule:
    # torch 2.13 marks TorchScript deprecated in favour of torch.compile; on this CPU torch.compile of the newest
    # step took 31 s per start (a C++ toolchain at run time) for the same speed (README, Policy network), so
    # the trace stays, without its notices in every policy_node log.
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r".*torch\.jit\.\w+` is deprecated", category=DeprecationWarning)
        return torch.jit.freeze(torch.jit.trace(module.eval(), inputs, check_trace=False))


class TracedInference:
    """An eval-mode ``net``'s per-frame inference — a step's tokens from its selected groups (point networks),
    the temporal transformer's :meth:`~GrootPolicyNet.prefix_cache`, and the newest step through the blocks and
    the GMM head — as frozen TorchScript traces: the same numbers (the tests hold them equal for every prefix
    length), without Python between torch's ops and without the GIL while they run (README, Policy network).
    Group selection (the seeded random masking) and the temporal codes stay in Python; sizes (steps, tokens per
    step) stay inputs. The weights are frozen in: build it again after changing them."""

    def __init__(self, net: GrootPolicyNet) -> None:
        if net.training:
            raise ValueError("TracedInference: expected an eval-mode network (dropout would be traced in)")
        self.net = net
        c, n = net.config, net.tokens_per_step
        like = net.action_token
        zeros = lambda *shape: torch.zeros(*shape, device=like.device, dtype=like.dtype)
        steps = max(1, c.history - 1)
        x = zeros(1, steps * n, c.embed_dim)
        allowed = block_causal_mask(steps, n, device=like.device)
        with torch.no_grad():
            self._tokens, token_inputs = None, None
            if c.observation == "points":
                kept = net.groups_kept()
                token_inputs = (zeros(1, 1, c.num_objects, kept, c.group_size, 3), zeros(1, 1, c.num_objects, kept, 3),
                                zeros(1, 1, net.arm_dim), zeros(1, 1, c.gripper_dim))
                self._tokens = _frozen_trace(_StepTokensPass(net), token_inputs)
            self._prefix = _frozen_trace(_PrefixPass(net), (x, allowed))
            self._newest = _frozen_trace(_NewestPass(net), (x[:, :n], *self._prefix(x, allowed)))
            self._warm_up(token_inputs, zeros(1, 1, n, c.embed_dim))

    def _warm_up(self, token_inputs: Optional[Tuple[torch.Tensor, ...]], step: torch.Tensor) -> None:
        """Each trace twice — the step-token pass on the inputs it was traced with, the other two at every prefix
        length a policy can reach (0 … history − 1 steps): TorchScript's executor optimizes a graph on its second
        run and again for each shape it has not seen, ~40–70 ms each on the 2-core CPU, which the first frames of
        every episode would otherwise pay (README, Policy network)."""
        for _ in range(2):
            if token_inputs is not None:
                self._tokens(*token_inputs)
            for steps in range(self.net.config.history):
                self.head_after(step, self.prefix_cache(step.new_zeros(1, steps, *step.shape[2:])))

    def encode_step_tokens(self, *observation: torch.Tensor, generator: Optional[torch.Generator] = None
                           ) -> torch.Tensor:
        """As :meth:`GrootPolicyNet.encode_step_tokens`."""
        if self._tokens is None:   # the RGB-D baseline's image trunk runs as it is
            return self.net.encode_step_tokens(*observation, generator=generator)
        neighbourhoods, centres, joints, gripper = observation
        return self._tokens(*self.net.select_groups(neighbourhoods, centres, generator), joints, gripper)

    def prefix_cache(self, step_tokens: torch.Tensor) -> List[Tuple[torch.Tensor, torch.Tensor]]:
        """As :meth:`GrootPolicyNet.prefix_cache`."""
        if step_tokens.shape[1] == 0:
            return self.net.prefix_cache(step_tokens)
        flat = self._prefix(*self.net.timed_prefix(step_tokens))
        return list(zip(flat[0::2], flat[1::2]))

    def head_after(self, step: torch.Tensor, cache: List[Tuple[torch.Tensor, torch.Tensor]]) -> Dict[str, torch.Tensor]:
        """As :meth:`GrootPolicyNet.head_after`."""
        flat = [t for pair in cache for t in pair]
        means, stds, logits = self._newest(self.net.timed_newest_step(step, cache), *flat)
        return {"means": means, "stds": stds, "logits": logits}
