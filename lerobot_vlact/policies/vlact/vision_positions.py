"""The vision tower's interpolated position embeddings with their gather tables kept per grid.

Qwen3-VL adds to every patch a bilinear blend of 4 entries of a learned (G x G) position table,
G = `num_grid_per_side`, resampled to the image's (h, w) patch grid and laid out in the tower's
merge-window order, repeated over the t frames. transformers builds the 4 index and weight lists
in Python on every forward pass (`fast_pos_embed_interpolate`: a host-side loop over every patch
of every image, then a host-to-device copy), at each training step and each action chunk, for
grids that never change within a run. `use_cached_position_tables` builds them once per distinct
image grid (at most `MAX_GRIDS` kept) and only gathers and blends per pass, once per distinct
grid of the batch: the same values, gradients to the table as before. A grid made by `pixels.images_to_patches` is identified by the host copy
of its rows, so finding its tables reads nothing back from the device.
"""

from __future__ import annotations

from collections import OrderedDict

import torch
from torch import Tensor, nn

from .pixels import HOST_GRID

MAX_GRIDS = 16


def corner_tables(side: int, h: int, w: int) -> tuple[Tensor, Tensor]:
    """(4, h * w) indices into the flattened (side x side) table and their bilinear weights, patch
    (r, c) at column r * w + c, corners in the order (floor, floor), (floor, ceil), (ceil, floor),
    (ceil, ceil) of (row, column)."""
    rows, cols = torch.linspace(0, side - 1, h), torch.linspace(0, side - 1, w)
    r0, c0 = rows.int(), cols.int()
    r1, c1 = (r0 + 1).clamp(max=side - 1), (c0 + 1).clamp(max=side - 1)
    dr, dc = (rows - r0)[:, None], (cols - c0)[None]
    index = torch.stack([r0[:, None] * side + c0[None], r0[:, None] * side + c1[None],
                         r1[:, None] * side + c0[None], r1[:, None] * side + c1[None]])
    weight = torch.stack([(1 - dr) * (1 - dc), (1 - dr) * dc, dr * (1 - dc), dr * dc])
    return index.flatten(1), weight.flatten(1)


def merge_order(t: int, h: int, w: int, merge: int) -> Tensor:
    """(t * h * w,) row-major patch index of each position in the tower's order: frame, merge-window
    row, merge-window column, row within the window, column within the window."""
    grid = torch.arange(h * w).view(h // merge, merge, w // merge, merge).permute(0, 2, 1, 3).flatten()
    return grid.repeat(t)


class CachedPositionTables:
    """Stands in for `visual.fast_pos_embed_interpolate(grid_thw)` -> (sum t*h*w, D). Tables are kept
    per image grid (t, h, w); images with the same grid share one blend per pass."""

    def __init__(self, visual: nn.Module):
        self.visual = visual
        self.tables: OrderedDict[tuple, tuple[Tensor, Tensor, Tensor]] = OrderedDict()

    def _table(self, grid: tuple[int, int, int], device: torch.device, dtype: torch.dtype):
        key = (grid, device, dtype)
        if key not in self.tables:
            t, h, w = grid
            index, weight = corner_tables(self.visual.num_grid_per_side, h, w)
            order = merge_order(t, h, w, self.visual.config.spatial_merge_size)
            self.tables[key] = (index.to(device), weight.to(device, dtype), order.to(device))
            if len(self.tables) > MAX_GRIDS:
                self.tables.popitem(last=False)
        self.tables.move_to_end(key)
        return self.tables[key]

    def __call__(self, grid_thw: Tensor) -> Tensor:
        table = self.visual.pos_embed.weight
        rows = getattr(grid_thw, HOST_GRID, None) or tuple(map(tuple, grid_thw.tolist()))  # VLAct's: no device read
        blends = {}
        for grid in dict.fromkeys(rows):
            index, weight, order = self._table(grid, table.device, table.dtype)
            blends[grid] = (self.visual.pos_embed(index) * weight[..., None]).sum(0)[order]
        return torch.cat([blends[grid] for grid in rows])


def use_cached_position_tables(vlm: nn.Module) -> None:
    """Route `vlm`'s vision tower's position embeddings through `CachedPositionTables`."""
    visual = vlm.model.visual
    if not hasattr(visual, "fast_pos_embed_interpolate") or not hasattr(visual, "num_grid_per_side"):
        raise TypeError(f"vision tower: expected Qwen3-VL's interpolated position embeddings, found {type(visual).__name__}")
    visual.fast_pos_embed_interpolate = CachedPositionTables(visual)
