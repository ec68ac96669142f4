"""``Policy``: the network behind ``reset()`` / ``act(observation) -> action``, owning its history.

Each ``act`` groups the newest point clouds, normalizes them with the fixed workspace (the same
:func:`normalize_groups` the dataset uses), encodes only that step's tokens and appends them to a bounded cache
of the last ``history`` steps; the temporal transformer then reads the cached tokens. Encoding every past frame
again would cost ``history`` times more; the cache gives the same actions (a test holds it to the full forward).
``reset()`` clears the history (the authors' ``reset()`` never did).

The temporal transformer's work on the steps that will precede the next frame can be done before that frame
arrives: :meth:`Policy.prepare` (called between frames, after a command went out) runs them through the blocks
and keeps their keys and values, and the next ``act`` passes only the new frame's tokens through (block-causal
attention: no step sees a later one, so this is exact). Without ``prepare``, ``act`` does that work itself.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Deque, List, Optional, Tuple

import numpy as np
import torch

from groot_perception.pointcloud import Workspace, group_points
from groot_policy.inference import TracedInference
from groot_policy.processing import normalize_groups
from groot_policy.trunk import PolicyTrunk, gmm_sample


@dataclass
class Observation:
    object_points: Optional[np.ndarray]   # (O, N, 3) base frame, metres (the /groot/object_points layout)
    joints: np.ndarray          # (7,) arm joint positions, rad
    gripper: np.ndarray         # (1,) gripper opening (gripper_opening of the two finger positions), m
    ee_position: Optional[np.ndarray] = None   # (3,) base frame, m (configurations with ee_dim = 3)
    rgb: Optional[np.ndarray] = None      # RGB-D baseline only: (S, S, 3) uint8 (processing.baseline_image)
    depth: Optional[np.ndarray] = None    # ... and (S, S) metres


class Policy:
    def __init__(self, net: PolicyTrunk, workspace: Workspace, *, sample: bool = True, seed: int = 0,
                 device: str = "cpu", history: Optional[int] = None, torchscript: bool = False) -> None:
        """``history``: steps of context kept (default and maximum: the network's training history).
        ``torchscript``: the per-frame network passes as frozen traces (:class:`TracedInference`; the same
        actions, less time per act), built here for the network as it is now."""
        self.net = net.to(device).eval()
        self.traced = TracedInference(self.net) if torchscript else None
        self.workspace = workspace
        self.sample = sample
        self.device = device
        self.generator = torch.Generator(device=device).manual_seed(seed)
        history = net.config.history if history is None else int(history)
        if not 1 <= history <= net.config.history:
            raise ValueError(f"policy history {history}: expected 1..{net.config.history} (the training history)")
        self.history: Deque[torch.Tensor] = deque(maxlen=history)
        # keys and values of the steps the next act's window begins with (net.prefix_cache), None until prepared
        self.prefix: Optional[List[Tuple[torch.Tensor, torch.Tensor]]] = None

    def reset(self) -> None:
        self.history.clear()
        self.prefix = None

    @torch.no_grad()
    def prepare(self) -> None:
        """Ahead of the next ``act``: the transformer's pass over the steps that will precede its frame (the
        newest ``history − 1``), so that ``act`` then runs only the new frame's tokens through it."""
        if self.prefix is None:
            self.prefix = (self.traced or self.net).prefix_cache(self._steps_before_next())

    def _steps_before_next(self) -> torch.Tensor:
        """(1, P, N, E): the cached steps that the next frame's window starts with."""
        keep = self.history.maxlen - 1
        steps = list(self.history)[-keep:] if keep else []
        if not steps:
            return torch.zeros(1, 0, self.net.tokens_per_step, self.net.config.embed_dim, device=self.device)
        return torch.stack(steps, dim=1)

    def arm_state(self, observation: Observation) -> np.ndarray:
        """The 'joints' input: joint angles, then the end-effector position when the configuration uses it."""
        c = self.net.config
        joints = np.asarray(observation.joints, np.float32).reshape(-1)
        if joints.shape != (c.joint_dim,):
            raise ValueError(f"proprioception: expected {c.joint_dim} joints, got {joints.shape}")
        if not c.ee_dim:
            return joints
        if observation.ee_position is None or np.asarray(observation.ee_position).size != c.ee_dim:
            raise ValueError(f"proprioception: this policy needs the end-effector position ({c.ee_dim} values)")
        return np.concatenate([joints, np.asarray(observation.ee_position, np.float32).reshape(-1)])

    def observation_tensors(self, observation: Observation):
        c = self.net.config
        as_tensor = lambda a: torch.from_numpy(np.ascontiguousarray(a))[None, None].to(self.device)
        if c.observation == "rgbd":
            if observation.rgb is None or observation.depth is None:
                raise ValueError("observation: the RGB-D baseline needs rgb and depth")
            joints = self.arm_state(observation)
            gripper = np.asarray(observation.gripper, np.float32).reshape(-1)
            return (as_tensor(np.asarray(observation.rgb, np.uint8)), as_tensor(np.asarray(observation.depth, np.float32)),
                    as_tensor(joints), as_tensor(gripper))
        points = np.asarray(observation.object_points, np.float32)
        if points.ndim != 3 or points.shape[0] != c.num_objects or points.shape[2] != 3:
            raise ValueError(f"object points {points.shape}: expected ({c.num_objects}, N, 3) for the policy's "
                             f"{c.num_objects} objects")
        joints = self.arm_state(observation)
        gripper = np.asarray(observation.gripper, np.float32).reshape(-1)
        if gripper.shape != (c.gripper_dim,):
            raise ValueError(f"proprioception: expected {c.joint_dim} joints and {c.gripper_dim} gripper values, "
                             f"got {joints.shape} and {gripper.shape}")
        if not (np.all(np.isfinite(points)) and np.all(np.isfinite(joints)) and np.all(np.isfinite(gripper))):
            raise ValueError("observation: non-finite values")
        centres, neighbourhoods = group_points(points, c.num_groups, c.group_size)
        centres, neighbourhoods = normalize_groups(centres, neighbourhoods, self.workspace)
        return as_tensor(neighbourhoods), as_tensor(centres), as_tensor(joints), as_tensor(gripper)

    @torch.no_grad()
    def act(self, observation: Observation, mode: Optional[bool] = None) -> np.ndarray:
        """The 7-D normalized OSC action for the newest observation (sampled, or the GMM mode)."""
        tokens = (self.traced or self.net).encode_step_tokens(*self.observation_tensors(observation),
                                                              generator=self.generator)
        self.prepare()   # done already when the caller prepared between frames
        prefix, self.prefix = self.prefix, None
        self.history.append(tokens[:, 0])
        params = (self.traced or self.net).head_after(tokens, prefix)
        use_mode = (not self.sample) if mode is None else mode
        action = gmm_sample(params, generator=self.generator, mode=use_mode)[0]
        return action.cpu().numpy().astype(np.float64)
