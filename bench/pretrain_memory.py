"""Pre-training cost with shallow-layer protection on/off and the caption stream on/off.

Each configuration runs in its own process (peak memory is its own): the mid backbone with the
three heads at the proxy sizes of bench/heads.py, 2 cameras at 224x224, batch 4, chunk 50;
captions: batch 4 of 224x224 images with ~20-token captions. Also prints the frozen and
trainable parameter counts of the 4B configuration, counted on the meta device.

    .venv/bin/python bench/pretrain_memory.py
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch

FROZEN = {"freeze_vision_encoder": True, "freeze_llm_layers": 0.5}
VARIANTS = {
    "full fine-tune": {},
    "frozen (vision + embeddings + 50% LLM)": {**FROZEN, "freeze_embeddings": True},
    "full + captions": {"caption": True},
    "frozen + captions": {**FROZEN, "freeze_embeddings": True, "caption": True},
    "frozen + captions, embeddings trained (recipe authors)": {**FROZEN, "freeze_embeddings": False, "caption": True},
}


sys.path.insert(0, str(Path(__file__).parent))


def four_b_counts() -> dict:
    from transformers import Qwen3VLForConditionalGeneration

    from lerobot_vlact.policies.vlact.freezing import freeze_backbone
    from lerobot_vlact.testing.tiny_backbone import make_config, make_tokenizer

    with torch.device("meta"):
        vlm = Qwen3VLForConditionalGeneration._from_config(make_config(make_tokenizer(), "4b"))
    freeze_backbone(vlm, True, 0.5)
    unique = {id(p): p for p in vlm.parameters()}.values()
    frozen = sum(p.numel() for p in unique if not p.requires_grad)
    trainable = sum(p.numel() for p in unique if p.requires_grad)
    return {"frozen_b": round(frozen / 1e9, 3), "trainable_backbone_b": round(trainable / 1e9, 3),
            "llm_layers_frozen": f"{len(vlm.model.language_model.layers) // 2} of {len(vlm.model.language_model.layers)}"}


def write_captions(folder: Path) -> str:
    from PIL import Image

    rows = []
    for i in range(16):
        Image.fromarray(np.random.default_rng(i).integers(0, 255, (224, 224, 3), dtype=np.uint8)).save(folder / f"{i}.png")
        rows.append({"image": f"{i}.png", "conversations": [
            {"from": "human", "value": "<image>\nDescribe the image."},
            {"from": "gpt", "value": "a robot arm picks up the black bowl next to the plate on the wooden table"}]})
    (folder / "captions.json").write_text(json.dumps(rows))
    return str(folder / "captions.json")


def measure(variant: str, steps: int) -> dict:
    from common import peak_memory_mb, timed, training_step
    from heads import PROXY_HEADS, policy_config

    from lerobot_vlact import VLActPolicy, make_vlact_pre_post_processors
    from lerobot_vlact.policies.vlact.heads import CONTINUOUS_HEADS
    from lerobot_vlact.testing.tiny_backbone import make_tiny_backbone

    options = dict(VARIANTS[variant])
    device = "cuda" if torch.cuda.is_available() else "cpu"
    with tempfile.TemporaryDirectory() as tmp:
        if options.pop("caption", False):
            options.update(caption_data=write_captions(Path(tmp)), caption_batch_size=4, caption_num_workers=1)
        vlm = str(make_tiny_backbone(Path(tmp) / "vlm", size="mid"))
        config = policy_config(vlm, list(CONTINUOUS_HEADS), PROXY_HEADS, device, "float32", **options)
        torch.manual_seed(0)
        policy = VLActPolicy(config).to(device)
        cams = config.camera_keys
        batch = {c: torch.rand(4, 3, 224, 224) for c in cams}
        batch.update(action=torch.randn(4, 50, 7), task=["pick up the black bowl"] * 4,
                     action_is_pad=torch.zeros(4, 50, dtype=torch.bool))
        batch["observation.state"] = torch.randn(4, 8)
        stats = {k: {"mean": torch.zeros(d), "std": torch.ones(d)} for k, d in (("action", 7), ("observation.state", 8))}
        pre, _ = make_vlact_pre_post_processors(config, stats)
        inputs = pre(batch)
        optimizer = torch.optim.AdamW(policy.get_optim_params(), lr=1e-5)
        policy.train()

        seconds = timed(training_step(policy, inputs, optimizer), steps, device)
    peak = peak_memory_mb(device)
    trainable = sum(p.numel() for g in policy.get_optim_params() for p in g["params"])
    return {"variant": variant, "device": device, "step_s": round(seconds, 3), "peak_mb": round(peak, 1),
            "trainable_m": round(trainable / 1e6, 2)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=5)
    parser.add_argument("--one", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one:
        print(json.dumps(measure(args.one, args.steps)))
        return
    print("4B (meta device), vision + 50% LLM frozen:", json.dumps(four_b_counts()))
    for variant in VARIANTS:
        out = subprocess.run([sys.executable, __file__, "--one", variant, "--steps", str(args.steps)],
                             check=True, capture_output=True, text=True).stdout
        print(out.strip().splitlines()[-1])


if __name__ == "__main__":
    main()
