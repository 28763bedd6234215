"""`vlact-import-starvla CHECKPOINT OUT_DIR`: the authors' released checkpoint -> a VLAct checkpoint.

Their format (facts from the public release): a torch state dict whose backbone keys sit under
`qwen_vl_interface.model.` (a `Qwen3VLForConditionalGeneration`), a vocabulary extended by
2,048 action tokens, and `config.yaml` + `dataset_statistics.json` beside it.

The result is a VLAct checkpoint folder for `lerobot-train --policy.path=OUT_DIR`: its backbone
holds the source tensors exactly (the vocabulary keeps its extended size), it has no heads and
`reset_heads` is set, so the first fine-tuning run attaches fresh heads (the paper's protocol);
input/output features are empty, so LeRobot takes them from the fine-tuning dataset.
Every source key that is not mapped is listed in `import_report.json` and on stdout.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
from pathlib import Path

import torch
from safetensors.torch import save_file
from transformers import AutoConfig, AutoImageProcessor

from lerobot_vlact.policies.vlact.configuration_vlact import VLActConfig
from lerobot_vlact.policies.vlact.processor_vlact import make_vlact_pre_post_processors

SOURCE_PREFIX = "qwen_vl_interface.model."
TARGET_PREFIX = "backbone.vlm."
BASE_VLM_KEYS = (("framework", "qwenvl", "base_vlm"), ("framework", "qwenvl", "base_model"), ("base_vlm",))


def _base_vlm_from_config(folder: Path) -> str | None:
    path = folder / "config.yaml"
    if not path.is_file():
        return None
    import yaml

    data = yaml.safe_load(path.read_text()) or {}
    for keys in BASE_VLM_KEYS:
        node = data
        for key in keys:
            node = node.get(key) if isinstance(node, dict) else None
        if isinstance(node, str):
            return node
    return None


def import_starvla(checkpoint: Path, out_dir: Path, vlm: str | None = None) -> dict:
    """Write the VLAct checkpoint; returns the report {"mapped", "unmapped", "vocab_size", "vlm"}."""
    checkpoint = Path(checkpoint)
    if not checkpoint.is_file():
        raise FileNotFoundError(f"{checkpoint}: no such checkpoint file")
    state = torch.load(checkpoint, map_location="cpu", weights_only=True)
    state = state.get("state_dict", state) if isinstance(state, dict) else state
    backbone = {k[len(SOURCE_PREFIX):]: v for k, v in state.items() if k.startswith(SOURCE_PREFIX)}
    if not backbone:
        raise ValueError(f"{checkpoint}: expected backbone keys under '{SOURCE_PREFIX}', found none "
                         f"(first keys: {list(state)[:5]})")
    vlm = vlm or _base_vlm_from_config(checkpoint.parent)
    if vlm is None:
        raise ValueError(f"{checkpoint}: name the base Qwen3-VL with --vlm (no base_vlm in config.yaml beside it)")
    hf_config = AutoConfig.from_pretrained(vlm)
    embed_key = "model.language_model.embed_tokens.weight"
    if embed_key not in backbone:
        raise ValueError(f"{checkpoint}: expected '{SOURCE_PREFIX}{embed_key}', not found")
    hf_config.text_config.vocab_size = backbone[embed_key].shape[0]
    if getattr(hf_config, "tie_word_embeddings", False) and "lm_head.weight" in backbone:
        if not torch.equal(backbone["lm_head.weight"], backbone[embed_key]):
            raise ValueError(f"{checkpoint}: lm_head differs from the tied embeddings of {vlm}")
        del backbone["lm_head.weight"]  # tied: stored once, as VLAct checkpoints do
    unmapped = sorted(k for k in state if not k.startswith(SOURCE_PREFIX))

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    save_file({TARGET_PREFIX + k: v.contiguous() for k, v in backbone.items()}, str(out_dir / "model.safetensors"))
    pixels = AutoImageProcessor.from_pretrained(vlm)
    config = VLActConfig(vlm_name_or_path=vlm, vlm_config=hf_config.to_dict(), vlm_image_mean=list(pixels.image_mean),
                         vlm_image_std=list(pixels.image_std), reset_heads=True, device="cpu", input_features={},
                         output_features={}, push_to_hub=False)
    config._save_pretrained(out_dir)
    # No features yet (LeRobot fills them from the fine-tuning dataset, with its robot_type).
    pre, post = make_vlact_pre_post_processors(dataclasses.replace(config, embodiment="unset"), dataset_stats=None)
    pre.save_pretrained(out_dir)
    post.save_pretrained(out_dir)
    stats = checkpoint.parent / "dataset_statistics.json"
    if stats.is_file():  # kept for reference; the fine-tuning dataset's statistics normalise
        shutil.copy(stats, out_dir / "starvla_dataset_statistics.json")
    report = {"vlm": vlm, "vocab_size": hf_config.text_config.vocab_size,
              "mapped": len(backbone), "unmapped": unmapped}
    (out_dir / "import_report.json").write_text(json.dumps(report, indent=2))
    return report


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("out_dir", type=Path)
    parser.add_argument("--vlm", help="base Qwen3-VL (hub id or folder); default: from config.yaml beside the checkpoint")
    args = parser.parse_args(argv)
    report = import_starvla(args.checkpoint, args.out_dir, args.vlm)
    print(f"imported {report['mapped']} backbone tensors from {args.checkpoint} (vocabulary {report['vocab_size']})")
    print(f"not mapped ({len(report['unmapped'])} keys, e.g. the authors' action heads):")
    for key in report["unmapped"]:
        print(f"  {key}")
    print(f"fine-tune with: lerobot-train --policy.path={args.out_dir} --dataset.repo_id=...")
