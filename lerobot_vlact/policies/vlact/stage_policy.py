"""Stage policy: what a checkpoint's config.json hands to the run started from it (`--policy.path`).

A checkpoint is a starting point for the paper's fine-tuning stage, which unfreezes everything and
drops the caption stream. So config.json holds `FINE_TUNING_DEFAULTS` in those fields and the
writing run's own values under `trained_with`; a mixture checkpoint also drops its robot name (the
next dataset's robot_type names the robot) and keeps the layout on. `--resume` reads
train_config.json, which keeps the run's own settings. A run started from the checkpoint logs each
setting it does not inherit (`report_inherited`); each can be set again on the command line.
"""

from __future__ import annotations

import dataclasses

FINE_TUNING_DEFAULTS = {"freeze_vision_encoder": False, "freeze_llm_layers": 0.0, "caption_data": None,
                        "caption_image_root": None, "embodiment_loss_weights": {}}


def checkpoint_config(config):
    """The config as a checkpoint's config.json holds it (a copy; `config` is left as it is)."""
    record = {key: getattr(config, key) for key in FINE_TUNING_DEFAULTS}
    saved = dataclasses.replace(config, **FINE_TUNING_DEFAULTS, trained_with=record)
    if config.mixture_embodiments:  # a mixture's robot_type names no robot; the next dataset's will
        saved = dataclasses.replace(saved, embodiment=None, action_layout=True, embodiment_spec=None)
    return saved


def report_inherited(config) -> list[str]:
    """The pre-training settings a run started from this checkpoint changes (then forgets the record)."""
    record, config.trained_with = config.trained_with, None
    if not record or config.pretrained_path is None:
        return []
    changes = []
    for key, default in FINE_TUNING_DEFAULTS.items():
        before, now = record.get(key, default), getattr(config, key)
        if before != now:
            how = "the fine-tuning default" if now == default else "set for this run"
            changes.append(f"{key}: {before!r} in the checkpoint's run -> {now!r} ({how}; set --policy.{key} to change)")
    return changes
