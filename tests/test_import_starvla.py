"""Importing a checkpoint in the authors' released layout, then fine-tuning from it.

The fixture follows github:starVLA/starVLA (the codebase VLAct builds on; github:starVLA/VLAct has
no snapshot here), not the importer's own tables. Facts used, by file in their repository:
- starVLA/model/framework/VLM4A/QwenOFT.py: the framework holds the VLM wrapper as
  `self.qwen_vl_interface` and the head as `self.action_model`;
- starVLA/model/modules/vlm/QWen3.py: the wrapper keeps `Qwen3VLForConditionalGeneration` as
  `self.model`; starVLA/model/modules/vlm/__init__.py routes a base_vlm whose name holds "Qwen3-VL" to it;
- starVLA/model/modules/action_model/MLP_ActionHeader.py: the OFT head's `MLPResNet` is `self.model`
  (layer_norm1, fc1, mlp_resnet_blocks.<i>.ffn = LayerNorm, Linear, ReLU; layer_norm2, fc2);
- starVLA/training/train_starvla.py: weights go to `<run>/checkpoints/steps_<N>_pytorch_model.pt`
  (torch.save of the state dict) or `steps_<N>_model.safetensors`, config.yaml to `<run>/`;
  starVLA/model/framework/share_tools.py (read_mode_config) reads config.yaml and
  dataset_statistics.json from the checkpoint's grandparent, the run folder;
- config.yaml names the base model in `framework.qwenvl.base_vlm` (QWen3.py reads that key);
- starVLA/model/modules/vlm/tools/add_qwen_special_tokens/: "-Action" bases add the 2,048 tokens
  `<robot_action_0>` ... `<robot_action_2047>` (fast_tokens.txt) and grow the embeddings by as many rows.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess

import pytest
import torch
from factories import BIN, ENV, folder_digest, run
from safetensors.torch import load_file, save_file
from transformers import AutoTokenizer, Qwen3VLForConditionalGeneration

from lerobot_vlact.policies.vlact.backbone import ACTION_QUERY_TOKEN
from lerobot_vlact.tools.import_starvla import import_starvla

FAST_TOKENS = [f"<robot_action_{i}>" for i in range(2048)]


def oft_head_state(hidden: int, action_dim: int) -> dict[str, torch.Tensor]:
    """`action_model.*` keys of their OFT head (L1RegressionActionHead -> MLPResNet with 2 blocks)."""
    state = {"action_model.model.layer_norm1.weight": torch.ones(hidden), "action_model.model.layer_norm1.bias": torch.zeros(hidden),
             "action_model.model.fc1.weight": torch.randn(hidden, hidden), "action_model.model.fc1.bias": torch.randn(hidden)}
    for i in range(2):
        block = f"action_model.model.mlp_resnet_blocks.{i}.ffn"
        state.update({f"{block}.0.weight": torch.ones(hidden), f"{block}.0.bias": torch.zeros(hidden),
                      f"{block}.1.weight": torch.randn(hidden, hidden), f"{block}.1.bias": torch.randn(hidden)})
    state.update({"action_model.model.layer_norm2.weight": torch.ones(hidden), "action_model.model.layer_norm2.bias": torch.zeros(hidden),
                  "action_model.model.fc2.weight": torch.randn(action_dim, hidden), "action_model.model.fc2.bias": torch.randn(action_dim)})
    return state


@pytest.fixture(scope="module")
def action_base(tiny_vlm, tmp_path_factory):
    """Their "-Action" base: the tiny Qwen3-VL with the 2,048 FAST tokens and as many new embedding rows."""
    folder = tmp_path_factory.mktemp("Pretrained_models") / "Qwen3-VL-tiny-Instruct-Action"
    shutil.copytree(tiny_vlm, folder)
    tokenizer = AutoTokenizer.from_pretrained(tiny_vlm)
    tokenizer.add_special_tokens({"additional_special_tokens": FAST_TOKENS})
    model = Qwen3VLForConditionalGeneration.from_pretrained(tiny_vlm)
    model.resize_token_embeddings(model.get_input_embeddings().num_embeddings + len(FAST_TOKENS))
    model.save_pretrained(folder)
    tokenizer.save_pretrained(folder)
    return folder


@pytest.fixture(scope="module")
def starvla_run(action_base, tmp_path_factory):
    """A run folder as their trainer leaves it; returns (checkpoint, state dict)."""
    torch.manual_seed(5)
    model = Qwen3VLForConditionalGeneration.from_pretrained(action_base)
    for p in model.parameters():
        p.data.normal_(0, 0.02)  # "trained" weights, different from the base's
    state = {f"qwen_vl_interface.model.{k}": v for k, v in model.state_dict().items()}
    state.update(oft_head_state(model.config.text_config.hidden_size, 7))
    run_dir = tmp_path_factory.mktemp("starvla") / "libero_qwenoft"
    (run_dir / "checkpoints").mkdir(parents=True)
    torch.save(state, run_dir / "checkpoints" / "steps_100_pytorch_model.pt")
    (run_dir / "config.yaml").write_text(
        f"framework:\n  name: QwenOFT\n  qwenvl:\n    base_vlm: {action_base}\n"
        "  action_model:\n    action_dim: 7\n    action_horizon: 8\n"
    )
    (run_dir / "dataset_statistics.json").write_text(json.dumps(
        {"franka": {"action": {"mean": [0.0] * 7, "std": [1.0] * 7}, "num_trajectories": 2, "num_transitions": 40}}
    ))
    return run_dir / "checkpoints" / "steps_100_pytorch_model.pt", state


def backbone_equal(out, state) -> None:
    imported = load_file(str(out / "model.safetensors"))
    backbone = {k: v for k, v in state.items() if k.startswith("qwen_vl_interface.model.")}
    for key, value in backbone.items():
        if key != "qwen_vl_interface.model.lm_head.weight":  # tied to the embeddings, stored once
            assert torch.equal(imported["backbone.vlm." + key[len("qwen_vl_interface.model."):]], value), key
    assert len(imported) == len(backbone) - 1


@pytest.mark.subprocess
@pytest.mark.libero
def test_import_keeps_the_backbone_exactly_and_lists_unmapped_keys(starvla_run, action_base, tmp_path, libero_demo):
    checkpoint, state = starvla_run
    out = tmp_path / "imported"
    log = run([str(BIN / "vlact-import-starvla"), str(checkpoint), str(out)])
    head_keys = sorted(k for k in state if k.startswith("action_model."))
    assert all(key in log for key in head_keys)
    report = json.loads((out / "import_report.json").read_text())
    assert report["unmapped"] == head_keys and report["vlm"] == str(action_base)
    backbone_equal(out, state)
    assert json.loads((out / "config.json").read_text())["vlm_config"]["text_config"]["vocab_size"] == 1280 + 2048
    stats = json.loads((out / "starvla_dataset_statistics.json").read_text())
    assert stats["franka"]["num_transitions"] == 40  # their run folder's file, kept for reference
    base, stored = AutoTokenizer.from_pretrained(action_base), AutoTokenizer.from_pretrained(out / "backbone_files")
    assert stored.convert_tokens_to_ids("<robot_action_2047>") == base.convert_tokens_to_ids("<robot_action_2047>")
    assert stored.convert_tokens_to_ids(ACTION_QUERY_TOKEN) == len(base)  # after their 2,048 tokens: no shared row

    tuned = tmp_path / "tuned"
    log = run([str(BIN / "lerobot-train"), f"--policy.path={out}", "--policy.device=cpu", "--policy.dtype=float32",
               "--policy.chunk_size=4", "--policy.n_action_steps=4", "--policy.oft_hidden_dim=64",
               "--policy.image_size=[64,64]", "--policy.push_to_hub=false", "--dataset.repo_id=local/libero_demo",
               f"--dataset.root={libero_demo}", f"--output_dir={tuned}", "--steps=1", "--batch_size=2",
               "--num_workers=0", "--save_freq=1", "--wandb.enable=false"])
    assert "reset_heads: freshly initialised" in log


def test_safetensors_checkpoint_imports_the_same(starvla_run, tmp_path):
    checkpoint, state = starvla_run
    run_dir = tmp_path / "run_st"
    (run_dir / "checkpoints").mkdir(parents=True)
    shutil.copy(checkpoint.parent.parent / "config.yaml", run_dir / "config.yaml")
    # their save_format: safetensors (safetensors stores tied tensors once each: clone them)
    save_file({k: v.clone() for k, v in state.items()}, str(run_dir / "checkpoints" / "steps_100_model.safetensors"))
    report = import_starvla(run_dir / "checkpoints" / "steps_100_model.safetensors", tmp_path / "out")
    assert report["mapped"] == len([k for k in state if k.startswith("qwen_vl_interface.model.")]) - 1
    backbone_equal(tmp_path / "out", state)


@pytest.mark.subprocess
def test_existing_output_folder_is_left_bit_identical_without_overwrite(starvla_run, tmp_path):
    checkpoint, state = starvla_run
    out = tmp_path / "imported"
    import_starvla(checkpoint, out)
    (out / "train_config.json").write_text("{}")  # what a fine-tuning run leaves beside it
    before = folder_digest(out)
    result = subprocess.run([str(BIN / "vlact-import-starvla"), str(checkpoint), str(out)], env=ENV,
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 2
    assert f"{out}: expected a new or empty folder, found one holding" in result.stderr
    assert "pass --overwrite to replace it" in result.stderr
    assert folder_digest(out) == before

    import_starvla(checkpoint, out, overwrite=True)  # replaced whole: nothing of the old folder is left
    fresh = tmp_path / "fresh"
    import_starvla(checkpoint, fresh)
    assert folder_digest(out) == folder_digest(fresh)
    assert sorted(os.listdir(tmp_path)) == ["fresh", "imported"]  # no staging folder left behind


NOT_A_CHECKPOINT = (r"expected a starVLA checkpoint \(steps_<N>_pytorch_model.pt from torch.save, or a "
                    r"\.safetensors file\) of tensors, found a file torch cannot read as one")


@pytest.mark.subprocess
def test_a_pickled_object_is_named_without_suggesting_weights_only_false(tmp_path):
    """torch's own error for this file recommends weights_only=False (running its code)."""
    bad = tmp_path / "steps_100_pytorch_model.pt"
    torch.save(argparse.Namespace(lr=1e-4), bad)
    result = subprocess.run([str(BIN / "vlact-import-starvla"), str(bad), str(tmp_path / "out")], env=ENV,
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 2
    assert re.search(re.escape(str(bad)) + ": " + NOT_A_CHECKPOINT + r" \(UnpicklingError\)", result.stderr), result.stderr
    assert "weights_only" not in result.stdout + result.stderr and "Traceback" not in result.stderr
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("content", [os.urandom(4096), b"", b"just some text\n"])
def test_a_random_file_is_named_with_what_was_expected(tmp_path, content):
    bad = tmp_path / "pytorch_model.pt"
    bad.write_bytes(content)
    with pytest.raises(ValueError, match=re.escape(str(bad)) + ": " + NOT_A_CHECKPOINT) as error:
        import_starvla(bad, tmp_path / "out")
    assert "weights_only" not in str(error.value) and error.value.__suppress_context__


def test_checkpoint_without_backbone_keys_is_refused(tmp_path, tiny_vlm):
    torch.save({"action_model.w": torch.zeros(2)}, tmp_path / "bad.pt")
    with pytest.raises(ValueError, match=r"bad.pt: expected backbone keys under 'qwen_vl_interface.model.', found none"):
        import_starvla(tmp_path / "bad.pt", tmp_path / "out", vlm=tiny_vlm)


def test_base_vlm_relative_to_their_repository_asks_for_vlm(starvla_run, tmp_path):
    checkpoint, _ = starvla_run
    run_dir = tmp_path / "run"
    (run_dir / "checkpoints").mkdir(parents=True)
    shutil.copy(checkpoint, run_dir / "checkpoints" / checkpoint.name)
    (run_dir / "config.yaml").write_text(
        "framework:\n  qwenvl:\n    base_vlm: ./playground/Pretrained_models/Qwen3-VL-4B-Instruct\n")
    with pytest.raises(FileNotFoundError, match=r"config.yaml: framework.qwenvl.base_vlm is "
                                                r"'./playground/Pretrained_models/Qwen3-VL-4B-Instruct', which is not "
                                                r"a folder here .* name the base Qwen3-VL with --vlm"):
        import_starvla(run_dir / "checkpoints" / checkpoint.name, tmp_path / "out")
