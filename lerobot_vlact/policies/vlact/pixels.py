"""Qwen3-VL's patch layout computed with torch ops on the images' device, and the image sizes it takes.

Equivalent to the Qwen2-VL image processor's output for an image already at the target size
(one frame repeated over the temporal patch), without its per-image CPU/numpy work.
"""

from __future__ import annotations

import torch
from torch import Tensor

HOST_GRID = "vlact_host_grid"  # a grid_thw tensor's rows as a tuple of (t, h, w), set where it is made


def check_image_size(image_size: tuple[int, int], vision_config) -> None:
    """Each side of `--policy.image_size` must be a whole number of the backbone's merge windows:
    patch x spatial merge pixels, read from its vision config (Qwen3-VL: 16 x 2 = 32)."""
    patch, merge = vision_config.patch_size, vision_config.spatial_merge_size
    if any(side % (patch * merge) for side in image_size):
        raise ValueError(
            f"--policy.image_size: expected (height, width), each a multiple of {patch * merge} "
            f"(the backbone's patch {patch} x merge {merge}), found {tuple(image_size)}"
        )


def tokens_per_image(image_size: tuple[int, int], patch_size: int, merge_size: int) -> int:
    """LLM tokens one image becomes after the vision tower's spatial merge."""
    height, width = image_size
    return (height // patch_size) * (width // patch_size) // (merge_size * merge_size)


def images_to_patches(
    images: Tensor, mean: Tensor, std: Tensor, patch_size: int, temporal_patch_size: int, merge_size: int
) -> tuple[Tensor, Tensor]:
    """(N, C, H, W) images in [0, 1] -> pixel_values (N * h * w, C * T * P * P) normalised with the
    per-channel `mean` and `std` (C,), and grid_thw (N, 3).

    Patches are ordered row-major over merge windows, then within each window, as the vision
    tower expects; h = H / P and w = W / P. The images are normalised where they lie (a contiguous
    pass), then written once into the patch layout, each frame repeated over the temporal patch
    (half the time of normalising inside the strided layout copy: bench/patch_projection.py).
    grid_thw carries its rows as a host tuple too (attribute `HOST_GRID`), which the vision
    tower's position tables read instead of the device tensor (see vision_positions.py).
    """
    n, c, height, width = images.shape
    gh, gw = height // patch_size, width // patch_size
    m, p, t = merge_size, patch_size, temporal_patch_size
    scale = (1 / std).to(images.dtype).view(1, c, 1, 1)
    normalised = torch.addcmul((-mean.view(1, c, 1, 1) * scale).to(images.dtype), images, scale)
    patches = normalised.view(n, c, gh // m, m, p, gw // m, m, p).permute(0, 2, 5, 3, 6, 1, 4, 7)
    out = patches.unsqueeze(6).expand(n, gh // m, gw // m, m, m, c, t, p, p).contiguous()
    grid_thw = torch.tensor([[1, gh, gw]], device=images.device).expand(n, 3)
    setattr(grid_thw, HOST_GRID, ((1, gh, gw),) * n)
    return out.view(n * gh * gw, c * t * p * p), grid_thw
