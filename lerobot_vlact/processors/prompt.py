"""Prompt step: checks each sample's task instruction and hands it to the policy.

The policy writes the final prompt (`format_prompt`) with each sample's embodiment name from its
current config (and, in a mixture, from the frame's embodiment id), so a saved pipeline that is
reused for fine-tuning on another robot never carries a stale robot name.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from lerobot.configs.types import PipelineFeatureType, PolicyFeature
from lerobot.processor import ComplementaryDataProcessorStep, ProcessorStepRegistry

PROMPT_KEY = "vlact_prompt"


def format_prompt(embodiment: str, task: str) -> str:
    return f"Robot: {embodiment}. Task: {task}"


@dataclass
@ProcessorStepRegistry.register(name="vlact_prompt_processor")
class VLActPromptStep(ComplementaryDataProcessorStep):
    """complementary_data["task"] (str or B strings) -> complementary_data["vlact_prompt"] (B
    stripped instructions). String work only, cheap enough to run at every environment step."""

    def complementary_data(self, complementary_data: dict[str, Any]) -> dict[str, Any]:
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
        return complementary_data

    def get_config(self) -> dict[str, Any]:
        return {}

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        return features
