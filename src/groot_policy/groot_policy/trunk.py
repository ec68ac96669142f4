"""The part both policy families share: per-step tokens → block-causal temporal transformer → GMM head.

A family (GROOT on point groups, :mod:`groot_policy.model`; the RGB-D baseline, :mod:`groot_policy.baseline`)
subclasses :class:`PolicyTrunk` with its own observation encoder and its own configuration (a subclass of
:class:`TrunkConfig` holding only its fields). Every step's tokens are ``[action, joints (+ end effector), gripper,
the family's observation tokens]``; the transformer reads the action token, and the GMM head gives the action
distribution. Numbers from the authors' code (LIBERO's transformer policy). :mod:`groot_policy.factory` is the one
place that knows both families.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import ClassVar, Dict, List, Optional, Tuple

import torch
from torch import nn
from torch.nn import functional as F


@dataclass(frozen=True)
class TrunkConfig:
    """The fields every family has: proprioception, temporal transformer and GMM head."""
    observation: ClassVar[str] = ""       # the family: "points" (GROOT) or "rgbd" (the baseline)
    name: str = "paper"
    embed_dim: int = 64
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

    def to_dict(self) -> Dict:
        """The fields, with the family under ``observation`` (what a checkpoint stores)."""
        return {"observation": self.observation, **asdict(self)}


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

    def __init__(self, dim: int, config: "TrunkConfig") -> None:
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


class PolicyTrunk(nn.Module):
    """Proprioception tokens, the temporal transformer and the GMM head; a family adds its observation encoder
    (:meth:`build_encoder`, built first so a seed gives a family the same initial weights as before the split)
    and :meth:`encode_step_tokens`."""

    #: the batch keys a step's observation is made of, in encode_step_tokens' argument order
    observation_keys: Tuple[str, ...] = ()

    def __init__(self, config: TrunkConfig) -> None:
        super().__init__()
        self.config = config
        e = config.embed_dim
        self.build_encoder(config)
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

    def build_encoder(self, config: TrunkConfig) -> None:
        raise NotImplementedError

    @property
    def tokens_per_step(self) -> int:
        raise NotImplementedError

    def encode_step_tokens(self, *observation: torch.Tensor, generator: Optional[torch.Generator] = None
                           ) -> torch.Tensor:
        """Tokens of each step, before temporal encoding: (B, T, tokens_per_step, E)."""
        raise NotImplementedError

    def step_tokens(self, joints: torch.Tensor, gripper: torch.Tensor, observation_tokens: torch.Tensor
                    ) -> torch.Tensor:
        """``[action, joints, gripper, observation tokens]`` per step: (B, T, 3 + N, E) from the raw
        proprioception (B, T, arm_dim), (B, T, gripper_dim) and the family's (B, T, N, E) tokens."""
        b, t = observation_tokens.shape[:2]
        joints, gripper = self.normalized_proprio(joints, gripper)
        return torch.cat([self.action_token.expand(b, t, 1, -1), self.joint_token(joints)[:, :, None],
                          self.gripper_token(gripper)[:, :, None], observation_tokens], dim=2)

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

    def normalized_proprio(self, joints: torch.Tensor, gripper: torch.Tensor):
        j = self.arm_dim
        return (joints - self.proprio_mean[:j]) / self.proprio_std[:j], (gripper - self.proprio_mean[j:]) / self.proprio_std[j:]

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
