"""`make_vlact_pre_post_processors`: LeRobot's stock steps around VLAct's own.

pre:  rename -> batch dim -> check inputs -> prompt -> [layout] -> normalize -> device -> resize images
post: [layout -> native] -> unnormalize -> cpu
[layout]: a mixture dataset's step, or native -> 20-dim layout for `--policy.action_layout`.
The stock steps keep their registered names, so LeRobot's overrides (rename map, device,
stats) reach them when a checkpoint is loaded.
"""

from __future__ import annotations

from typing import Any

import torch
from lerobot.configs.types import NormalizationMode
from lerobot.processor import make_default_policy_processor_steps, make_policy_processor_pipelines

from lerobot_vlact.embodiments import get_embodiment
from lerobot_vlact.processors.inputs import VLActCheckInputsStep, VLActResizeImagesStep
from lerobot_vlact.processors.layout import (
    VLActLayoutToNativeStep,
    VLActMixtureStep,
    VLActNativeToLayoutStep,
    embodiment_spec,
)
from lerobot_vlact.processors.prompt import VLActPromptStep

from .configuration_vlact import VLActConfig

REQUIRED_STATS = {
    NormalizationMode.MEAN_STD: ("mean", "std"),
    NormalizationMode.MIN_MAX: ("min", "max"),
    NormalizationMode.QUANTILES: ("q01", "q99"),
    NormalizationMode.QUANTILE10: ("q10", "q90"),
}


def resolve_embodiment(config: VLActConfig, dataset_meta: Any | None) -> str:
    """The robot name for the prompt: the config's, else the dataset's `robot_type`."""
    config.fill_embodiment(dataset_meta)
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
    dataset_meta: Any | None = None,
):
    check_stats(config, dataset_stats)
    embodiment = resolve_embodiment(config, dataset_meta)
    steps = make_default_policy_processor_steps(config, dataset_stats)
    layout_in, layout_out = [], []
    if config.mixture_embodiments:
        layout_in = [VLActMixtureStep(embodiments=list(config.mixture_embodiments))]
        names = [e["name"] for e in config.mixture_embodiments]
        if embodiment in names:  # a mixture policy can still act for one of its embodiments
            layout_out = [VLActLayoutToNativeStep(embodiment=config.mixture_embodiments[names.index(embodiment)])]
    elif config.action_layout:
        spec = embodiment_spec(get_embodiment(embodiment))
        native_dim = config.output_features["action"].shape[0]
        if native_dim != len(spec["slots"]):
            raise ValueError(
                f"--policy.embodiment={embodiment}: expected {len(spec['slots'])}-dim actions, "
                f"the dataset's 'action' has {native_dim}"
            )
        layout_in = [VLActNativeToLayoutStep(embodiment=spec)]
        layout_out = [VLActLayoutToNativeStep(embodiment=spec)]
    pre = [
        steps.rename_observations,
        steps.add_batch_dim,
        VLActCheckInputsStep(),
        VLActPromptStep(embodiment=embodiment),
        *layout_in,
        steps.normalize,
        steps.to_device,
        VLActResizeImagesStep(image_size=tuple(config.image_size)),
    ]
    post = [*layout_out, steps.unnormalize, steps.to_cpu]
    return make_policy_processor_pipelines(input_steps=pre, output_steps=post)
