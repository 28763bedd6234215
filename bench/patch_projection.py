"""Qwen3-VL's patch embedding as LeRobot/transformers run it (nn.Conv3d, kernel == stride) against
VLAct's matrix product with the same parameters (`patch_projection.MatmulPatchProjection`).

Forward + backward (weight and bias gradients) for `--images` 224 x 224 images (196 patches of
3 x 2 x 16 x 16 each), at the vision widths of the tiny and mid test backbones and of
Qwen3-VL-4B (1024); timed in alternation (`common.interleaved`), and the largest difference
between the two outputs. Then the patch layout that feeds it (`pixels.images_to_patches`, the
images normalised first, then laid out) against normalising inside the strided layout copy (what
it did before), for the same images, and the largest difference.

    OMP_NUM_THREADS=2 .venv/bin/python bench/patch_projection.py
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

from lerobot_vlact.policies.vlact.patch_projection import MatmulPatchProjection
from lerobot_vlact.policies.vlact.pixels import images_to_patches

sys.path.insert(0, str(Path(__file__).parent))
from common import interleaved  # noqa: E402

KERNEL = (2, 16, 16)


def forward_backward(module: torch.nn.Module, blocks: torch.Tensor):
    def run():
        module.zero_grad(set_to_none=True)
        module(blocks).sum().backward()
    return run


def normalised_in_layout_copy(images: torch.Tensor, mean: torch.Tensor, std: torch.Tensor) -> torch.Tensor:
    """The earlier layout: the normalisation computed while writing the strided patch layout."""
    n, c, height, width = images.shape
    t, p, m = KERNEL[0], KERNEL[1], 2
    frames = images.unsqueeze(1).expand(n, t, c, height, width)
    patches = frames.reshape(n, t, c, height // p // m, m, p, width // p // m, m, p).permute(0, 3, 6, 4, 7, 2, 1, 5, 8)
    channel = (1, 1, 1, 1, 1, c, 1, 1, 1)
    scale = (1 / std).view(channel)
    out = torch.addcmul((-mean * scale.flatten()).view(channel), patches, scale)
    return out.reshape(n * (height // p) * (width // p), -1)


def layout(images: torch.Tensor, device: str, repeats: int) -> None:
    mean, std = torch.full((3,), 0.5, device=device), torch.full((3,), 0.5, device=device)
    ours = images_to_patches(images, mean, std, KERNEL[1], KERNEL[0], 2)[0]
    diff = (ours - normalised_in_layout_copy(images, mean, std)).abs().max().item()
    times = interleaved({"in copy": lambda: normalised_in_layout_copy(images, mean, std),
                         "first": lambda: images_to_patches(images, mean, std, KERNEL[1], KERNEL[0], 2)},
                        repeats, device)
    print(f"patch layout of {images.shape[0]} images: normalised in the layout copy {times['in copy'] * 1e3:.2f} ms, "
          f"normalised first {times['first'] * 1e3:.2f} ms  x{times['first'] / times['in copy']:.3f}  "
          f"max |diff| {diff:.1e}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--images", type=int, default=8, help="batch 4 x 2 cameras")
    parser.add_argument("--widths", type=int, nargs="+", default=[64, 256, 1024])
    parser.add_argument("--repeats", type=int, default=10)
    args = parser.parse_args()
    device = "cuda" if torch.cuda.is_available() else "cpu"
    print(f"device={device} threads={torch.get_num_threads()} images={args.images} repeats={args.repeats}")
    torch.manual_seed(0)
    blocks = torch.randn(args.images * 196, 3, *KERNEL, device=device)
    for width in args.widths:
        conv = torch.nn.Conv3d(3, width, kernel_size=KERNEL, stride=KERNEL).to(device)
        matmul = torch.nn.Conv3d(3, width, kernel_size=KERNEL, stride=KERNEL).to(device)
        matmul.load_state_dict(conv.state_dict())
        matmul.__class__ = MatmulPatchProjection
        with torch.no_grad():
            diff = (conv(blocks) - matmul(blocks)).abs().max().item()
        times = interleaved({"conv3d": forward_backward(conv, blocks), "matmul": forward_backward(matmul, blocks)},
                            args.repeats, device)
        print(f"width {width:5d}: conv3d {times['conv3d'] * 1e3:8.2f} ms  matmul {times['matmul'] * 1e3:8.2f} ms  "
              f"x{times['matmul'] / times['conv3d']:.3f}  max |diff| {diff:.1e}")
    layout(torch.rand(args.images, 3, 224, 224, device=device), device, args.repeats)


if __name__ == "__main__":
    main()
