"""A Qwen3 language model as the PI expert's initialisation (`--policy.pi_expert_name_or_path`).

The model is a folder (or a hub id, downloaded: config.json and the safetensors files only)
holding a `Qwen3ForCausalLM` (keys `model.layers.*`, `model.norm.weight`) or a bare `Qwen3Model`
(no `model.` prefix). Its decoder layers' tensors load into the expert's layers under the same
names (`layers.<i>.self_attn.*`, `.mlp.*`, `.input_layernorm.weight`,
`.post_attention_layernorm.weight`) and its final norm into `final_norm.weight`; the embeddings
and lm_head are not used. Every loaded tensor, every expert tensor left as initialised and every
unused source tensor is logged by name; an expert tensor of the Qwen3 layers that the source
lacks, or one of another shape, is an error.
"""

from __future__ import annotations

import json
import logging
import re
from pathlib import Path

import torch
from safetensors import safe_open
from torch import nn
from transformers import Qwen3Config

logger = logging.getLogger(__name__)
FLAG = "--policy.pi_expert_name_or_path"
# The expert's tensors that a Qwen3 model holds (the rest, such as the norms' modulation, are new).
QWEN3_PART = re.compile(r"layers\.\d+\.(self_attn\..*|mlp\..*|(input|post_attention)_layernorm\.weight)|final_norm\.weight")


def _folder(name_or_path: str) -> Path:
    if Path(name_or_path).is_dir():
        return Path(name_or_path)
    from huggingface_hub import snapshot_download

    try:
        return Path(snapshot_download(name_or_path, allow_patterns=["config.json", "*.safetensors",
                                                                    "*.safetensors.index.json"]))
    except Exception as error:
        raise FileNotFoundError(f"{FLAG}: expected a Qwen3 model folder or hub id, found {name_or_path!r}, neither a "
                                f"folder here nor downloadable ({type(error).__name__}: {error})") from error


def read_qwen3_config(name_or_path: str) -> Qwen3Config:
    """The model's config; not a Qwen3 language model -> ValueError naming the flag."""
    raw = json.loads((_folder(name_or_path) / "config.json").read_text())
    if raw.get("model_type") != "qwen3":
        raise ValueError(f"{FLAG}: expected a Qwen3 language model (config.json model_type 'qwen3'), found "
                         f"{raw.get('model_type')!r} in {name_or_path}")
    return Qwen3Config.from_pretrained(_folder(name_or_path))


def _weight_files(folder: Path) -> list[Path]:
    index = folder / "model.safetensors.index.json"
    if index.is_file():
        return [folder / name for name in sorted(set(json.loads(index.read_text())["weight_map"].values()))]
    files = sorted(folder.glob("*.safetensors"))
    if not files:
        raise FileNotFoundError(f"{FLAG}: expected *.safetensors weights in {folder}, found none")
    return files


def _expert_name(source_name: str) -> str | None:
    """`model.layers.3.mlp.up_proj.weight` -> `layers.3.mlp.up_proj.weight`, `model.norm.weight` ->
    `final_norm.weight`; None for what the expert has no place for (embeddings, lm_head)."""
    name = source_name.removeprefix("model.")
    if name == "norm.weight":
        return "final_norm.weight"
    return name if name.startswith("layers.") else None


def load_qwen3_weights(head: nn.Module, name_or_path: str) -> dict:
    """Copy the model's decoder layers and final norm into `head`; returns {"loaded", "initialised",
    "unused"}: the head's tensors loaded, the head's tensors left as initialised, the source's not used."""
    state = head.state_dict()
    loaded, unused = [], []
    with torch.no_grad():
        for file in _weight_files(_folder(name_or_path)):
            with safe_open(str(file), framework="pt") as f:
                for source_name in f.keys():
                    name = _expert_name(source_name)
                    if name is None or name not in state:
                        unused.append(source_name)
                        continue
                    tensor = f.get_tensor(source_name)
                    if tensor.shape != state[name].shape:
                        raise ValueError(f"{FLAG}: {source_name} of {name_or_path} is {tuple(tensor.shape)}, expected "
                                         f"{tuple(state[name].shape)} for the expert's {name}")
                    state[name].copy_(tensor)
                    loaded.append(name)
    initialised = sorted(set(state) - set(loaded))
    missing = [name for name in initialised if QWEN3_PART.fullmatch(name)]
    if missing:
        raise ValueError(f"{FLAG}: expected every tensor of the expert's Qwen3 layers in {name_or_path}, "
                         f"found {len(missing)} missing: {missing[:10]}")
    report = {"loaded": sorted(loaded), "initialised": initialised, "unused": sorted(unused)}
    logger.info("PI expert from %s: loaded %d tensors: %s", name_or_path, len(loaded), report["loaded"])
    logger.info("PI expert: %d tensors keep their initialisation: %s", len(initialised), initialised)
    logger.info("PI expert: %d tensors of %s not used: %s", len(unused), name_or_path, report["unused"])
    return report
