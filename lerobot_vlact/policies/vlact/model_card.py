"""The README.md that `lerobot-train --policy.push_to_hub=true` uploads with a VLAct checkpoint.

It states what a user needs before downloading 8 GB: the backbone and its revision, the heads
and the one that acts, the embodiments and their layout slots, the training recipe, the
datasets, and whether the checkpoint is a pre-training backbone or a policy for one robot.
"""

from __future__ import annotations

from huggingface_hub import ModelCard, ModelCardData

from lerobot_vlact.embodiments import SLOT_NAMES, get_embodiment

from .heads.registry import HEAD_CLASSES


def checkpoint_kind(config) -> str:
    if config.mixture_embodiments or config.caption_data or config.freeze_llm_layers or config.freeze_vision_encoder:
        return ("continued pre-training backbone: fine-tune it with `--policy.path` and a fresh head "
                "(`--policy.reset_heads=true`), unfreezing everything")
    return f"policy ready for the `{_prompt_name(config)}` embodiment"


def _prompt_name(config) -> str | None:
    """A layout robot's canonical name (config.embodiment may be an alias); else the config's."""
    if config.action_layout and config.embodiment_spec and not config.mixture_embodiments:
        return config.embodiment_spec["name"]
    return config.embodiment


def _embodiment_rows(config) -> list[str]:
    if config.mixture_embodiments:
        specs = config.mixture_embodiments
    elif config.action_layout and config.embodiment_spec:
        specs = [config.embodiment_spec]
    elif config.action_layout and config.embodiment:
        specs = [get_embodiment(config.embodiment).spec()]
    else:
        return []
    rows = ["| embodiment | native dims | layout slots | periodic (absolute joint) slots |", "|---|---|---|---|"]
    for spec in specs:
        slots = ", ".join(f"{s} ({SLOT_NAMES[s]})" for s in spec["slots"])
        periodic = [s for s, k in zip(spec["slots"], spec["kinds"]) if k == "joint"]
        rows.append(f"| {spec['name']} | {len(spec['slots'])} | {slots} | {periodic or 'none'} |")
    return rows


def vlact_model_card(config, cfg=None, dataset_repo_id: str | None = None) -> ModelCard:
    revision = config.vlm_revision or "main (unpinned)"
    heads = ", ".join(config.heads)
    action = ("the 20-dim VLAct layout" if config.uses_layout
              else f"{config.output_features['action'].shape[0]}-dim native actions")
    training = []
    if cfg is not None:
        training = [f"- steps {cfg.steps}, batch size {cfg.batch_size}, seed {cfg.seed}"]
    training += [
        f"- chunk size {config.chunk_size} (executing {config.n_action_steps} per chunk), dtype {config.dtype}",
        f"- frozen: vision encoder {config.freeze_vision_encoder}, lower LLM layers {config.freeze_llm_layers}",
        f"- learning rates: heads {config.optimizer_lr}, backbone {config.optimizer_lr_backbone}",
        f"- caption co-training: {config.caption_data or 'none'}"
        + (f" (weight {config.caption_loss_weight})" if config.caption_data else ""),
        f"- wrap-aware loss on absolute joints: {config.wrap_loss}",
    ]
    datasets = [dataset_repo_id] if dataset_repo_id else []
    card_data = ModelCardData(
        license=config.license or "apache-2.0", library_name="lerobot", pipeline_tag="robotics",
        tags=sorted(set(config.tags or []) | {"robotics", "lerobot", "vlact"}), model_name="vlact",
        datasets=datasets or None, base_model=config.vlm_name_or_path,
    )
    repo = config.repo_id or "<this repo>"
    lines = [
        f"# VLAct: {repo}", "",
        f"**What it is:** {checkpoint_kind(config)}.", "",
        f"- backbone: `{config.vlm_name_or_path}` at revision `{revision}`",
        f"- heads: {heads}; acting head: `{config.active_inference_head}`"
        + (f" ({config.flow_steps} Euler steps)" if HEAD_CLASSES[config.active_inference_head].is_flow else ""),
        f"- predicts {action}; embodiment in the prompt: `{_prompt_name(config)}`",
        f"- datasets: {', '.join(datasets) or 'unknown'}", "",
        "## Embodiments and layout slots", "",
        *(_embodiment_rows(config) or ["Native action space (no layout)."]), "",
        "## Training recipe", "", *training, "",
        "## Use", "",
        "```bash",
        "pip install lerobot_policy_vlact",
        f"lerobot-eval --policy.path={repo} --env.type=<env> ...",
        f"lerobot-train --policy.path={repo} --dataset.repo_id=<your data> ...",
        "```",
    ]
    return ModelCard(f"---\n{card_data.to_yaml()}\n---\n\n" + "\n".join(lines) + "\n")
