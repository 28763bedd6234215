"""Prompt step: the task instruction and the embodiment name become the backbone's text prompt."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from lerobot.configs.types import PipelineFeatureType, PolicyFeature
from lerobot.processor import ComplementaryDataProcessorStep, ProcessorStepRegistry

PROMPT_KEY = "vlact_prompt"


def format_prompt(embodiment: str, task: str) -> str:
    return f"Robot: {embodiment}. Task: {task.strip()}"


@dataclass
@ProcessorStepRegistry.register(name="vlact_prompt_processor")
class VLActPromptStep(ComplementaryDataProcessorStep):
    """complementary_data["task"] (str or B strings) -> complementary_data["vlact_prompt"] (B strings).

    String work only, so it is cheap enough to run at every environment step.
    """

    embodiment: str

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
        complementary_data[PROMPT_KEY] = [format_prompt(self.embodiment, t) for t in tasks]
        return complementary_data

    def get_config(self) -> dict[str, Any]:
        return {"embodiment": self.embodiment}

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        return features
