"""Importing a checkpoint in the authors' released layout, then fine-tuning from it."""

from __future__ import annotations

import json

import pytest
import torch
from factories import BIN, run
from safetensors.torch import load_file
from transformers import Qwen3VLForConditionalGeneration

from lerobot_vlact.tools.import_starvla import import_starvla

EXTRA_ACTION_TOKENS = 2048


@pytest.fixture()
def starvla_checkpoint(tiny_vlm, tmp_path):
    torch.manual_seed(5)
    model = Qwen3VLForConditionalGeneration.from_pretrained(tiny_vlm)
    model.resize_token_embeddings(model.config.text_config.vocab_size + EXTRA_ACTION_TOKENS)
    for p in model.parameters():
        p.data.normal_(0, 0.02)  # "trained" weights, different from the tiny backbone's
    state = {f"qwen_vl_interface.model.{k}": v.clone() for k, v in model.state_dict().items()}
    state["action_model.net.0.weight"] = torch.randn(32, 64)
    state["action_model.net.0.bias"] = torch.randn(32)
    folder = tmp_path / "starvla"
    folder.mkdir()
    torch.save(state, folder / "pytorch_model.pt")
    (folder / "config.yaml").write_text(f"framework:\n  qwenvl:\n    base_vlm: {tiny_vlm}\n")
    (folder / "dataset_statistics.json").write_text(json.dumps({"franka": {"action": {"mean": [0.0] * 7}}}))
    return folder / "pytorch_model.pt", state


def test_import_keeps_the_backbone_exactly_and_lists_unmapped_keys(starvla_checkpoint, tmp_path, tiny_vlm, libero_demo):
    checkpoint, state = starvla_checkpoint
    out = tmp_path / "imported"
    log = run([str(BIN / "vlact-import-starvla"), str(checkpoint), str(out)])
    assert "action_model.net.0.weight" in log and "action_model.net.0.bias" in log
    report = json.loads((out / "import_report.json").read_text())
    assert report["unmapped"] == ["action_model.net.0.bias", "action_model.net.0.weight"]
    imported = load_file(str(out / "model.safetensors"))
    for key, value in state.items():
        if key.startswith("qwen_vl_interface.model.") and key != "qwen_vl_interface.model.lm_head.weight":
            assert torch.equal(imported["backbone.vlm." + key[len("qwen_vl_interface.model."):]], value), key
    assert json.loads((out / "config.json").read_text())["vlm_config"]["text_config"]["vocab_size"] == 1280 + 2048

    tuned = tmp_path / "tuned"
    log = run([str(BIN / "lerobot-train"), f"--policy.path={out}", "--policy.device=cpu", "--policy.dtype=float32",
               "--policy.chunk_size=4", "--policy.n_action_steps=4", "--policy.oft_hidden_dim=64",
               "--policy.image_size=[64,64]", "--policy.push_to_hub=false", "--dataset.repo_id=local/libero_demo",
               f"--dataset.root={libero_demo}", f"--output_dir={tuned}", "--steps=1", "--batch_size=2",
               "--num_workers=0", "--save_freq=1", "--wandb.enable=false"])
    assert "reset_heads: freshly initialised" in log


def test_checkpoint_without_backbone_keys_is_refused(tmp_path, tiny_vlm):
    torch.save({"action_model.w": torch.zeros(2)}, tmp_path / "bad.pt")
    with pytest.raises(ValueError, match=r"bad.pt: expected backbone keys under 'qwen_vl_interface.model.', found none"):
        import_starvla(tmp_path / "bad.pt", tmp_path / "out", vlm=tiny_vlm)
