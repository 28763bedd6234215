"""`vlact-import-starvla CHECKPOINT OUT_DIR`: the authors' released checkpoint -> a VLAct checkpoint.

Their format (facts from github:starVLA/starVLA, the codebase VLAct builds on):
- a run folder `<run>/config.yaml`, `<run>/dataset_statistics.json` and the weights in
  `<run>/checkpoints/steps_<N>_pytorch_model.pt` (torch.save of the framework's state dict) or
  `steps_<N>_model.safetensors` (training/train_starvla.py; share_tools.read_mode_config reads the
  two files from the checkpoint's grandparent);
- backbone keys under `qwen_vl_interface.model.`: the framework's `qwen_vl_interface` wraps a
  `Qwen3VLForConditionalGeneration` as `.model` (framework/VLM4A/QwenOFT.py, modules/vlm/QWen3.py);
  the action head's keys under `action_model.`;
- the base VLM in config.yaml `framework.qwenvl.base_vlm`. Its "-Action" variants extend the
  vocabulary by 2,048 FAST tokens (modules/vlm/tools/add_qwen_special_tokens/); the embedding size is
  read from the checkpoint, whatever it is.

The result is a VLAct checkpoint folder for `lerobot-train --policy.path=OUT_DIR`: its backbone
holds the source tensors exactly (the vocabulary keeps its extended size), with the base VLM's
tokenizer and image processor in `backbone_files/`; `reset_heads` is set, so the first
fine-tuning run attaches fresh heads (the paper's protocol). A GR00T head in the checkpoint
(`gr00t_action_model.*`, or starVLA's `action_model.*` with `future_tokens`) is carried as the
`gr00t` head with `gr00t_network=authors`, its sizes in config.json (`starvla_gr00t.py`), kept
by `--policy.reset_heads=false`; input/output features are
empty, so LeRobot takes them from the fine-tuning dataset. Every source key that is not mapped is
listed in `import_report.json` and on stdout. OUT_DIR must be new or empty unless `--overwrite`.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
from pathlib import Path

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file
from transformers import AutoConfig, AutoImageProcessor

from lerobot_vlact.policies.vlact.backbone import load_tokenizer
from lerobot_vlact.policies.vlact.backbone_files import save_backbone_files
from lerobot_vlact.policies.vlact.configuration_vlact import VLActConfig
from lerobot_vlact.policies.vlact.processor_vlact import make_vlact_pre_post_processors
from lerobot_vlact.output_folder import check_output_folder, new_output_folder
from lerobot_vlact.tools.starvla_gr00t import find_gr00t_prefix, gr00t_head

SOURCE_PREFIX = "qwen_vl_interface.model."
TARGET_PREFIX = "backbone.vlm."
BASE_VLM_KEY = ("framework", "qwenvl", "base_vlm")
EXPECTED = "a starVLA checkpoint (steps_<N>_pytorch_model.pt from torch.save, or a .safetensors file) of tensors"


def _run_file(checkpoint: Path, name: str) -> Path | None:
    """`name` beside the checkpoint, or in its run folder (their layout: <run>/checkpoints/<file>)."""
    for folder in (checkpoint.parent, checkpoint.parent.parent):
        if (folder / name).is_file():
            return folder / name
    return None


def _run_config(checkpoint: Path) -> tuple[dict, Path | None]:
    """The run's config.yaml as a dict ({} without one) and its path."""
    path = _run_file(checkpoint, "config.yaml")
    if path is None:
        return {}, None
    import yaml

    return yaml.safe_load(path.read_text()) or {}, path


def _base_vlm_from_config(checkpoint: Path) -> str | None:
    node, path = _run_config(checkpoint)
    for key in BASE_VLM_KEY:
        node = node.get(key) if isinstance(node, dict) else None
    if not isinstance(node, str):
        return None
    local = node.startswith((".", "/", "~")) or node.count("/") > 1  # a hub id has one "/"
    if local and not Path(node).expanduser().is_dir():
        raise FileNotFoundError(
            f"{path}: framework.qwenvl.base_vlm is {node!r}, which is not a folder here (paths in the authors' "
            "config are relative to their repository); name the base Qwen3-VL with --vlm"
        )
    return node


def _load_state(checkpoint: Path) -> dict[str, torch.Tensor]:
    """The checkpoint's tensors by key; an error naming the file and the expected format otherwise."""
    if checkpoint.suffix == ".safetensors":
        try:
            return load_file(str(checkpoint))
        except SafetensorError as error:
            raise ValueError(f"{checkpoint}: expected {EXPECTED}, found a .safetensors file that does not "
                             f"parse ({error}); it is truncated or corrupt") from None
    try:
        state = torch.load(checkpoint, map_location="cpu", weights_only=True)
    except Exception as error:  # a foreign file fails in many ways (UnpicklingError, KeyError, EOFError, ...)
        # torch's message can recommend weights_only=False, i.e. running the file's code: never pass that on.
        raise ValueError(f"{checkpoint}: expected {EXPECTED}, found a file torch cannot read as one "
                         f"({type(error).__name__})") from None
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise ValueError(f"{checkpoint}: expected {EXPECTED}, found a {type(state).__name__} that is not a "
                         "flat mapping of keys to tensors")
    return state


def import_starvla(checkpoint: Path, out_dir: Path, vlm: str | None = None, overwrite: bool = False) -> dict:
    """Write the VLAct checkpoint; returns the report {"mapped", "unmapped", "vocab_size", "vlm"}."""
    checkpoint, out_dir = Path(checkpoint), Path(out_dir)
    check_output_folder(out_dir, overwrite)  # before any work
    if not checkpoint.is_file():
        raise FileNotFoundError(f"{checkpoint}: no such checkpoint file")
    state = _load_state(checkpoint)
    backbone = {k[len(SOURCE_PREFIX):]: v for k, v in state.items() if k.startswith(SOURCE_PREFIX)}
    if not backbone:
        raise ValueError(f"{checkpoint}: expected backbone keys under '{SOURCE_PREFIX}', found none "
                         f"(first keys: {list(state)[:5]})")
    vlm = vlm or _base_vlm_from_config(checkpoint)
    if vlm is None:
        raise ValueError(f"{checkpoint}: name the base Qwen3-VL with --vlm (no framework.qwenvl.base_vlm in a "
                         "config.yaml in its run folder or beside it)")
    hf_config = AutoConfig.from_pretrained(vlm)
    if hf_config.model_type != "qwen3_vl":
        raise ValueError(f"{vlm}: expected a Qwen3-VL base model (VLAct's backbone), found model_type "
                         f"{hf_config.model_type!r}")
    embed_key = "model.language_model.embed_tokens.weight"
    if embed_key not in backbone:
        raise ValueError(f"{checkpoint}: expected '{SOURCE_PREFIX}{embed_key}', not found")
    hf_config.text_config.vocab_size = backbone[embed_key].shape[0]
    if getattr(hf_config, "tie_word_embeddings", False) and "lm_head.weight" in backbone:
        if not torch.equal(backbone["lm_head.weight"], backbone[embed_key]):
            raise ValueError(f"{checkpoint}: lm_head differs from the tied embeddings of {vlm}")
        del backbone["lm_head.weight"]  # tied: stored once, as VLAct checkpoints do
    head_fields, head = {}, {}
    prefix = find_gr00t_prefix(state)
    if prefix is not None:  # their GR00T head, through the weight map of the authors' network
        run_config, path = _run_config(checkpoint)
        action = ((run_config.get("framework") or {}).get("action_model")) or {}
        head_fields, head = gr00t_head(state, prefix, action, str(path or checkpoint))
    unmapped = sorted(k for k in state if not k.startswith(SOURCE_PREFIX) and not (prefix and k.startswith(prefix)))

    pixels = AutoImageProcessor.from_pretrained(vlm)
    tokenizer = load_tokenizer({"pretrained_model_name_or_path": vlm})
    config = VLActConfig(vlm_name_or_path=vlm, vlm_config=hf_config.to_dict(), vlm_image_mean=list(pixels.image_mean),
                         vlm_image_std=list(pixels.image_std), reset_heads=True, device="cpu", input_features={},
                         output_features={}, push_to_hub=False, **head_fields)
    report = {"vlm": vlm, "vocab_size": hf_config.text_config.vocab_size,
              "mapped": len(backbone), "gr00t_head": len(head), "unmapped": unmapped}
    with new_output_folder(out_dir, overwrite) as staging:
        save_file({**{TARGET_PREFIX + k: v.contiguous() for k, v in backbone.items()}, **head},
                  str(staging / "model.safetensors"))
        config._save_pretrained(staging)
        save_backbone_files(tokenizer, pixels, staging)
        # No features yet (LeRobot fills them from the fine-tuning dataset, with its robot_type).
        pre, post = make_vlact_pre_post_processors(dataclasses.replace(config, embodiment="unset"), dataset_stats=None)
        pre.save_pretrained(staging)
        post.save_pretrained(staging)
        stats = _run_file(checkpoint, "dataset_statistics.json")
        if stats is not None:  # kept for reference; the fine-tuning dataset's statistics normalise
            shutil.copy(stats, staging / "starvla_dataset_statistics.json")
        (staging / "import_report.json").write_text(json.dumps(report, indent=2))
    return report


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("out_dir", type=Path)
    parser.add_argument("--vlm", help="base Qwen3-VL (hub id or folder); default: config.yaml's framework.qwenvl.base_vlm")
    parser.add_argument("--overwrite", action="store_true", help="replace OUT_DIR if it holds anything")
    args = parser.parse_args(argv)
    try:
        report = import_starvla(args.checkpoint, args.out_dir, args.vlm, args.overwrite)
    except (FileNotFoundError, FileExistsError, ValueError) as error:
        parser.exit(2, f"{parser.prog}: error: {error}\n")
    print(f"imported {report['mapped']} backbone tensors from {args.checkpoint} (vocabulary {report['vocab_size']})")
    if report["gr00t_head"]:
        print(f"imported their GR00T head ({report['gr00t_head']} tensors) as heads=[gr00t] with "
              "--policy.gr00t_network=authors; the checkpoint keeps reset_heads=true (fresh heads for fine-tuning): "
              "pass --policy.reset_heads=false to train on with it")
    print(f"not mapped ({len(report['unmapped'])} keys, e.g. the authors' action heads):")
    for key in report["unmapped"]:
        print(f"  {key}")
    print(f"fine-tune with: lerobot-train --policy.path={args.out_dir} --dataset.repo_id=...")
