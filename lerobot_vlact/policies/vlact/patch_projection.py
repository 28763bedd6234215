"""The vision tower's patch embedding as one matrix product.

Qwen3-VL embeds each (channels, temporal, patch, patch) pixel block with an `nn.Conv3d` whose
kernel equals its stride and its input: every output is one dot product of the flattened block
with the flattened kernel. Run as a convolution it is the slowest op of a small backbone's
training step on CPU (measured in docs/benchmarks.md). `use_matmul_patch_projection` keeps the module, its parameters and
their names (checkpoints, PEFT targets and optimiser states are unchanged) and only changes how
its forward is computed.
"""

from __future__ import annotations

import torch.nn.functional as F
from torch import Tensor, nn


class MatmulPatchProjection(nn.Conv3d):
    """An `nn.Conv3d` whose kernel covers its whole input (N, C, T, P, P) -> (N, E, 1, 1, 1),
    computed as (N, C*T*P*P) @ (C*T*P*P, E) + bias."""

    def forward(self, blocks: Tensor) -> Tensor:
        if tuple(blocks.shape[2:]) != tuple(self.kernel_size):
            kernel = ", ".join(map(str, self.kernel_size))
            raise ValueError(f"patch embedding: expected blocks (N, {self.in_channels}, {kernel}), "
                             f"found {tuple(blocks.shape)}")
        flat = F.linear(blocks.flatten(1), self.weight.flatten(1), self.bias)
        return flat.view(*flat.shape, 1, 1, 1)


def use_matmul_patch_projection(vlm: nn.Module) -> None:
    """Compute the patch embedding of `vlm`'s vision tower as a matrix product (same parameters)."""
    proj = vlm.model.visual.patch_embed.proj
    if type(proj) is not nn.Conv3d or proj.kernel_size != proj.stride or proj.padding != (0, 0, 0):
        raise TypeError(f"patch embedding: expected an nn.Conv3d with stride == kernel and no padding, found {proj!r}")
    proj.__class__ = MatmulPatchProjection
