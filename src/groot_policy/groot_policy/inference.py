"""Per-frame inference as frozen TorchScript traces (:class:`TracedInference`), for either policy family."""

from __future__ import annotations

import warnings
from typing import Dict, List, Optional, Tuple

import torch
from torch import nn

from groot_policy.model import GrootPolicyNet
from groot_policy.trunk import PolicyTrunk, block_causal_mask


class _StepTokensPass(nn.Module):
    def __init__(self, net: PolicyTrunk) -> None:
        super().__init__()
        self.net = net

    def forward(self, neighbourhoods: torch.Tensor, centres: torch.Tensor, joints: torch.Tensor,
                gripper: torch.Tensor) -> torch.Tensor:
        return self.net.tokens_of_groups(neighbourhoods, centres, joints, gripper)


class _PrefixPass(nn.Module):
    def __init__(self, net: PolicyTrunk) -> None:
        super().__init__()
        self.net = net

    def forward(self, x: torch.Tensor, allowed: torch.Tensor) -> Tuple[torch.Tensor, ...]:
        return tuple(t for pair in self.net.prefix_kernel(x, allowed) for t in pair)


class _NewestPass(nn.Module):
    def __init__(self, net: PolicyTrunk) -> None:
        super().__init__()
        self.net = net

    def forward(self, x: torch.Tensor, *cache: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        params = self.net.head(self.net.newest_kernel(x, list(zip(cache[0::2], cache[1::2]))))
        return params["means"], params["stds"], params["logits"]


def _frozen_trace(module: nn.Module, inputs: Tuple[torch.Tensor, ...]) -> torch.jit.ScriptModule:
    # torch 2.13 marks TorchScript deprecated in favour of torch.compile, which needs a C++ toolchain at run time
    # and takes tens of seconds per start on a CPU for the same speed (docs/policy-node.md), so the trace stays,
    # without its notices in every policy_node log.
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r".*torch\.jit\.\w+` is deprecated", category=DeprecationWarning)
        return torch.jit.freeze(torch.jit.trace(module.eval(), inputs, check_trace=False))


class TracedInference:
    """An eval-mode ``net``'s per-frame inference — a step's tokens from its selected groups (point networks),
    the temporal transformer's :meth:`~groot_policy.trunk.PolicyTrunk.prefix_cache`, and the newest step through the blocks and
    the GMM head — as frozen TorchScript traces: the same numbers (the tests hold them equal for every prefix
    length), without Python between torch's ops and without the GIL while they run (docs/policy-node.md).
    Group selection (the seeded random masking) and the temporal codes stay in Python; sizes (steps, tokens per
    step) stay inputs. The weights are frozen in: build it again after changing them."""

    def __init__(self, net: PolicyTrunk) -> None:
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
            if isinstance(net, GrootPolicyNet):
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
        every episode would otherwise pay."""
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
        """As :meth:`PolicyTrunk.prefix_cache`."""
        if step_tokens.shape[1] == 0:
            return self.net.prefix_cache(step_tokens)
        flat = self._prefix(*self.net.timed_prefix(step_tokens))
        return list(zip(flat[0::2], flat[1::2]))

    def head_after(self, step: torch.Tensor, cache: List[Tuple[torch.Tensor, torch.Tensor]]) -> Dict[str, torch.Tensor]:
        """As :meth:`PolicyTrunk.head_after`."""
        flat = [t for pair in cache for t in pair]
        means, stds, logits = self._newest(self.net.timed_newest_step(step, cache), *flat)
        return {"means": means, "stds": stds, "logits": logits}
