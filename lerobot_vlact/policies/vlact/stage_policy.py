"""Stage policy: what a checkpoint's config.json hands to the run started from it (`--policy.path`).

A checkpoint is a starting point for the paper's fine-tuning stage, which unfreezes everything and
drops the caption stream. So config.json holds `FINE_TUNING_DEFAULTS` in those fields and the
writing run's own values under `trained_with`. A mixture checkpoint also hands the fine-tuning
action space of the paper ("we discard the pre-training heads ... attach a freshly initialized
task-specific action head") and of the authors' fine-tuning runs: the next dataset's own action
dims (`action_layout` false), normalised by LeRobot's normaliser from that dataset's statistics
(ACTION: MEAN_STD), and no robot name (the next dataset's robot_type names it). Its table stays,
so `--policy.action_layout=true` fine-tunes in the 20-dim layout instead. `--resume` reads
train_config.json, which keeps the run's own settings. A run started from the checkpoint logs each
setting it does not inherit (`report_inherited`); each can be set again on the command line. A run
that leaves the checkpoint's action space (layout or native) starts fresh heads.
"""

from __future__ import annotations

import dataclasses

from lerobot.configs.types import NormalizationMode
from lerobot.utils.constants import ACTION

FINE_TUNING_DEFAULTS = {"freeze_vision_encoder": False, "freeze_llm_layers": 0.0, "caption_data": None,
                        "caption_image_root": None, "embodiment_loss_weights": {}}
NATIVE_ACTION_NORMALISATION = NormalizationMode.MEAN_STD  # LeRobot's normaliser, the dataset's statistics


def action_space_record(config) -> dict:
    """How the writing run predicted: in the layout or not, the ACTION normalisation, the width."""
    record = {"action_layout": config.uses_layout,
              "action_normalisation": config.normalization_mapping.get("ACTION", NormalizationMode.IDENTITY).value}
    if ACTION in config.output_features:
        record["action_dim"] = config.action_dim
    return record


def checkpoint_config(config):
    """The config as a checkpoint's config.json holds it (a copy; `config` is left as it is)."""
    record = {key: getattr(config, key) for key in FINE_TUNING_DEFAULTS} | action_space_record(config)
    saved = dataclasses.replace(config, **FINE_TUNING_DEFAULTS, trained_with=record)
    if config.mixture_embodiments:  # a mixture's robot_type names no robot; the next dataset's will
        saved = dataclasses.replace(saved, embodiment=None, action_layout=False, embodiment_spec=None)
        # After `replace` (whose __post_init__ sees the table and keeps the layout's IDENTITY): what a
        # run that leaves the table behind normalises its native actions with.
        saved.normalization_mapping = {**saved.normalization_mapping, "ACTION": NATIVE_ACTION_NORMALISATION}
    return saved


def report_inherited(config) -> list[str]:
    """The pre-training settings a run started from this checkpoint changes (then forgets the record).
    Called once the dataset is adopted (the action space is settled); leaving the checkpoint's action
    space sets `reset_heads`."""
    record, config.trained_with = config.trained_with, None
    if not record or config.pretrained_path is None:
        return []
    changes = []
    for key, default in FINE_TUNING_DEFAULTS.items():
        before, now = record.get(key, default), getattr(config, key)
        if before != now:
            how = "the fine-tuning default" if now == default else "set for this run"
            changes.append(f"{key}: {before!r} in the checkpoint's run -> {now!r} ({how}; set --policy.{key} to change)")
    return changes + _action_space_changes(config, record)


def _action_space_changes(config, record: dict) -> list[str]:
    """The log lines of a run whose action space differs from its checkpoint's (a record written before
    these keys existed gives none). Leaving the layout for native dims, or the reverse, starts fresh
    heads: the checkpoint's predict other quantities. A native width change alone stays an error at
    load time (another robot, or the wrong dataset: --policy.reset_heads=true says which)."""
    changes = []
    layout_before, layout_now = record.get("action_layout"), config.uses_layout
    if layout_before is not None and layout_before != layout_now:
        how = "set for this run" if layout_now else "the fine-tuning default: the dataset's own action dims"
        changes.append(f"action_layout: {layout_before!r} in the checkpoint's run -> {layout_now!r} ({how}; set "
                       "--policy.action_layout to change)")
        width = config.action_dim if ACTION in config.output_features else None
        changes.append(f"heads: the checkpoint's predict {_action_space(layout_before, record.get('action_dim'))}, "
                       f"this run's {_action_space(layout_now, width)}: they start fresh (as with "
                       "--policy.reset_heads=true; the backbone is kept)")
        config.reset_heads = True
    before = record.get("action_normalisation")
    now = config.normalization_mapping.get("ACTION", NormalizationMode.IDENTITY).value
    if before is not None and before != now:
        how = "the layout scales actions itself" if layout_now else "LeRobot's normaliser with the dataset's statistics"
        changes.append(f"normalization_mapping['ACTION']: {before!r} in the checkpoint's run -> {now!r} ({how}; set "
                       "--policy.normalization_mapping to change)")
    return changes


def _action_space(layout: bool, width: int | None) -> str:
    return "the 20-dim layout" if layout else f"{width} native action dims"
