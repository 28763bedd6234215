"""Raw-state step: keeps the un-normalised `observation.state` for the policy's native joint references.

The normalizer that runs next rewrites `observation.state`; a predicted joint angle comes back as
the equivalent angle nearest the robot's current joint state, in the robot's own units (see
docs/layout.md), so this step, placed before the normalizer, hands the raw tensor on as
complementary data (the device step moves it with the batch). A saved pipeline without it (an
older checkpoint's) gives the policy no raw state: it then refers to the training data's range.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from lerobot.configs.types import PipelineFeatureType, PolicyFeature
from lerobot.lerobot_types import TransitionKey
from lerobot.processor import ProcessorStep, ProcessorStepRegistry
from lerobot.utils.constants import OBS_STATE

RAW_STATE_KEY = "vlact_raw_state"


@dataclass
@ProcessorStepRegistry.register(name="vlact_raw_state_processor")
class VLActRawStateStep(ProcessorStep):
    """observation["observation.state"] (B, S) -> complementary_data["vlact_raw_state"], the same
    tensor before normalisation (no copy: the normalizer writes new tensors). No state: no key."""

    def __call__(self, transition):
        state = (transition.get(TransitionKey.OBSERVATION) or {}).get(OBS_STATE)
        if state is None:
            return transition
        transition = transition.copy()
        transition[TransitionKey.COMPLEMENTARY_DATA] = {
            **(transition.get(TransitionKey.COMPLEMENTARY_DATA) or {}), RAW_STATE_KEY: state}
        return transition

    def get_config(self) -> dict[str, Any]:
        return {}

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        return features
