"""The two-stage recipe through stock lerobot-train, as a user runs it (tiny sizes added).

Continued pre-training on a two-robot mixture (DROID-like Franka + AgileX-like bimanual) with
three heads, frozen shallow layers and captions, from the paper's recipe file; its resume; then
the README's `--policy.path` fine-tune on a native LIBERO-like dataset with other camera names
(`--rename_map`), another state width, another embodiment and a fresh head; and the fine-tuning
recipe files.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from lerobot_vlact.testing.datasets_like import agilex_like, droid_like, libero_like
from factories import BIN, TINY_HEAD_FLAGS, TINY_HEADS, make_tiny_qwen3_lm, run
from test_pretraining import write_llava

from lerobot_vlact.data.mixture.cli import build_mixture

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
TINY = ["--policy.dtype=float32", "--policy.device=cpu", "--policy.oft_hidden_dim=64", *TINY_HEAD_FLAGS,
        "--policy.image_size=[32,32]",
        "--batch_size=2", "--num_workers=0", "--log_freq=1", "--wandb.enable=false"]
RENAME = '--rename_map={"observation.images.image": "observation.images.cam0", "observation.images.image2": "observation.images.cam1"}'


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> dict:
    base = tmp_path_factory.mktemp("recipes")
    droid = droid_like(base / "droid", tasks=("put the marker in the cup", "close the drawer"))
    agilex = agilex_like(base / "agilex", tasks=("fold the towel",))
    build_mixture({
        "repo_id": "local/mixture", "root": str(base / "mixture"), "image_size": [32, 32], "chunk_size": 4,
        "cameras": ["observation.images.cam0", "observation.images.cam1"],
        "sources": [
            {"root": str(droid), "embodiment": "franka", "weight": 2,
             "cameras": {"observation.images.exterior_image_1_left": "observation.images.cam0",
                         "observation.images.wrist_image_left": "observation.images.cam1"}},
            {"root": str(agilex), "embodiment": "agilex", "weight": 1,
             "cameras": {"observation.images.cam_high": "observation.images.cam0",
                         "observation.images.cam_left_wrist": "observation.images.cam1"}},
        ]})
    return {"base": base, "mixture": base / "mixture", "captions": write_llava(base),
            "libero": libero_like(base / "libero", tasks=("put the alphabet soup in the basket", "pick up the ketchup"))}


@pytest.fixture(scope="module")
def pretrained(tiny_vlm, data) -> Path:
    """The pre-training recipe file at tiny size; its PI expert starts from a tiny Qwen3 LM in place of
    the file's Qwen/Qwen3-0.6B, of the sizes the later tiny runs give (`TINY_HEADS`)."""
    out, lm = data["base"] / "pretrain", data["base"] / "qwen3_lm"
    make_tiny_qwen3_lm(lm, mlp=TINY_HEADS["pi_mlp_dim"])
    log = run([str(BIN / "lerobot-train"), f"--config_path={CONFIGS / 'pretrain_qwen3vl4b.yaml'}",
               f"--policy.vlm_name_or_path={tiny_vlm}", f"--policy.pi_expert_name_or_path={lm}",
               f"--dataset.root={data['mixture']}",
               "--dataset.repo_id=local/mixture", f"--policy.caption_data={data['captions']}",
               f"--policy.caption_image_root={data['base']}", "--policy.caption_batch_size=2",
               "--policy.caption_num_workers=0", "--policy.chunk_size=4", "--policy.n_action_steps=4",
               f"--output_dir={out}", "--steps=2", "--save_freq=2", *TINY])
    for name in ("loss_oft", "loss_pi", "loss_gr00t", "loss_caption"):
        assert f"{name}:" in log, name
    assert f"PI expert from {lm}: loaded 23 tensors" in log
    return out


@pytest.mark.subprocess
def test_the_checkpoint_records_its_pretraining_and_offers_fine_tuning_defaults(pretrained):
    model = pretrained / "checkpoints" / "last" / "pretrained_model"
    config = json.loads((model / "config.json").read_text())
    assert config["trained_with"]["freeze_vision_encoder"] is True and config["trained_with"]["freeze_llm_layers"] == 0.5
    assert config["trained_with"]["embodiment_loss_weights"] == {"franka": 8.0, "agilex": 1.0}
    assert config["freeze_vision_encoder"] is False and config["freeze_llm_layers"] == 0 and config["caption_data"] is None
    assert config["heads"] == ["oft", "pi", "gr00t"] and [e["name"] for e in config["mixture_embodiments"]] == ["franka", "agilex"]
    # What a fine-tuning run gets: the robot's native action dims with LeRobot's normaliser; the layout recorded.
    assert config["action_layout"] is False and config["normalization_mapping"]["ACTION"] == "MEAN_STD"
    assert config["trained_with"]["action_layout"] is True and config["trained_with"]["action_normalisation"] == "IDENTITY"
    run_config = json.loads((model / "train_config.json").read_text())["policy"]  # what --resume reads
    assert run_config["freeze_vision_encoder"] is True and run_config["caption_data"] is not None


@pytest.mark.subprocess
def test_resume_restores_freezing_captions_and_both_learning_rate_groups(pretrained):
    config = pretrained / "checkpoints" / "last" / "pretrained_model" / "train_config.json"
    log = run([str(BIN / "lerobot-train"), "--resume=true", f"--config_path={config}", "--steps=3", "--save_freq=3"])
    assert "loss_caption:" in log
    state = pretrained / "checkpoints" / "000003" / "training_state"
    groups = json.loads((state / "optimizer_param_groups.json").read_text())
    assert [g["initial_lr"] for g in groups] == [1e-5, 1e-4]  # trainable backbone, heads
    resumed = json.loads((pretrained / "checkpoints" / "000003" / "pretrained_model" / "train_config.json").read_text())
    assert resumed["policy"]["freeze_llm_layers"] == 0.5 and resumed["policy"]["freeze_vision_encoder"] is True
    learnable = [line for line in log.splitlines() if "num_learnable_params=" in line][0]
    total = [line for line in log.splitlines() if "num_total_params=" in line][0]
    assert int(learnable.split("=")[1].split()[0]) < 0.8 * int(total.split("=")[1].split()[0])  # still frozen


@pytest.mark.subprocess
def test_readme_fine_tune_command_on_a_native_robot_dataset(pretrained, data, tmp_path):
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_vlact import VLActPolicy

    model = pretrained / "checkpoints" / "last" / "pretrained_model"
    out = tmp_path / "finetune"
    log = run([str(BIN / "lerobot-train"), f"--policy.path={model}", '--policy.heads=["pi"]',
               "--policy.reset_heads=true", "--dataset.repo_id=local/libero", f"--dataset.root={data['libero']}",
               RENAME, f"--output_dir={out}", "--policy.push_to_hub=false", "--steps=2", "--save_freq=2",
               *[a for a in TINY if not a.startswith(("--policy.oft", "--policy.gr00t"))]])
    for said in ("freeze_vision_encoder: True in the checkpoint's run -> False (the fine-tuning default",
                 "freeze_llm_layers: 0.5 in the checkpoint's run -> 0.0", "caption_data: ",
                 "embodiment table ['franka', 'agilex'] -> none (a single-robot dataset)",
                 "'observation.state' shape (14,) -> (8,)", "reset_heads: dropped",
                 "action_layout: True in the checkpoint's run -> False (the fine-tuning default",
                 "normalization_mapping['ACTION']: 'IDENTITY' in the checkpoint's run -> 'MEAN_STD'"):
        assert said in log, said
    assert "loss_pi:" in log and "loss_caption" not in log
    tuned_dir = out / "checkpoints" / "last" / "pretrained_model"
    tuned = VLActPolicy.from_pretrained(tuned_dir)
    # The authors' fine-tuning: the fresh head predicts LIBERO's 7 native dims; 'panda' is no name of the
    # checkpoint's table (franka, agilex), so the prompt holds the dataset's robot_type.
    assert list(tuned.heads) == ["pi"] and tuned.config.embodiment == "panda" and tuned.layout.mode == "native"
    assert tuned.heads["pi"].action_out.out_features == 7
    assert all(p.requires_grad for p in tuned.parameters())  # the paper's fine-tuning: everything trainable
    pre, post = make_pre_post_processors(tuned.config, pretrained_path=str(tuned_dir),
                                         preprocessor_overrides={"rename_observations_processor": {"rename_map": json.loads(RENAME.split("=", 1)[1])}})
    observation = {"observation.images.image": torch.rand(1, 3, 64, 64), "observation.images.image2": torch.rand(1, 3, 64, 64),
                   "observation.state": torch.zeros(1, 8), "task": ["put the alphabet soup in the basket"]}
    tuned.eval()
    action = post(tuned.select_action(pre(observation)))
    assert action.shape == (1, 7) and torch.isfinite(action).all()


@pytest.mark.subprocess
def test_finetune_libero_recipe_file_from_the_pretrained_backbone(pretrained, tiny_vlm, data, tmp_path):
    model = pretrained / "checkpoints" / "last" / "pretrained_model"
    out = tmp_path / "libero"
    log = run([str(BIN / "lerobot-train"), f"--config_path={CONFIGS / 'finetune_libero_oft.yaml'}",
               f"--policy.pretrained_path={model}", f"--policy.vlm_name_or_path={tiny_vlm}",
               "--dataset.repo_id=local/libero", f"--dataset.root={data['libero']}", f"--output_dir={out}",
               "--steps=1", "--save_freq=1", *TINY])
    assert "reset_heads: dropped" in log and "loss_oft:" in log
    config = json.loads((out / "checkpoints" / "last" / "pretrained_model" / "config.json").read_text())
    assert config["chunk_size"] == 8 and config["heads"] == ["oft"] and config["reset_heads"] is False
    assert config["embodiment"] == "franka_libero" and config["dataset_fps"] == 10.0  # the prompt's robot name
    assert config["action_layout"] is False and config["normalization_mapping"]["ACTION"] == "MEAN_STD"
    assert config["scheduler_warmup_steps"] == 5000 and config["scheduler_decay_lr"] == 1e-6


@pytest.mark.subprocess
def test_finetune_robotwin_recipe_file_from_the_pretrained_backbone(pretrained, tiny_vlm, tmp_path):
    model = pretrained / "checkpoints" / "last" / "pretrained_model"
    bimanual = agilex_like(tmp_path / "bimanual", tasks=("stack the cups",), steps=40)
    out = tmp_path / "robotwin"
    run([str(BIN / "lerobot-train"), f"--config_path={CONFIGS / 'finetune_robotwin_oft.yaml'}",
         f"--policy.pretrained_path={model}", f"--policy.vlm_name_or_path={tiny_vlm}",
         "--dataset.repo_id=local/bimanual", f"--dataset.root={bimanual}", f"--output_dir={out}",
         "--steps=1", "--save_freq=1", *TINY])
    config = json.loads((out / "checkpoints" / "last" / "pretrained_model" / "config.json").read_text())
    assert config["chunk_size"] == 32 and config["embodiment"] == "agilex"
    assert config["action_layout"] is False and config["normalization_mapping"]["ACTION"] == "MEAN_STD"
    assert config["scheduler_warmup_steps"] == 5000 and config["scheduler_decay_lr"] == 5e-7


@pytest.mark.subprocess
def test_a_pretraining_setting_given_again_on_the_command_line_is_kept(pretrained):
    """`--policy.path` with `--policy.freeze_llm_layers=0.5`: the run keeps it and says so."""
    from lerobot.configs.policies import PreTrainedConfig

    from lerobot_vlact.policies.vlact.stage_policy import report_inherited

    model = pretrained / "checkpoints" / "last" / "pretrained_model"
    config = PreTrainedConfig.from_pretrained(model, cli_overrides=["--freeze_llm_layers=0.5"])
    config.pretrained_path = model
    changes = report_inherited(config)
    assert config.freeze_llm_layers == 0.5 and config.freeze_vision_encoder is False
    assert not any(c.startswith("freeze_llm_layers") for c in changes)
    assert any(c.startswith("freeze_vision_encoder: True in the checkpoint's run -> False") for c in changes)
