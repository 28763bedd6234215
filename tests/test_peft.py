"""LoRA fine-tuning through LeRobot's own `--peft` path: default targets, what trains, what the
checkpoint holds, and reloading it for lerobot-eval and --resume."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
import torch
from factories import BIN, SHORT_SCHEDULE, TINY_HEADS, adamw, eval_one_libero_episode, make_batch, make_config, make_stats, run, train_command
from lerobot.configs.policies import PreTrainedConfig
from lerobot.envs.configs import LiberoEnv
from lerobot.policies.factory import make_policy
from safetensors.torch import load_file

from lerobot_vlact import VLActPolicy, make_vlact_pre_post_processors
from lerobot_vlact.policies.vlact.heads import HEAD_NAMES

PROJECTIONS = ("q_proj", "k_proj", "v_proj", "o_proj", "gate_proj", "up_proj", "down_proj")


@pytest.fixture(scope="module")
def base_checkpoint(tiny_vlm, tmp_path_factory) -> Path:
    """A VLAct checkpoint with three heads, standing in for a released backbone."""
    torch.manual_seed(0)
    config = make_config(tiny_vlm, heads=list(HEAD_NAMES), **TINY_HEADS)
    policy = VLActPolicy(config)
    path = tmp_path_factory.mktemp("base")
    policy.save_pretrained(path)
    return path


def fine_tune_config(base: Path, **overrides):
    config = PreTrainedConfig.from_pretrained(base)
    config.heads, config.reset_heads = ["oft"], True
    for key, value in overrides.items():
        setattr(config, key, value)
    return config


def lora_modules(peft_model) -> set[str]:
    """Names (in the policy) of the modules that carry a LoRA adapter."""
    return {name.removeprefix("base_model.model.").rsplit(".lora_A", 1)[0]
            for name, _ in peft_model.named_parameters() if ".lora_A." in name}


def llm_projection(layer: int, name: str) -> str:
    block = "mlp" if name in ("gate_proj", "up_proj", "down_proj") else "self_attn"
    return f"backbone.vlm.model.language_model.layers.{layer}.{block}.{name}"


def test_default_targets_are_the_trainable_llm_projections_and_the_heads(base_checkpoint):
    policy = VLActPolicy.from_pretrained(base_checkpoint, config=fine_tune_config(base_checkpoint))
    model = policy.wrap_with_peft(peft_cli_overrides={"method_type": "LORA", "r": 4})
    assert lora_modules(model) == {llm_projection(i, p) for i in range(2) for p in PROJECTIONS}
    trainable = [n for n, p in model.named_parameters() if p.requires_grad]
    heads = [n for n in trainable if ".lora_" not in n]
    assert heads and all(re.match(r"base_model\.model\.heads\.oft\.modules_to_save\.default\.", n) for n in heads)

    # Lower layers frozen by the config keep no adapter; the vision tower's on request.
    policy = VLActPolicy.from_pretrained(
        base_checkpoint, config=fine_tune_config(base_checkpoint, freeze_llm_layers=1, peft_vision_tower=True))
    modules = lora_modules(policy.wrap_with_peft(peft_cli_overrides={"r": 4}))
    assert not any(".layers.0." in m for m in modules) and sum(".layers.1." in m for m in modules) == 7
    assert sum(".visual.blocks." in m for m in modules) == 2 * 4  # qkv, proj, fc1, fc2 in 2 blocks

    # --peft.target_modules overrides the defaults.
    policy = VLActPolicy.from_pretrained(base_checkpoint, config=fine_tune_config(base_checkpoint))
    modules = lora_modules(policy.wrap_with_peft(peft_cli_overrides={"r": 4, "target_modules": ["q_proj"]}))
    assert modules and all(m.endswith("q_proj") for m in modules)


def test_lora_trains_only_adapters_and_the_head_and_reloads_with_identical_actions(base_checkpoint, tmp_path):
    config = fine_tune_config(base_checkpoint)
    policy = VLActPolicy.from_pretrained(base_checkpoint, config=config)
    pre, _ = make_vlact_pre_post_processors(config, make_stats())
    before = {k: v.clone() for k, v in policy.state_dict().items()}
    model = policy.wrap_with_peft(peft_cli_overrides={"method_type": "LORA", "r": 4})
    optimizer = adamw(model, 1e-2)  # the parameter groups lerobot-train builds from get_optim_params
    batch = pre(make_batch())
    for _ in range(3):
        loss, _ = model.forward(batch)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()

    head_changed = False
    for name, value in model.state_dict().items():
        key = name.removeprefix("base_model.model.")
        if ".lora_" in key:
            continue
        if ".modules_to_save.default." in key:  # the head's trained copy
            head_changed |= not torch.equal(value, before[key.replace(".modules_to_save.default.", ".")])
            continue
        key = key.replace(".base_layer.", ".").replace(".original_module.", ".")
        assert torch.equal(value, before[key]), f"{key} changed but is neither an adapter nor the head"
    lora_b = [v for k, v in model.state_dict().items() if ".lora_B." in k]
    assert head_changed and lora_b and all(v.abs().sum() > 0 for v in lora_b)  # lora_B starts at zero

    # Saved as lerobot-train's save_checkpoint does with --peft, reloaded as lerobot-eval does.
    model.save_pretrained(tmp_path)
    model.config.save_pretrained(tmp_path)
    saved = json.loads((tmp_path / "config.json").read_text())
    assert saved["use_peft"] is True and saved["heads"] == ["oft"]
    assert json.loads((tmp_path / "adapter_config.json").read_text())["base_model_name_or_path"] == str(base_checkpoint)
    adapter = load_file(str(tmp_path / "adapter_model.safetensors"))
    assert all(".lora_" in k or k.startswith("base_model.model.heads.oft.") for k in adapter)

    reload_config = PreTrainedConfig.from_pretrained(tmp_path)
    reload_config.pretrained_path = tmp_path
    restored = make_policy(reload_config, env_cfg=LiberoEnv(task="libero_object", observation_height=48,
                                                            observation_width=48))
    model.eval()
    restored.eval()
    obs = pre(make_batch(with_action=False))
    assert torch.equal(model.predict_action_chunk(obs), restored.predict_action_chunk(obs))


@pytest.fixture(scope="module")
def lora_run(tiny_vlm, libero_demo, tmp_path_factory) -> Path:
    """Stock lerobot-train: a short full run as the base, then 3 LoRA steps with a fresh OFT head."""
    runs = tmp_path_factory.mktemp("lora_runs")
    heads = ["--policy.heads=[oft,pi]", "--policy.pi_width=32", "--policy.pi_depth=2", "--policy.pi_heads=4",
             "--policy.pi_mlp_dim=64", "--policy.pi_kv_heads=2"]
    run(train_command(tiny_vlm, libero_demo, runs / "base", *SHORT_SCHEDULE, *heads, steps=1, image=64))
    base = runs / "base" / "checkpoints" / "last" / "pretrained_model"
    out = runs / "lora"
    log = run([str(BIN / "lerobot-train"), f"--policy.path={base}", "--policy.push_to_hub=false",
               "--policy.device=cpu", '--policy.heads=["oft"]', "--policy.reset_heads=true",
               "--peft.method_type=LORA", "--peft.r=4", "--dataset.repo_id=local/libero_demo",
               f"--dataset.root={libero_demo}", f"--output_dir={out}", "--steps=3", "--batch_size=2",
               "--num_workers=0", "--save_freq=3", "--log_freq=1", "--wandb.enable=false"])
    assert "Using PEFT! Wrapping model." in log
    return out


@pytest.mark.subprocess
@pytest.mark.libero
def test_stock_lerobot_train_with_peft_saves_the_adapter_and_the_head(lora_run):
    model_dir = lora_run / "checkpoints" / "last" / "pretrained_model"
    assert not (model_dir / "model.safetensors").exists()
    adapter = load_file(str(model_dir / "adapter_model.safetensors"))
    lora_b = [v for k, v in adapter.items() if ".lora_B." in k]
    assert len(lora_b) == 2 * len(PROJECTIONS) and all(v.abs().sum() > 0 for v in lora_b)  # trained from zero
    head = [k for k in adapter if ".heads." in k]
    assert head and all(k.startswith("base_model.model.heads.oft.") for k in head)
    assert json.loads((model_dir / "config.json").read_text())["use_peft"] is True


@pytest.mark.subprocess
@pytest.mark.libero
def test_stock_lerobot_eval_runs_the_lora_checkpoint_in_libero(lora_run, tmp_path):
    info, heads = eval_one_libero_episode(lora_run / "checkpoints" / "last" / "pretrained_model", tmp_path / "eval")
    assert info["overall"]["n_episodes"] == 1 and heads == ["oft"]  # the fresh head of the LoRA run


@pytest.mark.subprocess
@pytest.mark.libero
def test_resume_continues_a_lora_run(lora_run):
    config = lora_run / "checkpoints" / "last" / "pretrained_model" / "train_config.json"
    log = run([str(BIN / "lerobot-train"), "--resume=true", f"--config_path={config}", "--steps=4", "--save_freq=4"])
    assert "PEFT adapter already loaded from checkpoint" in log
    step = json.loads((lora_run / "checkpoints" / "last" / "training_state" / "training_step.json").read_text())
    assert step["step"] == 4
