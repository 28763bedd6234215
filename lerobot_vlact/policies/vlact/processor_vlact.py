"""`make_vlact_pre_post_processors`: LeRobot's stock steps around VLAct's own.

pre:  rename -> batch dim -> check images -> prompt -> raw state -> normalize -> device
post: unnormalize -> cpu
(The policy resizes images to its `image_size` on the device and applies the 20-dim action
layout from its config, see `action_layout`: saved steps hold nothing that fine-tuning changes.)
The stock steps keep their registered names, so LeRobot's overrides (rename map, device,
stats) reach them when a checkpoint is loaded.
"""

from __future__ import annotations

import torch
from lerobot.configs.types import NormalizationMode
from lerobot.processor import make_default_policy_processor_steps, make_policy_processor_pipelines

from lerobot_vlact.processors.inputs import VLActCheckInputsStep
from lerobot_vlact.processors.prompt import VLActPromptStep
from lerobot_vlact.processors.raw_state import VLActRawStateStep

from .configuration_vlact import VLActConfig

REQUIRED_STATS = {
    NormalizationMode.MEAN_STD: ("mean", "std"),
    NormalizationMode.MIN_MAX: ("min", "max"),
    NormalizationMode.QUANTILES: ("q01", "q99"),
    NormalizationMode.QUANTILE10: ("q10", "q90"),
}


def check_prompt_name(config: VLActConfig) -> str:
    """The robot name the prompt holds: `--policy.embodiment`, or the dataset's `robot_type` that
    the policy adopted when its training run started (`training_start.adopt_dataset`)."""
    if not config.embodiment:
        raise ValueError(
            "--policy.embodiment: expected a robot name for the prompt, found none "
            "(the dataset has no robot_type either)"
        )
    return config.embodiment


def check_stats(config: VLActConfig, dataset_stats: dict | None) -> None:
    """Every normalised feature must have statistics of its own shape: never a silent pass-through."""
    for key, feature in {**config.input_features, **config.output_features}.items():
        mode = config.normalization_mapping.get(feature.type.value, NormalizationMode.IDENTITY)
        needed = REQUIRED_STATS.get(mode, ())
        found = (dataset_stats or {}).get(key, {})
        missing = [name for name in needed if name not in found]
        if missing:
            raise ValueError(
                f"normalisation stats for '{key}' ({mode.value}): expected {list(needed)}, "
                f"found {sorted(found)}"
            )
        for name in needed:
            shape = tuple(torch.as_tensor(found[name]).shape)
            if shape != tuple(feature.shape):
                raise ValueError(
                    f"normalisation stats '{key}.{name}': expected shape {tuple(feature.shape)} "
                    f"(the policy's feature), found {shape}"
                )


def make_vlact_pre_post_processors(
    config: VLActConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
):
    check_stats(config, dataset_stats)
    check_prompt_name(config)
    steps = make_default_policy_processor_steps(config, dataset_stats)
    pre = [
        steps.rename_observations,
        steps.add_batch_dim,
        VLActCheckInputsStep(),
        VLActPromptStep(),
        VLActRawStateStep(),
        steps.normalize,
        steps.to_device,
    ]
    post = [steps.unnormalize, steps.to_cpu]
    return make_policy_processor_pipelines(input_steps=pre, output_steps=post)
