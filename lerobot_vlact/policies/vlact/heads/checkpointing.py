"""Activation checkpointing of the flow heads' blocks (`--policy.gradient_checkpointing`).

With it on, each PI layer's or GR00T block's activations are recomputed in the backward pass
instead of being kept (training only; without grad it is a plain loop). Results and gradients are
the same as without it: the blocks draw no random numbers.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn
from torch.utils.checkpoint import checkpoint


def run_blocks(blocks: nn.ModuleList, x: Tensor, cond: Tensor, kvs: list, mask: Tensor, recompute: bool,
               *shared: Tensor) -> Tensor:
    """x -> block(x, cond, kv_i, mask, *shared) for each block i in order (kv_i: its precomputed
    keys/values; `shared`: tensors every block reads, such as the PI expert's rotary cos/sin)."""
    recompute = recompute and torch.is_grad_enabled()
    for block, kv in zip(blocks, kvs):
        args = (x, cond, kv, mask, *shared)
        x = checkpoint(block, *args, use_reentrant=False) if recompute else block(*args)
    return x


def enable_head_checkpointing(heads: nn.ModuleDict, enabled: bool) -> None:
    """Switch block checkpointing on every head that has blocks (PI, GR00T)."""
    for head in heads.values():
        if hasattr(head, "gradient_checkpointing"):
            head.gradient_checkpointing = enabled
