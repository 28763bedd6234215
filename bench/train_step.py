"""Training-step time and peak memory of VLActPolicy (OFT head), per backbone size.

Each size runs in its own process so peak memory is its own. CPU: peak RSS; CUDA: peak
allocated. The 4B size (Qwen3-VL-4B dimensions, random weights) runs only on a GPU.

    .venv/bin/python bench/train_step.py                 # tiny and mid on this machine
    .venv/bin/python bench/train_step.py --sizes 4b      # on a GPU machine
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import torch


sys.path.insert(0, str(Path(__file__).parent))
from common import peak_memory_mb, timed, training_step  # noqa: E402


def measure(size: str, steps: int, batch_size: int, chunk: int, dtype: str) -> dict:
    from lerobot.configs.types import FeatureType, PolicyFeature

    from lerobot_vlact import VLActConfig, VLActPolicy, make_vlact_pre_post_processors
    from lerobot_vlact.testing.tiny_backbone import make_tiny_backbone

    device = "cuda" if torch.cuda.is_available() else "cpu"
    cams = ("observation.images.image", "observation.images.image2")
    with tempfile.TemporaryDirectory() as tmp:
        vlm = make_tiny_backbone(tmp, size=size)
        hidden = {"tiny": 64, "mid": 1024, "4b": 5120}[size]
        config = VLActConfig(
            vlm_name_or_path=str(vlm), dtype=dtype, device=device, chunk_size=chunk, n_action_steps=chunk,
            oft_hidden_dim=hidden, embodiment="franka",
            input_features={c: PolicyFeature(FeatureType.VISUAL, (3, 224, 224)) for c in cams},
            output_features={"action": PolicyFeature(FeatureType.ACTION, (7,))},
        )
        policy = VLActPolicy(config).to(device)
    stats = {"action": {"mean": torch.zeros(7), "std": torch.ones(7)}}
    pre, _ = make_vlact_pre_post_processors(config, stats)
    batch = {c: torch.rand(batch_size, 3, 224, 224) for c in cams}
    batch.update(action=torch.randn(batch_size, chunk, 7), task=["pick up the black bowl"] * batch_size)
    batch["action_is_pad"] = torch.zeros(batch_size, chunk, dtype=torch.bool)
    batch = pre(batch)
    optimizer = torch.optim.AdamW(policy.get_optim_params(), lr=1e-5)
    autocast = torch.autocast(device, dtype=getattr(torch, dtype), enabled=dtype != "float32")

    seconds = timed(training_step(policy, batch, optimizer, autocast), steps, device)
    peak_mb = peak_memory_mb(device)
    params = sum(p.numel() for p in policy.parameters())
    return dict(size=size, device=device, dtype=dtype, batch_size=batch_size, chunk=chunk,
                params_m=round(params / 1e6, 2), step_s=round(seconds, 4), peak_mb=round(peak_mb, 1))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", nargs="+", default=["tiny", "mid"], choices=["tiny", "mid", "4b"])
    parser.add_argument("--steps", type=int, default=5)
    parser.add_argument("--batch-size", type=int, default=4)
    parser.add_argument("--chunk", type=int, default=50)
    parser.add_argument("--dtype", default="float32", choices=["float32", "bfloat16"])
    parser.add_argument("--one", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one:
        print(json.dumps(measure(args.one, args.steps, args.batch_size, args.chunk, args.dtype)))
        return
    print(f"torch threads={torch.get_num_threads()} cuda={torch.cuda.is_available()}")
    for size in args.sizes:
        if size == "4b" and not torch.cuda.is_available():
            print(json.dumps({"size": size, "skipped": "needs a GPU"}))
            continue
        cmd = [sys.executable, __file__, "--one", size, "--steps", str(args.steps),
               "--batch-size", str(args.batch_size), "--chunk", str(args.chunk), "--dtype", args.dtype]
        out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
        print(out.strip().splitlines()[-1])


if __name__ == "__main__":
    main()
