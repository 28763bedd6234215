"""Fine-tuning cost: full fine-tuning against LoRA r=16, without and with gradient checkpointing.

Each variant runs in its own process (peak memory is its own; CPU: max RSS, CUDA: peak
allocated): a random backbone of the given size (mid on CPU, Qwen3-VL-4B dimensions on a GPU),
a fresh head (default OFT), 2 cameras at 224x224, chunk 50, forward + backward + AdamW; LoRA
through LeRobot's own `wrap_with_peft` with VLAct's default targets. Also prints the 4B count on
the meta device: parameters, LoRA r=16 trainable parameters, and the static memory (weights,
gradients, AdamW moments) that activations come on top of.

    .venv/bin/python bench/finetune_memory.py                      # CPU, mid
    .venv/bin/python bench/finetune_memory.py --size 4b --batch-size 8 --dtype bfloat16   # GPU
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).parent))

VARIANTS = {
    "full fine-tune": {},
    "LoRA r=16": {"lora": 16},
    "LoRA r=16 + gradient checkpointing": {"lora": 16, "gradient_checkpointing": True},
}
CAMS = ("observation.images.image", "observation.images.image2")
GB = 2**30


def features():
    from lerobot.configs.types import FeatureType, PolicyFeature

    return dict(input_features={**{c: PolicyFeature(FeatureType.VISUAL, (3, 224, 224)) for c in CAMS},
                                "observation.state": PolicyFeature(FeatureType.STATE, (8,))},
                output_features={"action": PolicyFeature(FeatureType.ACTION, (7,))})


def head_fields(size: str, head: str) -> dict:
    from heads import PAPER_HEADS, PROXY_HEADS

    return {"heads": [head], **(PAPER_HEADS if size == "4b" else PROXY_HEADS)}


def paper_4b(head: str, rank: int = 16) -> dict:
    """Counts of the 4B configuration on the meta device (nothing allocated)."""
    from lerobot_vlact.policies.vlact.peft_targets import default_peft_targets
    from random_backbone import random_policy

    policy = random_policy("4b", "meta", dtype="bfloat16", embodiment="franka", chunk_size=50, n_action_steps=50,
                           **head_fields("4b", head), **features())
    pattern = re.compile(default_peft_targets(policy.config, policy.backbone.vlm, [head])["target_modules"])
    lora = sum(rank * (m.in_features + m.out_features) for name, m in policy.named_modules()
               if isinstance(m, torch.nn.Linear) and pattern.fullmatch(name))
    backbone = sum(p.numel() for p in {id(p): p for p in policy.backbone.parameters()}.values())
    heads = sum(p.numel() for p in policy.heads.parameters())
    trainable = lora + heads
    return {"backbone_b": round(backbone / 1e9, 3), "head_m": round(heads / 1e6, 1),
            "lora_r16_m": round(lora / 1e6, 1),
            # float32 parameters (VLAct keeps them so; autocast computes in bf16), + grad + 2 AdamW moments
            "static_gb_fp32_weights": round((4 * (backbone + heads) + 12 * trainable) / GB, 2),
            "static_gb_if_frozen_weights_bf16": round((2 * backbone + 4 * heads + 12 * trainable) / GB, 2)}


def measure(variant: str, size: str, head: str, batch_size: int, steps: int, dtype: str) -> dict:
    from common import peak_memory_mb, timed, training_step
    from random_backbone import random_policy

    from lerobot_vlact import make_vlact_pre_post_processors

    options = dict(VARIANTS[variant])
    rank = options.pop("lora", None)
    device = "cuda" if torch.cuda.is_available() else "cpu"
    torch.manual_seed(0)
    policy = random_policy(size, device, dtype=dtype, embodiment="franka", chunk_size=50, n_action_steps=50,
                           **head_fields(size, head), **features(), **options)
    model = policy.wrap_with_peft(peft_cli_overrides={"method_type": "LORA", "r": rank}) if rank else policy
    stats = {k: {"mean": torch.zeros(d), "std": torch.ones(d)} for k, d in (("action", 7), ("observation.state", 8))}
    pre, _ = make_vlact_pre_post_processors(policy.config, stats)
    batch = {c: torch.rand(batch_size, 3, 224, 224) for c in CAMS}
    batch.update(action=torch.randn(batch_size, 50, 7), task=["pick up the black bowl"] * batch_size,
                 action_is_pad=torch.zeros(batch_size, 50, dtype=torch.bool),
                 **{"observation.state": torch.randn(batch_size, 8)})
    inputs = pre(batch)
    params = [p for group in model.get_optim_params() for p in group["params"]]
    optimizer = torch.optim.AdamW(params, lr=1e-5)
    autocast = torch.autocast(device, dtype=getattr(torch, dtype), enabled=dtype != "float32")
    model.train()
    seconds = timed(training_step(model, inputs, optimizer, autocast), steps, device)
    return {"variant": variant, "size": size, "head": head, "device": device, "batch": batch_size,
            "trainable_m": round(sum(p.numel() for p in params) / 1e6, 2), "step_s": round(seconds, 3),
            "peak_mb": round(peak_memory_mb(device), 1)}


def main() -> None:
    from lerobot_vlact.policies.vlact.heads import CONTINUOUS_HEADS

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", default="mid", choices=["tiny", "mid", "4b"])
    parser.add_argument("--head", default="oft", choices=CONTINUOUS_HEADS)
    parser.add_argument("--batch-size", type=int, default=4)
    parser.add_argument("--steps", type=int, default=3)
    parser.add_argument("--dtype", default="float32", choices=["float32", "bfloat16"])
    parser.add_argument("--one", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one:
        print(json.dumps(measure(args.one, args.size, args.head, args.batch_size, args.steps, args.dtype)))
        return
    print(f"4B (meta device), {args.head} head, LoRA r=16:", json.dumps(paper_4b(args.head)))
    for variant in VARIANTS:
        cmd = [sys.executable, __file__, "--one", variant, "--size", args.size, "--head", args.head,
               "--batch-size", str(args.batch_size), "--steps", str(args.steps), "--dtype", args.dtype]
        out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
        print(out.strip().splitlines()[-1])


if __name__ == "__main__":
    main()
