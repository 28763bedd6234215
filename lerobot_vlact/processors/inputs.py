"""Input step: check camera images before any work is done.

It acts on every `observation.image*` key present, so a saved pipeline never pins camera names
or sizes (LeRobot keeps a checkpoint's saved steps when fine-tuning and overrides only its stock
ones); the policy reports a missing camera and resizes images to its own `image_size` on the
device. It runs before the normalizer, so a wrong image is reported in plain words.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from lerobot.configs.types import PipelineFeatureType, PolicyFeature
from lerobot.lerobot_types import TransitionKey
from lerobot.processor import ProcessorStep, ProcessorStepRegistry

IMAGE_PREFIX = "observation.image"


@dataclass
@ProcessorStepRegistry.register(name="vlact_check_inputs_processor")
class VLActCheckInputsStep(ProcessorStep):
    """Every camera image is a float (B, 3, H, W) or (3, H, W) tensor.

    Camera presence and action dimensions are checked by the policy against its own config,
    which LeRobot keeps current when a checkpoint is fine-tuned (this step's saved JSON is not).
    """

    def __call__(self, transition):
        observation = transition.get(TransitionKey.OBSERVATION) or {}
        for key in [k for k in observation if k.startswith(IMAGE_PREFIX)]:
            image = observation[key]
            if not isinstance(image, torch.Tensor) or not torch.is_floating_point(image):
                kind = image.dtype if isinstance(image, torch.Tensor) else type(image).__name__
                raise TypeError(f"camera '{key}': expected a float image tensor in [0, 1], found {kind}")
            if image.ndim not in (3, 4) or image.shape[-3] != 3:
                raise ValueError(
                    f"camera '{key}': expected shape (B, 3, H, W) or (3, H, W) (channels first, RGB), "
                    f"found {tuple(image.shape)}"
                )
        return transition

    def get_config(self) -> dict[str, Any]:
        return {}

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        return features
