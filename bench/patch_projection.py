"""Qwen3-VL's patch embedding as LeRobot/transformers run it (nn.Conv3d, kernel == stride) against
VLAct's matrix product with the same parameters (`patch_projection.MatmulPatchProjection`).

Forward + backward (weight and bias gradients) for `--images` 224 x 224 images (196 patches of
3 x 2 x 16 x 16 each), at the vision widths of the tiny and mid test backbones and of
Qwen3-VL-4B (1024); timed in alternation (`common.interleaved`), and the largest difference
between the two outputs.

    OMP_NUM_THREADS=2 .venv/bin/python bench/patch_projection.py
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

from lerobot_vlact.policies.vlact.patch_projection import MatmulPatchProjection

sys.path.insert(0, str(Path(__file__).parent))
from common import interleaved  # noqa: E402

KERNEL = (2, 16, 16)


def forward_backward(module: torch.nn.Module, blocks: torch.Tensor):
    def run():
        module.zero_grad(set_to_none=True)
        module(blocks).sum().backward()
    return run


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


if __name__ == "__main__":
    main()
