"""Data-parallel training under ``torchrun`` (docs/training.md): one process per rank, the same global batches
as one process.

Every rank draws the same epoch windows (same seed) and cuts each global batch of ``batch_size`` windows into
its share (``windows[rank::world]``), so an epoch still covers every target once across the ranks. The loss
each rank backpropagates is its share's summed negative log-likelihood over the global batch's valid targets,
times the world size: DistributedDataParallel averages gradients over ranks, which gives exactly the gradient of
the global batch's mean. Batch normalization takes its statistics over the global batch too
(:class:`GlobalBatchNorm1d`: PyTorch's SyncBatchNorm runs on GPUs only), so with a model without random masking
or dropout the ranks compute, up to float rounding, what one process computes.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import List, Sequence

import torch
import torch.distributed as dist
from torch import nn


@dataclass(frozen=True)
class World:
    rank: int = 0
    size: int = 1
    local_rank: int = 0

    @property
    def distributed(self) -> bool:
        return self.size > 1

    @property
    def leader(self) -> bool:
        """Rank 0: the one that writes checkpoints, logs and plots."""
        return self.rank == 0

    def share(self, windows: Sequence) -> List:
        """This rank's part of a global batch."""
        return list(windows[self.rank::self.size])


def world_from_environment() -> World:
    """The world ``torchrun`` describes (RANK, WORLD_SIZE, LOCAL_RANK); one process without it."""
    size = int(os.environ.get("WORLD_SIZE", "1"))
    if size < 1:
        raise ValueError(f"WORLD_SIZE={size}: expected ≥ 1 processes")
    return World(int(os.environ.get("RANK", "0")), size, int(os.environ.get("LOCAL_RANK", "0")))


def start(world: World) -> str:
    """Join the process group (nccl on GPUs, gloo on CPUs); the device this rank trains on."""
    cuda = torch.cuda.is_available()
    device = f"cuda:{world.local_rank}" if cuda else "cpu"
    if world.distributed:
        if cuda:
            torch.cuda.set_device(world.local_rank)
        dist.init_process_group("nccl" if cuda else "gloo")
    return device


def stop(world: World) -> None:
    if world.distributed and dist.is_initialized():
        dist.destroy_process_group()


def global_sum(world: World, values: Sequence[float]) -> List[float]:
    """``values`` summed over the ranks (float64)."""
    tensor = torch.tensor(list(values), dtype=torch.float64)
    if world.distributed:
        dist.all_reduce(tensor)
    return tensor.tolist()


def all_ranks(world: World, value):
    """``value`` of every rank, in rank order (a picklable object)."""
    if not world.distributed:
        return [value]
    values = [None] * world.size
    dist.all_gather_object(values, value)
    return values


class GlobalBatchNorm1d(nn.BatchNorm1d):
    """BatchNorm1d whose training statistics are those of the global batch, summed over the ranks with
    differentiable all-reduces (so the gradient through the statistics is the global batch's); the running
    statistics are updated from the same numbers as in one process. On one process it is BatchNorm1d."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not (self.training and dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1):
            return super().forward(x)
        from torch.distributed.nn.functional import all_reduce
        count = all_reduce(torch.tensor([float(x.shape[0])], dtype=x.dtype, device=x.device))
        mean = all_reduce(x.sum(0)) / count
        var = all_reduce(((x - mean) ** 2).sum(0)) / count   # biased, as normalization uses
        if self.track_running_stats:
            with torch.no_grad():
                self.num_batches_tracked.add_(1)
                momentum = self.momentum if self.momentum is not None else 1.0 / float(self.num_batches_tracked)
                unbiased = var * count / (count - 1).clamp(min=1)
                self.running_mean.mul_(1 - momentum).add_(momentum * mean)
                self.running_var.mul_(1 - momentum).add_(momentum * unbiased)
        y = (x - mean) / torch.sqrt(var + self.eps)
        return y * self.weight + self.bias if self.affine else y


def with_global_batch_norm(net: nn.Module) -> nn.Module:
    """``net`` with every BatchNorm1d a :class:`GlobalBatchNorm1d` of the same parameters and statistics (in
    place; the state-dict keys are unchanged, so checkpoints load either way)."""
    for name, child in list(net.named_children()):
        if type(child) is nn.BatchNorm1d:
            replacement = GlobalBatchNorm1d(child.num_features, child.eps, child.momentum, child.affine,
                                            child.track_running_stats)
            replacement.load_state_dict(child.state_dict())
            setattr(net, name, replacement.to(next(child.parameters(), torch.empty(0)).device))
        else:
            with_global_batch_norm(child)
    return net
