"""The paper's recipe files run with stock `lerobot-train --config_path` (tiny sizes overridden).

Chained as a user would: continued pre-training on a two-robot mixture with captions and frozen
shallow layers, then fine-tuning its backbone with a fresh head on LIBERO (single arm) and on a
bimanual dataset.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from factories import BIN, run
from test_mixture import agilex_actions, make_source, mixture_spec
from test_pretraining import write_llava

from lerobot_vlact.data.mixture import build_mixture

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
TINY = ["--policy.dtype=float32", "--policy.device=cpu", "--policy.oft_hidden_dim=64", "--policy.pi_width=32",
        "--policy.pi_depth=2", "--policy.pi_heads=4", "--policy.pi_mlp_dim=64", "--policy.gr00t_width=32",
        "--policy.gr00t_depth=2", "--policy.gr00t_heads=4", "--policy.image_size=[32,32]",
        "--steps=1", "--batch_size=2", "--num_workers=0", "--save_freq=1", "--log_freq=1", "--wandb.enable=false"]


@pytest.fixture(scope="module")
def pretrained(tiny_vlm, tmp_path_factory) -> Path:
    base = tmp_path_factory.mktemp("recipes")
    franka = make_source(base / "franka", ["observation.images.image", "observation.images.wrist"], (32, 32),
                         [agilex_actions(12)[:, :7] * 0.01], ["pick up the bowl"], 8, "panda")
    agilex = make_source(base / "agilex", ["observation.images.cam_high", "observation.images.cam_left_wrist"], (32, 32),
                         [agilex_actions(12)], ["fold the towel"], 14, "agilex")
    build_mixture(mixture_spec((franka, agilex), base / "mixture"))
    captions = write_llava(base)
    out = base / "pretrain"
    log = run([str(BIN / "lerobot-train"), f"--config_path={CONFIGS / 'pretrain_qwen3vl4b.yaml'}",
               f"--policy.vlm_name_or_path={tiny_vlm}", f"--dataset.root={base / 'mixture'}",
               "--dataset.repo_id=local/mixture", f"--policy.caption_data={captions}",
               f"--policy.caption_image_root={base}", "--policy.caption_batch_size=2", "--policy.caption_num_workers=0",
               "--policy.chunk_size=4", "--policy.n_action_steps=4", f"--output_dir={out}", *TINY])
    for name in ("loss_oft", "loss_pi", "loss_gr00t", "loss_caption"):
        assert name in log, name
    model = out / "checkpoints" / "last" / "pretrained_model"
    config = json.loads((model / "config.json").read_text())
    assert config["freeze_vision_encoder"] and config["freeze_llm_layers"] == 0.5 and config["heads"] == ["oft", "pi", "gr00t"]
    assert config["caption_loss_weight"] == 0.5 and config["scheduler_warmup_steps"] == 5000
    return model


def test_finetune_libero_recipe_from_the_pretrained_backbone(pretrained, tiny_vlm, libero_demo, tmp_path):
    out = tmp_path / "libero"
    log = run([str(BIN / "lerobot-train"), f"--config_path={CONFIGS / 'finetune_libero_oft.yaml'}",
               f"--policy.pretrained_path={pretrained}", f"--policy.vlm_name_or_path={tiny_vlm}",
               "--dataset.repo_id=local/libero_demo", f"--dataset.root={libero_demo}", f"--output_dir={out}", *TINY])
    assert "reset_heads: dropped" in log and "loss_oft" in log
    config = json.loads((out / "checkpoints" / "last" / "pretrained_model" / "config.json").read_text())
    assert config["chunk_size"] == 8 and config["heads"] == ["oft"] and config["reset_heads"] is False


def test_finetune_robotwin_recipe_from_the_pretrained_backbone(pretrained, tiny_vlm, tmp_path):
    data = make_source(tmp_path / "bimanual", ["observation.images.image", "observation.images.image2"], (32, 32),
                       [agilex_actions(40)], ["stack the cups"], 14, "agilex")
    out = tmp_path / "robotwin"
    run([str(BIN / "lerobot-train"), f"--config_path={CONFIGS / 'finetune_robotwin_oft.yaml'}",
         f"--policy.pretrained_path={pretrained}", f"--policy.vlm_name_or_path={tiny_vlm}",
         "--dataset.repo_id=local/bimanual", f"--dataset.root={data}", f"--output_dir={out}", *TINY])
    config = json.loads((out / "checkpoints" / "last" / "pretrained_model" / "config.json").read_text())
    assert config["chunk_size"] == 32 and config["embodiment"] == "agilex"
