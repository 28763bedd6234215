"""`PreTrainedConfig` fields (LeRobot 0.6.1) that VLAct does not honour: named in the log, never
ignored silently.

Of the base class's fields, `device`, `use_peft`, `input_features`/`output_features`,
`pretrained_path`/`pretrained_revision` and the hub fields (`push_to_hub`, `repo_id`, `private`,
`tags`, `license`) are honoured, and `n_obs_steps` other than 1 is refused by the config. Left:
- `use_amp`: lerobot-train only reads it for policies without a `dtype` field, and the autocast
  lerobot-eval opens with it is overridden by `predict_action_chunk`'s own (from `dtype`).
"""

from __future__ import annotations

import logging

logger = logging.getLogger(__name__)


def unhonoured_flags(config) -> list[str]:
    """One message per base-class flag that is set but has no effect on VLAct."""
    messages = []
    if config.use_amp:
        messages.append(
            f"--policy.use_amp=true has no effect on VLAct: its precision is --policy.dtype (now {config.dtype!r}; "
            "one of bfloat16, float16, float32), which drives lerobot-train's autocast and predict_action_chunk's; "
            "set --policy.dtype=float16 or --policy.dtype=bfloat16 for mixed precision, float32 for none"
        )
    return messages


def warn_unhonoured_flags(config) -> None:
    """Called once per policy built (training start, evaluation, loading), not per config rebuilt."""
    for message in unhonoured_flags(config):
        logger.warning(message)
