"""Memory plan of the paper's pre-training run: parameters, trainable share and the bytes each GPU
holds for weights, gradients and AdamW states, under DDP and under FSDP on 8 and 16 GPUs.

What is counted is `VLActPolicy` itself, built from the policy fields of
configs/pretrain_qwen3vl4b.yaml and Qwen3-VL-4B-Instruct's published config.json (below, with
where each value comes from), with no weights. The parameters go on the meta device through
accelerate's `init_empty_weights`; the buffers stay real, because the action layout reads its
masks while it is built (the whole policy under `torch.device("meta")` stops there with
"Tensor.item() cannot be called on meta tensors"). That context re-registers every parameter,
so it unties lm_head from the token embeddings; they are tied again afterwards, as `_load_vlm`
ties them. The trainable/frozen split is the plugin's own `freeze_backbone`, and the heads are the
registry's builders at the recipe's (the paper's) sizes.

Byte model per parameter (`BYTE_MODELS["recipe"]`, what the recipe does). VLAct loads the
backbone in float32 (`_load_vlm`: dtype=torch.float32) and builds the heads in float32.
`--policy.dtype=bfloat16` only sets the mixed precision of LeRobot's Accelerator
(lerobot_train.py: mixed_precision="bf16", which is autocast), so the float32 parameters are the
master weights, with no second bf16 copy: bf16 copies of the weights are made per op and count
with the activations. Gradients take their parameter's dtype, and torch's AdamW keeps exp_avg and
exp_avg_sq in it:
- every parameter: 4 B of weights, also when frozen;
- a trainable parameter adds 4 B of gradient and 8 B of AdamW state;
- DDP also keeps a reducer bucket per trainable parameter, 4 B (accelerate's
  DistributedDataParallelKwargs leaves `gradient_as_bucket_view=False`, so param.grad and the
  bucket are two tensors);
- FSDP (configs/accelerate/fsdp_4b.yaml: FSDP2, per-layer units) shards weights, gradients and
  AdamW states over the GPUs: (weights + gradients + AdamW) / N per GPU (FSDP2 pads each tensor's
  dim 0 to a multiple of N: the padding is printed). While a unit runs, its parameters are
  all-gathered in bf16 (MixedPrecisionPolicy(param_dtype=bf16), accelerate's for
  mixed_precision="bf16"), and in backward its bf16 gradients wait for their reduce-scatter; the
  largest units are printed. The root unit (every parameter outside the wrapped layer classes)
  runs around all the others: it stays gathered for the whole forward, and again for the whole
  backward.
Activations, the AdamW step's temporary (torch's foreach AdamW, the default on CUDA, makes one
sqrt(exp_avg_sq) copy of each parameter group in turn: the largest group's is printed) and the CUDA
context come on top.

`BYTE_MODELS["bf16-master"]` is the alternative some trainers use (not this recipe): bf16 weights,
gradients and DDP buckets with an fp32 master copy for the trainable parameters.

    .venv/bin/python bench/memory_plan.py
    .venv/bin/python bench/memory_plan.py --recipe paper        # the paper's freezing (embeddings frozen)
    .venv/bin/python bench/memory_plan.py --bytes bf16-master   # the alternative byte model
    .venv/bin/python bench/memory_plan.py --json                # also docs/results/memory_plan.json
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import torch
import yaml

REPO = Path(__file__).resolve().parent.parent
RECIPE = REPO / "configs" / "pretrain_qwen3vl4b.yaml"
FSDP_CONFIG = REPO / "configs" / "accelerate" / "fsdp_4b.yaml"
RESULTS = REPO / "docs" / "results" / "memory_plan.json"
GIB = 2**30

# https://huggingface.co/Qwen/Qwen3-VL-4B-Instruct/blob/main/config.json, read offline from verbatim
# copies in public code (the Hub is not reachable here); the vision tower's values agree with
# InternLM/xtuner's Qwen3VLDense4BConfig (xtuner/v1/model/compose/qwen3_vl/qwen3_vl_config.py).
# Every field that sizes a parameter is here; dtype and transformers_version are left out.
QWEN3_VL_4B_INSTRUCT = {
    "architectures": ["Qwen3VLForConditionalGeneration"],
    "image_token_id": 151655,
    "model_type": "qwen3_vl",
    "text_config": {
        "attention_bias": False, "attention_dropout": 0.0, "bos_token_id": 151643, "eos_token_id": 151645,
        "head_dim": 128, "hidden_act": "silu", "hidden_size": 2560, "initializer_range": 0.02,
        "intermediate_size": 9728, "max_position_embeddings": 262144, "model_type": "qwen3_vl_text",
        "num_attention_heads": 32, "num_hidden_layers": 36, "num_key_value_heads": 8, "rms_norm_eps": 1e-06,
        "rope_scaling": {"mrope_interleaved": True, "mrope_section": [24, 20, 20], "rope_type": "default"},
        "rope_theta": 5000000, "tie_word_embeddings": True, "use_cache": True, "vocab_size": 151936,
    },
    "tie_word_embeddings": True,
    "video_token_id": 151656,
    "vision_config": {
        "deepstack_visual_indexes": [5, 11, 17], "depth": 24, "hidden_act": "gelu_pytorch_tanh", "hidden_size": 1024,
        "in_channels": 3, "initializer_range": 0.02, "intermediate_size": 4096, "model_type": "qwen3_vl",
        "num_heads": 16, "num_position_embeddings": 2304, "out_hidden_size": 2560, "patch_size": 16,
        "spatial_merge_size": 2, "temporal_patch_size": 2,
    },
    "vision_end_token_id": 151653,
    "vision_start_token_id": 151652,
}
# Parameters of the published checkpoint: 4.438B in all, of which the vision tower 415.3M and the
# language model 4.022B (lm_head tied, stored once): the OpenExplorer/Qwen3-VL-4B-Instruct card,
# "calculated from the tensors stored in the upstream checkpoint"; the Hub page's safetensors
# figure, "4.44B params", is the same count rounded (also quoted by mixpeek.com's model page).
PUBLISHED_PARAMS = {"total": 4.438e9, "vision": 415.3e6, "language": 4.022e9}

# The PI expert's source, https://huggingface.co/Qwen/Qwen3-0.6B/raw/main/config.json (the recipe's
# pi_expert_name_or_path), read offline from verbatim copies in public code. Given as the policy's
# `pi_qwen3_config`, the path a restored policy takes, so that nothing is downloaded; the expert's
# fields (pi_width ... pi_head_dim) are checked against it by `expert_config`.
QWEN3_0_6B = {
    "architectures": ["Qwen3ForCausalLM"], "attention_bias": False, "attention_dropout": 0.0,
    "bos_token_id": 151643, "eos_token_id": 151645, "head_dim": 128, "hidden_act": "silu", "hidden_size": 1024,
    "initializer_range": 0.02, "intermediate_size": 3072, "max_position_embeddings": 40960,
    "max_window_layers": 28, "model_type": "qwen3", "num_attention_heads": 16, "num_hidden_layers": 28,
    "num_key_value_heads": 8, "rms_norm_eps": 1e-06, "rope_scaling": None, "rope_theta": 1000000,
    "sliding_window": None, "tie_word_embeddings": True, "use_cache": True, "use_sliding_window": False,
    "vocab_size": 151936,
}

# The pre-training mixture's shape (configs/mixtures/example.yaml): cameras cam0-cam2 at 224 x 224,
# 20-dim layout actions, the embodiments of the recipe's embodiment_loss_weights. No head reads the
# state in the recipe (oft_use_state and gr00t_use_state are off), so none is given.
CAMERAS = ("observation.images.cam0", "observation.images.cam1", "observation.images.cam2")
EMBODIMENTS = ("franka", "agilex")
MIXTURE_FPS = 15.0  # read only by the layout's joint references, not by any parameter's shape


@dataclass(frozen=True)
class ByteModel:
    """Bytes per parameter: `weight` for every parameter (`frozen_weight` where it is frozen), and
    for a trainable one `grad`, `optimizer` (AdamW's two moments) and `ddp_bucket` (DDP only)."""

    weight: float
    frozen_weight: float
    grad: float
    optimizer: float
    ddp_bucket: float
    summary: str


BYTE_MODELS = {
    "recipe": ByteModel(4, 4, 4, 8, 4, "fp32 parameters (the master weights; bf16 autocast), fp32 gradients, "
                                       "fp32 AdamW moments, fp32 DDP buckets"),
    "bf16-master": ByteModel(2 + 4, 2, 2, 8, 2, "bf16 weights + an fp32 master copy of the trainable ones, bf16 "
                                                "gradients and DDP buckets, fp32 AdamW moments (not this recipe)"),
}


def recipe_fields(path: Path = RECIPE) -> dict:
    """The `policy:` fields of a lerobot-train config file, less `type`."""
    policy = yaml.safe_load(path.read_text()).get("policy")
    if not isinstance(policy, dict) or policy.get("type") != "vlact":
        raise ValueError(f"{path}: expected a `policy:` section with type: vlact, found {policy!r}")
    return {key: value for key, value in policy.items() if key != "type"}


def build_policy(fields: dict, tokenizer=None):
    """`VLActPolicy` of `fields` (VLActConfig fields) on Qwen3-VL-4B-Instruct's published config and the
    pre-training mixture's features; parameters on the meta device, buffers on the CPU. `tokenizer`:
    a Qwen2-style tokenizer for the backbone files (default: the tiny backbone's, trained here)."""
    from accelerate import init_empty_weights
    from lerobot.configs.types import FeatureType, PolicyFeature

    from lerobot_vlact import VLActConfig, VLActPolicy
    from lerobot_vlact.embodiments import get_embodiment
    from lerobot_vlact.policies.vlact.backbone_files import save_backbone_files
    from lerobot_vlact.testing.tiny_backbone import make_processor, make_tokenizer

    with tempfile.TemporaryDirectory() as folder:
        # The "checkpoint" being restored carries only the backbone files: a small tokenizer (its one
        # role here: <|action_query|> gets an id inside the embedding table, as with Qwen3's tokenizer,
        # whose ids end at 151668 of 151936 rows, so no row is added) and Qwen3-VL's image processor.
        tokenizer = make_tokenizer() if tokenizer is None else tokenizer
        save_backbone_files(tokenizer, make_processor(tokenizer).image_processor, folder)
        config = VLActConfig(
            **fields, pretrained_path=Path(folder), vlm_config=QWEN3_VL_4B_INSTRUCT, pi_qwen3_config=QWEN3_0_6B,
            vlm_image_mean=[0.5] * 3, vlm_image_std=[0.5] * 3, device="cpu",
            mixture_embodiments=[get_embodiment(name).spec() for name in EMBODIMENTS], dataset_fps=MIXTURE_FPS,
            input_features={camera: PolicyFeature(FeatureType.VISUAL, (3, 224, 224)) for camera in CAMERAS},
            output_features={"action": PolicyFeature(FeatureType.ACTION, (20,))},
        )
        with init_empty_weights(include_buffers=False):
            policy = VLActPolicy(config)
    vlm = policy.backbone.vlm
    vlm.tie_weights()  # untied by init_empty_weights' re-registration; `_load_vlm` ties them
    if vlm.config.tie_word_embeddings and vlm.lm_head.weight is not vlm.get_input_embeddings().weight:
        raise RuntimeError("memory plan: expected lm_head tied to the token embeddings, found two tensors")
    return policy


@dataclass
class Row:
    """One module of the plan: its parameters (counted once where tied) and whether they train."""

    label: str
    params: int
    trainable: bool
    dim0: list[int]  # each tensor's dim 0 and elements per dim-0 row, for FSDP2's shard padding
    row_size: list[int]


def _label(name: str) -> tuple[str, int | None]:
    """(module label, layer index or None) of a parameter name of `VLActPolicy`."""
    vlm = "backbone.vlm.model."
    if name.startswith(vlm + "visual.blocks."):
        return "vision blocks", int(name.split(".")[5])
    if name.startswith(vlm + "visual.") and ("merger" in name):
        return "vision mergers (final + deepstack)", None
    if name.startswith(vlm + "visual."):
        return "vision patch + position embedding", None
    if name.startswith(vlm + "language_model.embed_tokens."):
        return "token embeddings (= lm_head, tied)", None
    if name.startswith(vlm + "language_model.layers."):
        return "LLM layers", int(name.split(".")[5])
    if name.startswith(vlm + "language_model.norm."):
        return "LLM final norm", None
    if name.startswith("backbone.vlm.lm_head."):
        return "lm_head", None
    if name == "heads.oft.query_embeddings":
        return "OFT action queries", None
    if name.startswith("heads."):
        return f"head {name.split('.')[1]}", None
    return name, None


def module_rows(policy) -> list[Row]:
    """The policy's parameters by module, split where trainable and frozen parameters meet (the LLM
    layers: frozen below, trainable above); each tensor once (`named_parameters` skips tied copies)."""
    groups: dict[tuple[str, bool], dict] = {}
    for name, param in policy.named_parameters():
        label, layer = _label(name)
        group = groups.setdefault((label, param.requires_grad), {"layers": set(), "tensors": []})
        group["tensors"].append(param)
        if layer is not None:
            group["layers"].add(layer)
    rows = []
    for (label, trainable), group in groups.items():
        if group["layers"]:
            layers = sorted(group["layers"])
            if layers != list(range(layers[0], layers[-1] + 1)):
                raise RuntimeError(f"memory plan: expected contiguous {label}, found {layers}")
            label = f"{label} {layers[0]}-{layers[-1]}"
        tensors = group["tensors"]
        rows.append(Row(label, sum(t.numel() for t in tensors), trainable,
                        [t.shape[0] if t.dim() else 1 for t in tensors], [math.prod(t.shape[1:]) for t in tensors]))
    return rows


def row_bytes(row: Row, model: ByteModel, gpus: tuple[int, ...]) -> dict:
    """Bytes per GPU of one row: DDP's four parts and total, and FSDP's per GPU count for each N."""
    weights = row.params * (model.weight if row.trainable else model.frozen_weight)
    grads = row.params * model.grad if row.trainable else 0
    optimizer = row.params * model.optimizer if row.trainable else 0
    buckets = row.params * model.ddp_bucket if row.trainable else 0
    sharded = weights + grads + optimizer
    out = {"weights": weights, "grads": grads, "optimizer": optimizer, "ddp_buckets": buckets,
           "ddp_total": sharded + buckets}
    for n in gpus:
        out[f"fsdp_{n}"] = sharded / n
        padded_elements = sum(math.ceil(d / n) * size for d, size in zip(row.dim0, row.row_size)) - row.params / n
        out[f"fsdp_{n}_padding"] = padded_elements * sharded / row.params
    return out


def fsdp_units(policy, config_path: Path = FSDP_CONFIG) -> dict[str, int]:
    """Parameters of FSDP's units under `config_path`'s wrap classes: the largest unit of each class
    and the root (every parameter outside them), each tensor once. A nested unit's parameters are its own, not its
    ancestor's (FSDP wraps bottom-up; reversed pre-order visits every module after its descendants)."""
    classes = yaml.safe_load(config_path.read_text())["fsdp_config"]["fsdp_transformer_layer_cls_to_wrap"].split(",")
    seen, largest = set(), {}
    for module in reversed(list(policy.modules())):
        name = type(module).__name__
        if name in classes:
            params = [p for p in module.parameters() if id(p) not in seen]
            seen.update(id(p) for p in params)
            largest[name] = max(largest.get(name, 0), sum(p.numel() for p in params))
    root = sum(p.numel() for p in policy.parameters() if id(p) not in seen)
    missing = set(classes) - set(largest)
    if missing:
        raise RuntimeError(f"{config_path}: wrap classes {sorted(missing)} are not in the policy")
    return {**{f"largest {name}": count for name, count in largest.items()}, "root unit (all the rest)": root}


def largest_optimizer_group(policy) -> int:
    """Parameters of the largest of `get_optim_params`' groups: torch's foreach AdamW steps one group at a
    time and makes one sqrt(exp_avg_sq) copy of it, in the parameters' dtype."""
    return max(sum(p.numel() for p in group["params"]) for group in policy.get_optim_params())


def backbone_counts(policy) -> dict[str, int]:
    """The backbone's parameters as the published checkpoint counts them (lm_head tied, once)."""
    vlm = policy.backbone.vlm
    unique = lambda module: sum(p.numel() for p in {id(p): p for p in module.parameters()}.values())  # noqa: E731
    return {"total": unique(vlm), "vision": unique(vlm.model.visual), "language": unique(vlm.model.language_model)}


def gib(value: float) -> str:
    return f"{value / GIB:.2f}"


def table(rows: list[Row], model: ByteModel, gpus: tuple[int, ...]) -> tuple[str, dict]:
    """The printed table (GiB per GPU) and its totals in bytes."""
    head = (["module", "params (M)", "trains", "DDP weights", "DDP grads", "DDP AdamW", "DDP buckets", "DDP total"]
            + [f"FSDP-{n}" for n in gpus])
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    totals: dict[str, float] = {}
    for row in rows:
        b = row_bytes(row, model, gpus)
        for key, value in b.items():
            totals[key] = totals.get(key, 0) + value
        cells = [row.label, f"{row.params / 1e6:.1f}", "yes" if row.trainable else "frozen",
                 *(gib(b[k]) for k in ("weights", "grads", "optimizer", "ddp_buckets", "ddp_total")),
                 *(gib(b[f"fsdp_{n}"]) for n in gpus)]
        lines.append("| " + " | ".join(cells) + " |")
    total_params = sum(r.params for r in rows)
    trainable = sum(r.params for r in rows if r.trainable)
    cells = ["**total**", f"{total_params / 1e6:.1f}", f"{100 * trainable / total_params:.1f}% train",
             *(gib(totals[k]) for k in ("weights", "grads", "optimizer", "ddp_buckets", "ddp_total")),
             *(gib(totals[f"fsdp_{n}"]) for n in gpus)]
    lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines), totals


def provenance() -> dict:
    """Machine, command and commit of this run (for the JSON record)."""
    def git(*args):
        return subprocess.run(["git", "-C", str(REPO), *args], capture_output=True, text=True).stdout.rstrip("\n")

    machine = {"host": platform.node(), "platform": platform.platform(), "python": platform.python_version(),
               "torch": torch.__version__, "cpus": os.cpu_count()}
    return {"machine": machine, "command": " ".join([Path(sys.executable).name, *sys.argv]),
            "commit": git("rev-parse", "HEAD"),
            "uncommitted": git("status", "--porcelain", "--", "bench", "lerobot_vlact", "configs").splitlines()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--recipe", choices=["authors", "paper"], default=None,
                        help="--policy.recipe for the fields the file leaves unset (default: the file's, authors)")
    parser.add_argument("--bytes", choices=sorted(BYTE_MODELS), default="recipe", help="byte model of the table")
    parser.add_argument("--gpus", type=int, nargs="+", default=[8, 16], help="FSDP world sizes")
    parser.add_argument("--json", action="store_true", help=f"also write {RESULTS.relative_to(REPO)}")
    args = parser.parse_args()
    fields = recipe_fields()
    if args.recipe is not None:
        fields["recipe"] = args.recipe
    policy = build_policy(fields)
    gpus = tuple(args.gpus)
    model = BYTE_MODELS[args.bytes]
    rows = module_rows(policy)
    text, totals = table(rows, model, gpus)
    backbone = backbone_counts(policy)
    units = fsdp_units(policy)
    config = policy.config
    print(f"{RECIPE.relative_to(REPO)} (recipe={config.recipe}, "
          f"freeze_embeddings={config.setting('freeze_embeddings')}, "
          f"freeze_vision_encoder={config.freeze_vision_encoder}, freeze_llm_layers={config.freeze_llm_layers}), "
          f"heads {config.heads}, chunk {config.chunk_size}, on Qwen3-VL-4B-Instruct's published config")
    print(f"byte model '{args.bytes}': {model.summary}; GiB per GPU")
    print(text)
    ratio = backbone["total"] / PUBLISHED_PARAMS["total"]
    print(f"backbone: {backbone['total'] / 1e9:.4f}B parameters ({backbone['vision'] / 1e6:.1f}M vision, "
          f"{backbone['language'] / 1e9:.4f}B language), published 4.438B (415.3M + 4.022B): ratio {ratio:.4f}")
    print("FSDP padding of dim-0 shards per GPU: " + ", ".join(
        f"{n} GPUs {totals[f'fsdp_{n}_padding'] / 2**20:.2f} MiB" for n in gpus))
    print("FSDP units all-gathered in bf16 while they run (2 B per parameter): " + ", ".join(
        f"{name} {count / 1e6:.1f}M = {gib(2 * count)} GiB" for name, count in units.items()))
    group = largest_optimizer_group(policy)
    step = group * model.optimizer / 2  # one moment's bytes
    print(f"AdamW step temporary, sqrt(exp_avg_sq) of the largest parameter group ({group / 1e6:.1f}M): "
          f"DDP {gib(step)} GiB, " + ", ".join(f"FSDP-{n} {gib(step / n)} GiB" for n in gpus))
    if args.json:
        RESULTS.parent.mkdir(parents=True, exist_ok=True)
        record = {**provenance(), "recipe": config.recipe, "byte_model": {"name": args.bytes, **vars(model)},
                  "rows": [{"module": r.label, "params": r.params, "trainable": r.trainable,
                            **row_bytes(r, model, gpus)} for r in rows],
                  "totals_bytes": totals, "backbone_params": backbone, "published_params": PUBLISHED_PARAMS,
                  "fsdp_units_params": units, "largest_optimizer_group_params": group}
        RESULTS.write_text(json.dumps(record, indent=2) + "\n")
        print(f"wrote {RESULTS.relative_to(REPO)}")


if __name__ == "__main__":
    main()
