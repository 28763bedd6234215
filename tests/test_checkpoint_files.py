"""Checkpoints are self-contained: tokenizer, chat template and image processor travel in backbone_files/.

The run trains from a backbone folder typed relative to its working directory (as scripts/demo.sh
does); its checkpoint must then load anywhere, after that folder is gone.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from factories import ENV, make_batch, make_config, run, train_command
from safetensors.torch import load_file
from transformers import AutoTokenizer

from lerobot_vlact import VLActPolicy
from lerobot_vlact.policies.vlact.backbone import ACTION_QUERY_TOKEN
from lerobot_vlact.policies.vlact.backbone_files import BACKBONE_FILES

ACTIONS = """
import sys, torch
from factories import make_batch
from lerobot.policies.factory import make_pre_post_processors
from safetensors.torch import save_file
from lerobot_vlact import VLActPolicy

policy = VLActPolicy.from_pretrained(sys.argv[1])
pre, post = make_pre_post_processors(policy.config, pretrained_path=sys.argv[1])
save_file({"actions": post(policy.predict_action_chunk(pre(make_batch(batch_size=2, with_action=False))))}, sys.argv[2])
"""


def chunk_actions(checkpoint: Path) -> torch.Tensor:
    """The same computation as ACTIONS, in this process."""
    from lerobot.policies.factory import make_pre_post_processors

    policy = VLActPolicy.from_pretrained(checkpoint)
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(checkpoint))
    return post(policy.predict_action_chunk(pre(make_batch(batch_size=2, with_action=False))))


@pytest.fixture(scope="module")
def trained(tiny_vlm, libero_demo, tmp_path_factory) -> dict:
    """A lerobot-train run from `my_backbone/`, a folder named relative to the run's working directory."""
    work = tmp_path_factory.mktemp("work")
    shutil.copytree(tiny_vlm, work / "my_backbone")
    run(train_command("my_backbone", libero_demo, "run", steps=1, image=64), cwd=work)
    checkpoint = work / "run" / "checkpoints" / "last" / "pretrained_model"
    cwd = os.getcwd()
    os.chdir(work)  # where the run's relative backbone path still resolves: the reference
    try:
        reference = chunk_actions(checkpoint)
    finally:
        os.chdir(cwd)
    return {"work": work, "checkpoint": checkpoint.resolve(), "reference": reference, "vlm": tiny_vlm}


@pytest.mark.subprocess
@pytest.mark.libero
def test_checkpoint_holds_tokenizer_chat_template_and_image_processor(trained):
    checkpoint = trained["checkpoint"]
    assert json.loads((checkpoint / "config.json").read_text())["vlm_name_or_path"] == "my_backbone"  # as typed
    files = checkpoint / BACKBONE_FILES
    assert sorted(p.name for p in files.iterdir()) == ["preprocessor_config.json", "tokenizer.json",
                                                       "tokenizer_config.json"]
    source = AutoTokenizer.from_pretrained(trained["vlm"])
    stored = AutoTokenizer.from_pretrained(files)
    assert stored.convert_tokens_to_ids(ACTION_QUERY_TOKEN) == len(source)  # VLAct's token, after the base ones
    assert json.loads((files / "tokenizer_config.json").read_text())["chat_template"] == source.chat_template
    text = "<|im_start|>user\nput the bowl on the plate<|im_end|>"
    assert stored(text)["input_ids"] == source(text)["input_ids"]
    image = json.loads((files / "preprocessor_config.json").read_text())
    base = json.loads((Path(trained["vlm"]) / "processor_config.json").read_text())["image_processor"]
    assert image == base  # every setting, as the backbone folder's processor has it


@pytest.mark.subprocess
@pytest.mark.libero
def test_reload_from_another_working_directory(trained, tmp_path):
    out = tmp_path / "actions.safetensors"
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = {**ENV, "PYTHONPATH": os.pathsep.join([str(Path(__file__).parent), ENV.get("PYTHONPATH", "")])}
    result = subprocess.run([sys.executable, "-c", ACTIONS, str(trained["checkpoint"]), str(out)], cwd=elsewhere,
                            env=env, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-4000:]
    assert torch.equal(load_file(str(out))["actions"], trained["reference"])


@pytest.mark.subprocess
@pytest.mark.libero
def test_reload_after_backbone_deleted_and_checkpoint_moved(trained, tmp_path, monkeypatch):
    shutil.rmtree(trained["work"] / "my_backbone")
    copy = tmp_path / "copy"
    shutil.copytree(trained["checkpoint"], copy)
    moved = tmp_path / "robot_computer" / "policy"
    moved.parent.mkdir()
    shutil.move(copy, moved)
    monkeypatch.chdir(tmp_path)
    assert torch.equal(chunk_actions(moved), trained["reference"])


def test_checkpoint_without_backbone_files_reads_vlm_with_a_warning(tiny_vlm, tmp_path, caplog):
    VLActPolicy(make_config(tiny_vlm)).save_pretrained(tmp_path / "old")
    shutil.rmtree(tmp_path / "old" / BACKBONE_FILES)  # as saved before VLAct stored them
    with caplog.at_level(logging.WARNING):
        policy = VLActPolicy.from_pretrained(tmp_path / "old")
    assert f"has no {BACKBONE_FILES}/" in caplog.text and f"vlm_name_or_path={tiny_vlm}" in caplog.text
    assert policy.backbone.tokenizer.convert_tokens_to_ids(ACTION_QUERY_TOKEN) == policy.backbone.action_query_id


def test_incomplete_backbone_files_are_an_error(tiny_vlm, tmp_path):
    VLActPolicy(make_config(tiny_vlm)).save_pretrained(tmp_path / "ckpt")
    (tmp_path / "ckpt" / BACKBONE_FILES / "tokenizer.json").unlink()
    with pytest.raises(FileNotFoundError, match=rf"{BACKBONE_FILES}: expected .*, missing \['tokenizer.json'\]"):
        VLActPolicy.from_pretrained(tmp_path / "ckpt")
