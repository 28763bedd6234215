"""Shared fixtures, once per test session: a tiny random Qwen3-VL on disk and a short LIBERO recording."""

from __future__ import annotations

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("HF_DATASETS_OFFLINE", "1")
os.environ.setdefault("MUJOCO_GL", "egl")

from pathlib import Path

import pytest
from factories import BIN, SIZE, run

from lerobot_vlact.testing.tiny_backbone import make_tiny_backbone


@pytest.fixture(scope="session")
def tiny_vlm(tmp_path_factory) -> str:
    return str(make_tiny_backbone(tmp_path_factory.mktemp("tiny_vlm")))


@pytest.fixture(scope="session")
def libero_demo(tmp_path_factory) -> Path:
    """Two short LIBERO episodes recorded with the scripted controller (real simulator)."""
    root = tmp_path_factory.mktemp("data") / "libero_demo"
    run([str(BIN / "vlact-record-libero-demo"), str(root), "--episodes", "2", "--max-steps", "12",
         "--height", str(SIZE), "--width", str(SIZE)])
    return root


# The README recipe test is about a quarter of the suite: started first, so that the workers of
# `scripts/test.sh` (pytest-xdist, one file per worker at a time) finish together.
STARTED_FIRST = ("test_readme.py",)


def pytest_collection_modifyitems(items):
    """A test that runs a console command or a simulator is slow: it leaves the fast tier."""
    for item in items:
        if any(item.get_closest_marker(name) for name in ("subprocess", "libero", "aloha")):
            item.add_marker(pytest.mark.slow)
    items.sort(key=lambda item: item.path.name not in STARTED_FIRST)
