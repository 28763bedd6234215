"""The README.md that `lerobot-train --policy.push_to_hub=true` uploads with a VLAct checkpoint.

It states what a user needs before downloading 8 GB: the backbone and its revision, the heads
and the one that acts, the embodiments as the prompt names them with their layout slots, loss
and mixture weights, the training recipe, the datasets, a LoRA adapter's settings, and whether
the checkpoint is a pre-training backbone or a policy for one robot.
"""

from __future__ import annotations

from pathlib import Path

from huggingface_hub import ModelCard, ModelCardData
from huggingface_hub.errors import HFValidationError
from huggingface_hub.utils import validate_repo_id

from lerobot_vlact.embodiments import SLOT_NAMES

from .heads.registry import FLOW_HEADS


def hub_base_model(name_or_path: str) -> str | None:
    """The backbone's Hub id, or None when it is a local folder (or anything the Hub cannot name)."""
    if Path(name_or_path).expanduser().exists():
        return None
    try:
        validate_repo_id(name_or_path)
    except HFValidationError:
        return None
    return name_or_path


def checkpoint_kind(config, acting: str) -> str:
    if config.mixture_embodiments or config.caption_data or config.freeze_llm_layers or config.freeze_vision_encoder:
        return ("continued pre-training backbone: fine-tune it with `--policy.path` and a fresh head "
                "(`--policy.reset_heads=true`), unfreezing everything")
    return f"policy ready for the `{acting}` embodiment"


def _embodiment_rows(layout) -> list[str]:
    """One row per embodiment of the layout table: its prompt name, slots and loss weight."""
    if not layout.table:
        return []
    rows = ["| embodiment (prompt name) | native dims | layout slots | periodic (absolute joint) slots | loss weight |",
            "|---|---|---|---|---|"]
    for embodiment, weight in zip(layout.table, layout.loss_weights.tolist()):
        slots = ", ".join(f"{s} ({SLOT_NAMES[s]})" for s in embodiment.slots)
        periodic = [s for s, k in zip(embodiment.slots, embodiment.kinds) if k == "joint"]
        rows.append(f"| {embodiment.name} | {len(embodiment.slots)} | {slots} | {periodic or 'none'} | {weight:g} |")
    return rows


def _mixture_rows(sources: list[dict] | None) -> list[str]:
    if not sources:
        return []
    rows = ["", "Mixture weights (per source, as `vlact-build-mixture` was given them):", "",
            "| source | embodiment | mixture weight |", "|---|---|---|"]
    return rows + [f"| {s['name']} | {s['embodiment']} | {s['weight']:g} |" for s in sources]


def _adapter_lines(peft_config) -> list[str]:
    """A PEFT adapter's settings (`peft_config`: PEFT's config of the active adapter, or None)."""
    if peft_config is None:
        return []
    targets = peft_config.target_modules
    targets = sorted(targets) if isinstance(targets, (set, list, tuple)) else targets
    return [
        "## Adapter", "",
        f"This repository holds a {peft_config.peft_type.value} adapter (PEFT), not the full weights: LeRobot "
        f"loads it onto the base checkpoint `{peft_config.base_model_name_or_path}`.", "",
        f"- method: {peft_config.peft_type.value}, r {getattr(peft_config, 'r', 'n/a')}, "
        f"alpha {getattr(peft_config, 'lora_alpha', 'n/a')}",
        f"- target modules: `{targets}`",
        f"- trained in full and saved with the adapter (modules_to_save): {sorted(peft_config.modules_to_save or [])}",
        "",
    ]


def vlact_model_card(config, layout, cfg=None, dataset_repo_id: str | None = None, peft_config=None) -> ModelCard:
    """The card of a policy with this config and `ActionLayout` (the names its prompts carry)."""
    revision = config.vlm_revision or "main (unpinned)"
    heads = ", ".join(config.heads)
    action = ("the 20-dim VLAct layout" if config.uses_layout
              else f"{config.output_features['action'].shape[0]}-dim native actions")
    acting = layout.names[layout.acting_index] if layout.acting_index is not None else None
    if layout.mode == "mixture":
        prompt = f"each sample's own: {', '.join(f'`{n}`' for n in layout.names)}"
    else:
        prompt = f"`{acting}`"
    base_model = hub_base_model(config.vlm_name_or_path)
    backbone = (f"`{base_model}` (Hub)" if base_model
                else f"local folder `{config.vlm_name_or_path}` (not on the Hub)")
    training = []
    if cfg is not None:
        training = [f"- steps {cfg.steps}, batch size {cfg.batch_size}, seed {cfg.seed}"]
    training += [
        f"- chunk size {config.chunk_size} (executing {config.n_action_steps} per chunk), dtype {config.dtype}",
        f"- frozen: vision encoder {config.freeze_vision_encoder}, lower LLM layers {config.freeze_llm_layers}",
        f"- learning rates: heads {config.optimizer_lr}, backbone {config.optimizer_lr_backbone}",
        f"- caption co-training: {config.caption_data or 'none'}"
        + (f" (weight {config.setting('caption_loss_weight')})" if config.caption_data else ""),
        f"- wrap-aware loss on absolute joints: {config.wrap_loss}",
    ]
    datasets = [dataset_repo_id] if dataset_repo_id else []
    tags = set(config.tags or []) | {"robotics", "lerobot", "vlact"}
    if peft_config is not None:
        tags |= {"peft", peft_config.peft_type.value.lower()}
    card_data = ModelCardData(
        license=config.license or "apache-2.0", library_name="lerobot", pipeline_tag="robotics",
        tags=sorted(tags), model_name="vlact", datasets=datasets or None, base_model=base_model,
    )
    repo = config.repo_id or "<this repo>"
    lines = [
        f"# VLAct: {repo}", "",
        f"**What it is:** {checkpoint_kind(config, acting)}.", "",
        f"- backbone: {backbone} at revision `{revision}`",
        f"- heads: {heads}; acting head: `{config.active_inference_head}`"
        + (f" ({config.flow_steps} Euler steps)" if config.active_inference_head in FLOW_HEADS else ""),
        f"- predicts {action}; embodiment in the prompt: {prompt}",
        f"- datasets: {', '.join(datasets) or 'unknown'}", "",
        "## Embodiments and layout slots", "",
        *(_embodiment_rows(layout) or ["Native action space (no layout)."]),
        *_mixture_rows(config.mixture_sources), "",
        "## Training recipe", "", *training, "",
        *_adapter_lines(peft_config),
        "## Use", "",
        "```bash",
        "pip install lerobot_policy_vlact",
        f"lerobot-eval --policy.path={repo} --env.type=<env> ...",
        f"lerobot-train --policy.path={repo} --dataset.repo_id=<your data> ...",
        "```",
    ]
    return ModelCard(f"---\n{card_data.to_yaml()}\n---\n\n" + "\n".join(lines) + "\n")
