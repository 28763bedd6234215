"""Input steps: check camera images before any work is done, and resize them.

Both act on every `observation.image*` key present, so a saved pipeline never pins camera names
(LeRobot keeps a checkpoint's input features, renames cameras with --rename_map, and overrides
only its stock steps); the policy reports a camera it needs that is missing.
`VLActCheckInputsStep` runs before the normalizer (so a wrong image is reported in plain words); `VLActResizeImagesStep` runs after the device step, so the
resize happens on the accelerator.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
import torch.nn.functional as F
from lerobot.configs.types import PipelineFeatureType, PolicyFeature
from lerobot.lerobot_types import TransitionKey
from lerobot.processor import ObservationProcessorStep, ProcessorStep, ProcessorStepRegistry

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


@dataclass
@ProcessorStepRegistry.register(name="vlact_resize_images_processor")
class VLActResizeImagesStep(ObservationProcessorStep):
    """Resize each camera image to `image_size` (height, width) with antialiased bilinear filtering."""

    image_size: tuple[int, int] = (224, 224)

    def observation(self, observation):
        size = tuple(self.image_size)
        for key in [k for k in observation if k.startswith(IMAGE_PREFIX)]:
            image = observation[key]
            if tuple(image.shape[-2:]) != size:
                batched = image if image.ndim == 4 else image.unsqueeze(0)
                resized = F.interpolate(batched, size=size, mode="bilinear", antialias=True, align_corners=False)
                observation[key] = resized if image.ndim == 4 else resized.squeeze(0)
        return observation

    def get_config(self) -> dict[str, Any]:
        return {"image_size": list(self.image_size)}

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        return features
