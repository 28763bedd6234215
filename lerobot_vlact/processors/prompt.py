"""Prompt step: checks each sample's task instruction and hands it to the policy.

The policy writes the final prompt (`prompt_text.format_prompt`) with each sample's embodiment name from its
current config (and, in a mixture, from the frame's embodiment index), so a saved pipeline that
is reused for fine-tuning on another robot never carries a stale robot name. The step runs on the
host before the device step, so it also copies a mixture frame's embodiment index and
camera-present flag into plain lists: the policy then names each sample's robot and chooses its
cameras without reading the device.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from lerobot.configs.types import PipelineFeatureType, PolicyFeature
from lerobot.lerobot_types import TransitionKey
from lerobot.processor import ProcessorStep, ProcessorStepRegistry

from lerobot_vlact.data.mixture.format import CAMERAS_PRESENT_COLUMN, EMBODIMENT_COLUMN

PROMPT_KEY = "vlact_prompt"
EMBODIMENT_INDEX_KEY = "vlact_embodiment_index"
CAMERAS_PRESENT_KEY = "vlact_cameras_present"


@dataclass
@ProcessorStepRegistry.register(name="vlact_prompt_processor")
class VLActPromptStep(ProcessorStep):
    """complementary_data["task"] (str or B strings) -> complementary_data["vlact_prompt"] (B
    stripped instructions), and a mixture frame's `observation.vlact_embodiment` -> B ints and
    `observation.vlact_cameras_present` (B, C) -> B lists of C floats.
    String work only, cheap enough to run at every environment step."""

    def __call__(self, transition):
        complementary_data = dict(transition.get(TransitionKey.COMPLEMENTARY_DATA) or {})
        tasks = complementary_data.get("task")
        if tasks is None:
            raise ValueError(
                f"'task': expected a language instruction per sample, found no 'task' key "
                f"(keys: {sorted(complementary_data)})"
            )
        if isinstance(tasks, str):
            tasks = [tasks]
        for i, task in enumerate(tasks):
            if not isinstance(task, str) or not task.strip():
                raise ValueError(f"'task'[{i}]: expected a non-empty instruction string, found {task!r}")
        complementary_data[PROMPT_KEY] = [t.strip() for t in tasks]
        observation = transition.get(TransitionKey.OBSERVATION) or {}
        embodiment = observation.get(EMBODIMENT_COLUMN)
        if embodiment is not None:
            complementary_data[EMBODIMENT_INDEX_KEY] = [int(i) for i in embodiment.reshape(-1).tolist()]
        present = observation.get(CAMERAS_PRESENT_COLUMN)
        if present is not None:
            complementary_data[CAMERAS_PRESENT_KEY] = present.reshape(-1, present.shape[-1]).tolist()
        transition = transition.copy()
        transition[TransitionKey.COMPLEMENTARY_DATA] = complementary_data
        return transition

    def get_config(self) -> dict[str, Any]:
        return {}

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        return features
