"""`--policy.recipe=authors` against the authors' launchers, field by field, each value with its
source (policies/vlact/authors_launcher.py): configs/pretrain_qwen3vl4b.yaml against their
pre-training script, the default config (nothing else set: a fine-tuning run) against their
RoboTwin OFT fine-tuning script. The fields where they differ are pinned, each with its reason."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from lerobot_vlact.policies.vlact.authors_launcher import (DIFFERENCES, NOT_EXPRESSIBLE, PRETRAIN, ROBOTWIN_OFT,
                                                           launcher_value)
from lerobot_vlact.policies.vlact.configuration_vlact import VLActConfig

PRETRAIN_YAML = Path(__file__).resolve().parents[1] / "lerobot_vlact" / "configs" / "pretrain_qwen3vl4b.yaml"


def pretraining_config() -> VLActConfig:
    """The policy section of configs/pretrain_qwen3vl4b.yaml, as lerobot-train would parse it."""
    fields = dict(yaml.safe_load(PRETRAIN_YAML.read_text())["policy"])
    assert fields.pop("type") == "vlact"
    for name in ("image_size", "optimizer_betas"):
        fields[name] = tuple(fields[name])
    return VLActConfig(**fields)


def comparable(value):
    return list(value) if isinstance(value, tuple) else value


def differing(config: VLActConfig, launcher: dict) -> dict[str, tuple]:
    return {name: (launcher_value(config, name), wanted.value) for name, wanted in launcher.items()
            if comparable(launcher_value(config, name)) != comparable(wanted.value)}


@pytest.mark.parametrize("stage, build, launcher", [("pretrain", pretraining_config, PRETRAIN),
                                                    ("finetune", VLActConfig, ROBOTWIN_OFT)])
def test_recipe_authors_resolves_to_the_authors_launcher_field_by_field(stage, build, launcher):
    config = build()
    assert config.recipe == "authors"
    assert all(setting.source for setting in launcher.values())
    found = differing(config, launcher)
    assert set(found) == set(DIFFERENCES[stage]), found
    assert all(reason for reason in DIFFERENCES[stage].values())


def test_every_launcher_field_is_a_field_of_the_plugin():
    names = set(VLActConfig.__dataclass_fields__)
    assert set(PRETRAIN) <= names and set(ROBOTWIN_OFT) <= names
    assert len(NOT_EXPRESSIBLE) >= 3  # the OFT block, the query placement, the prompt


def test_a_changed_value_is_caught():
    """The comparison is live: moving one of the YAML's values shows up as a difference."""
    config = pretraining_config()
    config.freeze_llm_layers = 0.25
    assert differing(config, PRETRAIN)["freeze_llm_layers"] == (0.25, 0.5)
