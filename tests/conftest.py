"""Shared fixtures: a tiny random Qwen3-VL written to disk once per test session."""

from __future__ import annotations

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("HF_DATASETS_OFFLINE", "1")
os.environ.setdefault("MUJOCO_GL", "egl")

import pytest

from lerobot_vlact.tools.tiny_backbone import make_tiny_backbone


@pytest.fixture(scope="session")
def tiny_vlm(tmp_path_factory) -> str:
    return str(make_tiny_backbone(tmp_path_factory.mktemp("tiny_vlm")))
