"""vlact-make-tiny-backbone never writes into a folder that holds something, unless --overwrite."""

from __future__ import annotations

import os
import subprocess

import pytest
from factories import BIN, ENV, folder_digest

from lerobot_vlact.testing import tiny_backbone
from lerobot_vlact.testing.tiny_backbone import make_tiny_backbone


@pytest.fixture()
def user_model(tmp_path):
    """A folder holding someone's model (here: another tiny backbone, seed 1, plus a file of theirs)."""
    folder = make_tiny_backbone(tmp_path / "model", seed=1)
    (folder / "notes.md").write_text("my fine-tuned backbone\n")
    return folder


@pytest.mark.subprocess
def test_existing_folder_is_left_bit_identical_without_overwrite(user_model):
    before = folder_digest(user_model)
    result = subprocess.run([str(BIN / "vlact-make-tiny-backbone"), str(user_model)], env=ENV,
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 2
    assert f"{user_model}: expected a new or empty folder, found one holding " in result.stderr
    assert "notes.md" in result.stderr and "pass --overwrite to replace it" in result.stderr
    assert folder_digest(user_model) == before


def test_overwrite_replaces_the_folder_whole(user_model, tmp_path):
    make_tiny_backbone(user_model, overwrite=True)
    fresh = make_tiny_backbone(tmp_path / "fresh")
    assert folder_digest(user_model) == folder_digest(fresh)  # no file of the old model is left
    assert sorted(os.listdir(tmp_path)) == ["fresh", "model"]


def test_a_failed_overwrite_leaves_the_old_folder_as_it_was(user_model, tmp_path, monkeypatch):
    before = folder_digest(user_model)

    def broken(tokenizer):
        raise OSError("disk full")

    monkeypatch.setattr(tiny_backbone, "make_processor", broken)  # fails after the weights are written
    with pytest.raises(OSError, match="disk full"):
        make_tiny_backbone(user_model, overwrite=True)
    assert folder_digest(user_model) == before
    assert sorted(os.listdir(tmp_path)) == ["model"]  # the staging folder is gone too
