"""Stock LeRobot CLIs with the plugin: lerobot-train (scratch, resume, --policy.path) and lerobot-eval in LIBERO.

One short LIBERO demo is recorded with the scripted controller; everything runs in subprocesses,
as a user would run it, so LeRobot's own plugin discovery has to find `vlact`.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from lerobot_vlact import VLActPolicy
from lerobot_vlact.policies.vlact.heads import HEAD_NAMES

from factories import BIN, SHORT_SCHEDULE, TINY_HEAD_FLAGS, eval_one_libero_episode, run, train_command


@pytest.fixture(scope="module")
def trained(tiny_vlm, libero_demo, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("runs") / "scratch"
    log = run(train_command(tiny_vlm, libero_demo, out, *SHORT_SCHEDULE, steps=3, image=64))
    assert "loss_oft:" in log and "loss:" in log
    return out


@pytest.mark.subprocess
@pytest.mark.libero
def test_train_from_scratch_writes_a_loadable_checkpoint(trained):
    model_dir = trained / "checkpoints" / "last" / "pretrained_model"
    for name in ("config.json", "model.safetensors", "train_config.json",
                 "policy_preprocessor.json", "policy_postprocessor.json"):
        assert (model_dir / name).is_file(), name
    steps = json.loads((model_dir / "policy_preprocessor.json").read_text())["steps"]
    names = [s.get("registry_name") for s in steps]
    assert names[0] == "rename_observations_processor" and "normalizer_processor" in names
    assert "device_processor" in names and "vlact_prompt_processor" in names
    policy = VLActPolicy.from_pretrained(model_dir)
    weights = load_file(str(model_dir / "model.safetensors"))
    state = policy.state_dict()
    assert all(torch.equal(state[k], v) for k, v in weights.items())


@pytest.mark.subprocess
@pytest.mark.libero
def test_resume_restores_step_and_optimizer_state(trained, tiny_vlm):
    from lerobot.optim.optimizers import load_optimizer_state

    checkpoint = trained / "checkpoints" / "000003"
    saved = load_file(str(checkpoint / "training_state" / "optimizer_state.safetensors"))
    policy = VLActPolicy.from_pretrained(checkpoint / "pretrained_model")
    optimizer = torch.optim.AdamW(policy.get_optim_params(), lr=1.0, betas=(0.9, 0.95))
    for group in optimizer.param_groups:
        group["initial_lr"] = 1.0  # written by the scheduler in a real run
    optimizer = load_optimizer_state(optimizer, checkpoint / "training_state")
    params = [p for group in policy.get_optim_params() for p in group["params"]]
    for index, param in enumerate(params):
        state = optimizer.state[param]
        assert state["exp_avg"].shape == param.shape  # each saved moment lands on its own parameter
        assert torch.equal(state["exp_avg"], saved[f"state/{index}/exp_avg"])
        assert torch.equal(state["exp_avg_sq"], saved[f"state/{index}/exp_avg_sq"])
    saved_groups = json.loads((checkpoint / "training_state" / "optimizer_param_groups.json").read_text())
    assert [g["lr"] for g in optimizer.param_groups] == [g["lr"] for g in saved_groups]
    assert [g["initial_lr"] for g in optimizer.param_groups] == [1e-5, 1e-4]  # backbone, heads

    config = checkpoint / "pretrained_model" / "train_config.json"
    log = run([str(BIN / "lerobot-train"), "--resume=true", f"--config_path={config}", "--steps=4", "--save_freq=4"])
    assert "Resuming" in log or "resum" in log.lower()
    step = json.loads((trained / "checkpoints" / "last" / "training_state" / "training_step.json").read_text())
    assert step["step"] == 4


@pytest.mark.subprocess
@pytest.mark.libero
def test_fine_tune_from_policy_path(trained, libero_demo, tmp_path):
    model_dir = trained / "checkpoints" / "000003" / "pretrained_model"
    out = tmp_path / "finetune"
    run([str(BIN / "lerobot-train"), f"--policy.path={model_dir}", "--policy.push_to_hub=false",
         "--policy.device=cpu", "--dataset.repo_id=local/libero_demo", f"--dataset.root={libero_demo}",
         f"--output_dir={out}", "--steps=2", "--batch_size=2", "--num_workers=0", "--save_freq=2",
         "--wandb.enable=false"])
    tuned = VLActPolicy.from_pretrained(out / "checkpoints" / "last" / "pretrained_model")
    base = VLActPolicy.from_pretrained(model_dir)
    changed = [k for k, v in tuned.state_dict().items() if not torch.equal(v, base.state_dict()[k])]
    assert changed, "fine-tuning changed no weight"


@pytest.mark.subprocess
@pytest.mark.libero
def test_eval_in_libero(trained, tmp_path):
    info, heads = eval_one_libero_episode(trained / "checkpoints" / "last" / "pretrained_model", tmp_path / "eval")
    assert info["overall"]["n_episodes"] == 1 and heads == ["oft"]


@pytest.fixture(scope="module")
def fast_tokenizer(libero_demo, tmp_path_factory) -> Path:
    """A FAST tokenizer fitted by vlact-fit-fast-tokenizer on the demo's chunks of 4."""
    out = tmp_path_factory.mktemp("fast") / "fast_tokenizer"
    run([str(BIN / "vlact-fit-fast-tokenizer"), str(out), "--dataset.repo_id=local/libero_demo",
         f"--dataset.root={libero_demo}", "--chunk-size=4"])
    return out


@pytest.fixture(scope="module")
def trained_all_heads(tiny_vlm, libero_demo, fast_tokenizer, tmp_path_factory) -> Path:
    """Every head in one run (one backbone pass a step)."""
    out = tmp_path_factory.mktemp("runs") / "all_heads"
    heads = [f"--policy.heads=[{','.join(HEAD_NAMES)}]", f"--policy.fast_tokenizer_path={fast_tokenizer}",
             *TINY_HEAD_FLAGS]
    log = run(train_command(tiny_vlm, libero_demo, out, *SHORT_SCHEDULE, *heads, steps=3, image=64))
    for name in HEAD_NAMES:
        assert f"loss_{name}" in log, name
    return out / "checkpoints" / "last" / "pretrained_model"


@pytest.mark.subprocess
@pytest.mark.libero
def test_fast_alone_trains_and_acts_in_libero_with_its_saved_tokenizer(tiny_vlm, libero_demo, fast_tokenizer, tmp_path):
    out = tmp_path / "fast"
    log = run(train_command(tiny_vlm, libero_demo, out, *SHORT_SCHEDULE, "--policy.heads=[fast]",
                            f"--policy.fast_tokenizer_path={fast_tokenizer}", steps=2, image=64))
    assert "loss_fast" in log
    model_dir = out / "checkpoints" / "last" / "pretrained_model"
    moved = tmp_path / "moved_tokenizer"
    fast_tokenizer.rename(moved)  # the checkpoint carries its own copy
    try:
        info, heads = eval_one_libero_episode(model_dir, tmp_path / "eval")
    finally:
        moved.rename(fast_tokenizer)
    assert info["overall"]["n_episodes"] == 1 and heads == ["fast"]


@pytest.mark.subprocess
@pytest.mark.libero
@pytest.mark.parametrize("head", HEAD_NAMES)
def test_eval_all_heads_with_each_inference_head(trained_all_heads, tmp_path, head):
    info, heads = eval_one_libero_episode(trained_all_heads, tmp_path / "eval", f"--policy.inference_head={head}")
    assert info["overall"]["n_episodes"] == 1 and heads == [head]  # the named head acted, and only it


@pytest.mark.subprocess
@pytest.mark.libero
def test_fine_tune_with_a_fresh_head(trained_all_heads, libero_demo, tmp_path):
    out = tmp_path / "fresh_head"
    log = run([str(BIN / "lerobot-train"), f"--policy.path={trained_all_heads}", "--policy.push_to_hub=false",
               "--policy.device=cpu", '--policy.heads=["pi"]', "--policy.reset_heads=true",
               "--dataset.repo_id=local/libero_demo", f"--dataset.root={libero_demo}", f"--output_dir={out}",
               "--steps=2", "--batch_size=2", "--num_workers=0", "--save_freq=2", "--wandb.enable=false"])
    assert "reset_heads: dropped" in log and "heads.oft.mlp.0.weight" in log and "heads.fast.token_embeddings" in log
    assert "reset_heads: freshly initialised" in log
    tuned_dir = out / "checkpoints" / "last" / "pretrained_model"
    tuned = VLActPolicy.from_pretrained(tuned_dir)  # strict: its own pi head, no reset again
    assert list(tuned.heads) == ["pi"]
    assert json.loads((tuned_dir / "config.json").read_text())["reset_heads"] is False


@pytest.mark.subprocess
@pytest.mark.libero
def test_layout_fine_tune_and_eval_emit_native_actions(tiny_vlm, libero_demo, tmp_path):
    out = tmp_path / "layout"
    run(train_command(tiny_vlm, libero_demo, out, *SHORT_SCHEDULE, "--policy.action_layout=true",
                      "--policy.embodiment=franka", image=64))
    model_dir = out / "checkpoints" / "last" / "pretrained_model"
    info, heads = eval_one_libero_episode(model_dir, tmp_path / "eval")
    assert info["overall"]["n_episodes"] == 1 and heads == ["oft"]
    policy = VLActPolicy.from_pretrained(model_dir)
    assert policy.heads["oft"].mlp[-1].out_features == 20  # predicts the layout; the env got 7 dims


@pytest.mark.subprocess
@pytest.mark.libero
def test_plot_actions_writes_one_panel_per_dimension(trained, libero_demo, tmp_path):
    from PIL import Image

    model_dir = trained / "checkpoints" / "last" / "pretrained_model"
    out = tmp_path / "plot.png"
    log = run([str(BIN / "vlact-plot-actions"), f"--policy.path={model_dir}", "--dataset.repo_id=local/libero_demo",
               f"--dataset.root={libero_demo}", "--episode=1", f"--output={out}"])
    assert "7 action dims, 12 frames" in log
    width, height = Image.open(out).size
    assert height > 7 * 100 and width > 500  # seven stacked panels


@pytest.mark.subprocess
@pytest.mark.libero
def test_plot_actions_unknown_episode(trained, libero_demo):
    import subprocess

    model_dir = trained / "checkpoints" / "last" / "pretrained_model"
    result = subprocess.run([str(BIN / "vlact-plot-actions"), f"--policy.path={model_dir}",
                             "--dataset.repo_id=local/libero_demo", f"--dataset.root={libero_demo}", "--episode=5"],
                            capture_output=True, text=True)
    assert result.returncode != 0 and "--episode: expected 0..1 for local/libero_demo, found 5" in result.stderr
