"""The vision tower's attention over a pass of equal-size images as one batched attention call.

transformers' Qwen3-VL vision attention packs every image of a pass into one (S, D) sequence and,
for every attention implementation but flash attention, splits it at `cu_seqlens` and attends
image by image: one call per image in every vision layer, after reading the image lengths back
from the device (`lengths.tolist()`, a host sync per layer on a GPU). VLAct resizes every camera
to `image_size`, so all images of a pass have one length L: the sequence is viewed as
(N, heads, L, head_dim) and attended in one call, the same keys, values and scale per image.

`use_batched_vision_attention` wraps the tower's forward: when the grid rows that
`pixels.images_to_patches` attaches on the host (`HOST_GRID`) are all equal, it passes
(N, L) to every block as the keyword `IMAGES_KWARG`, which transformers hands on to the
attention (activation checkpointing keeps it for the recomputation). Other passes (captions'
images of several sizes, a grid without host rows, flash attention) take transformers' path.
"""

from __future__ import annotations

import torch.nn.functional as F
from torch import Tensor, nn
from transformers.models.qwen3_vl import modeling_qwen3_vl as qwen3_vl

from .pixels import HOST_GRID

IMAGES_KWARG = "vlact_equal_images"


class BatchedVisionAttention(qwen3_vl.Qwen3VLVisionAttention):
    """Qwen3-VL's vision attention; with `IMAGES_KWARG` = (N, L), one attention call over N images."""

    def forward(self, hidden_states: Tensor, cu_seqlens: Tensor, rotary_pos_emb: Tensor | None = None,
                position_embeddings: tuple[Tensor, Tensor] | None = None, **kwargs) -> Tensor:
        images = kwargs.pop(IMAGES_KWARG, None)
        if images is None or self.config._attn_implementation != "sdpa":
            return super().forward(hidden_states, cu_seqlens, rotary_pos_emb, position_embeddings, **kwargs)
        count, length = images
        seq_length = hidden_states.shape[0]
        if count * length != seq_length:
            raise ValueError(f"vision attention: expected {count} images of {length} patches, found a sequence "
                             f"of {seq_length}")
        q, k, v = self.qkv(hidden_states).reshape(seq_length, 3, self.num_heads, -1).permute(1, 0, 2, 3).unbind(0)
        cos, sin = position_embeddings
        q, k = qwen3_vl.apply_rotary_pos_emb_vision(q, k, cos, sin)
        q, k, v = (x.view(count, length, self.num_heads, -1).transpose(1, 2) for x in (q, k, v))
        out = F.scaled_dot_product_attention(q, k, v, scale=self.scaling)  # (N, heads, L, head_dim)
        return self.proj(out.transpose(1, 2).reshape(seq_length, -1))


class EqualImagesForward:
    """The vision tower's forward, passing (N, L) to its blocks when the pass's N images share one grid."""

    def __init__(self, forward):
        self.forward = forward

    def __call__(self, hidden_states: Tensor, grid_thw: Tensor, **kwargs):
        rows = getattr(grid_thw, HOST_GRID, None)
        if rows and len(set(rows)) == 1:
            t, h, w = rows[0]
            kwargs[IMAGES_KWARG] = (len(rows), t * h * w)
        return self.forward(hidden_states, grid_thw, **kwargs)


def use_batched_vision_attention(vlm: nn.Module) -> None:
    """Route `vlm`'s vision attention through `BatchedVisionAttention` (same modules and parameters)."""
    visual = vlm.model.visual
    for block in visual.blocks:
        if type(block.attn) is not qwen3_vl.Qwen3VLVisionAttention:
            raise TypeError(f"vision attention: expected Qwen3-VL's, found {type(block.attn).__name__}")
        block.attn.__class__ = BatchedVisionAttention
    visual.forward = EqualImagesForward(visual.forward)
