"""FSDP of the pre-training recipe under stock `accelerate launch` with the shipped
configs/accelerate/fsdp_4b.yaml, on two gloo CPU processes: freezing, three heads, the caption stream and
head checkpointing on. Every run goes through tests/fsdp_launch.py (stock lerobot-train; it puts accelerate
into FSDP mode on CPU processes, works around torch FSDP1's CPU offload, and records each rank's steps).

Runs (tiny backbone, images 64, 2 episodes x 12 frames, learning rates 1e-3 so that updates show):
  FSDP 2 processes x batch 2, 3 steps, checkpoints at 2 and 3; DDP (`--multi_gpu`) the same;
  1 process x batch 4, 1 step; FSDP resumed from the step-2 checkpoint.
What can equal what: LeRobot seeds every rank alike and accelerate deals each rank its own batch, so FSDP and
DDP see the same samples, noise and captions on each rank: every loss term equals at every step. One process
with the global batch sees the same four samples at step 1 but draws its own flow noise and flow times for
them (two ranks draw the same ones for their halves) and reads other caption samples: there only OFT's L1
loss, deterministic given weights and samples, can equal. A resumed run draws the flow noise of its first step
from another place in torch's stream (LeRobot restores the RNG before the DataLoader iterator takes its seed
from it), so of the resumed step the deterministic terms equal: OFT's loss, the caption loss, the samples,
and the AdamW moments the step starts from.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import yaml
from factories import BIN, ENV, SHORT_SCHEDULE, TINY_HEAD_FLAGS, train_command
from safetensors.torch import load_file
from test_distributed import free_port
from test_pretraining import write_llava

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "configs" / "accelerate" / "fsdp_4b.yaml"
LAUNCH = Path(__file__).with_name("fsdp_launch.py")
RECIPE = ["--policy.heads=[oft,pi,gr00t]", *TINY_HEAD_FLAGS, "--policy.freeze_vision_encoder=true",
          "--policy.freeze_llm_layers=0.5", "--policy.gradient_checkpointing=true",
          "--policy.optimizer_lr=1e-3", "--policy.optimizer_lr_backbone=1e-3", "--policy.caption_batch_size=2",
          "--policy.caption_num_workers=0"]
CPU_CHANGES = {"num_processes": 2, "mixed_precision": "no", "fsdp_config.fsdp_sync_module_states": False}


def cpu_copy(shipped: dict) -> dict:
    """The shipped config with only the process count and the device fields changed: float32 (CPU autocast
    is no part of the check) and no sync_module_states, which torch FSDP1 refuses on CPU ("FSDP parameter
    initialization with `sync_module_states=True` is not supported on cpu"); every rank builds the same weights
    from the same seed."""
    config = json.loads(json.dumps(shipped))
    for key, value in CPU_CHANGES.items():
        *parents, leaf = key.split(".")
        node = config
        for parent in parents:
            node = node[parent]
        node[leaf] = value
    return config


def launch(prefix: list[str], flags: list[str], record: Path) -> str:
    record.mkdir()
    result = subprocess.run([*prefix, str(LAUNCH), *flags], capture_output=True, text=True, timeout=600,
                            env={**ENV, "OMP_NUM_THREADS": "1", "VLACT_TRAIN_RECORD": str(record)})
    log = result.stdout + result.stderr
    assert result.returncode == 0, log[-6000:]
    return log


def ranks(record: Path) -> list[dict]:
    return [json.loads(p.read_text()) for p in sorted(record.glob("rank*.json"))]


@pytest.fixture(scope="module")
def runs(tiny_vlm, tmp_path_factory):
    from lerobot_vlact.testing.datasets_like import libero_like

    tmp = tmp_path_factory.mktemp("fsdp")
    data = libero_like(tmp / "data", tasks=("pick up the black bowl", "open the top drawer"), steps=12)
    (tmp / "captions").mkdir()
    captions = write_llava(tmp / "captions", n=8)
    shipped = yaml.safe_load(SHIPPED.read_text())
    config = tmp / "fsdp_cpu.yaml"
    config.write_text(yaml.safe_dump(cpu_copy(shipped)))
    fsdp = [str(BIN / "accelerate"), "launch", "--config_file", str(config), "--main_process_port", str(free_port())]
    ddp = [str(BIN / "accelerate"), "launch", "--multi_gpu", "--num_processes", "2", "--num_machines", "1",
           "--mixed_precision", "no", "--dynamo_backend", "no", "--main_process_port", str(free_port())]

    def flags(out: Path, batch_size: int, steps: int, save_freq: int) -> list[str]:
        command = train_command(tiny_vlm, data, out, *SHORT_SCHEDULE, *RECIPE, f"--policy.caption_data={captions}",
                                steps=steps, save_freq=save_freq, batch_size=batch_size, image=64)
        return command[1:]  # without the lerobot-train program: fsdp_launch.py runs its main

    runs = {"shipped": shipped, "config": yaml.safe_load(config.read_text()), "tmp": tmp, "data": data}
    runs["fsdp_log"] = launch(fsdp, flags(tmp / "fsdp", 2, 3, 2), tmp / "rec_fsdp")
    runs["fsdp_step3"] = tmp / "fsdp_step3"
    shutil.copytree(tmp / "fsdp" / "checkpoints" / "000003", runs["fsdp_step3"])  # the resumed run rewrites it
    launch(ddp, flags(tmp / "ddp", 2, 3, 3), tmp / "rec_ddp")
    launch([sys.executable], flags(tmp / "one", 4, 1, 1), tmp / "rec_one")
    resume_from = tmp / "fsdp" / "checkpoints" / "000002" / "pretrained_model" / "train_config.json"
    runs["resume_log"] = launch(fsdp, ["--resume=true", f"--config_path={resume_from}"], tmp / "rec_resumed")
    runs.update({name: ranks(tmp / f"rec_{name}") for name in ("fsdp", "ddp", "one", "resumed")})
    return runs


@pytest.mark.slow
@pytest.mark.subprocess
def test_the_runs_use_the_shipped_config_with_only_the_cpu_fields_changed(runs):
    changed = {k: v for k, v in runs["config"].items() if runs["shipped"].get(k) != v and k != "fsdp_config"}
    changed |= {f"fsdp_config.{k}": v for k, v in runs["config"]["fsdp_config"].items()
                if runs["shipped"]["fsdp_config"].get(k) != v}
    assert changed == CPU_CHANGES
    assert [r["held"]["distributed_type"] for r in runs["fsdp"]] == ["FSDP", "FSDP"]
    assert [r["held"]["distributed_type"] for r in runs["ddp"]] == ["MULTI_CPU", "MULTI_CPU"]
    assert "smpl:12" in runs["fsdp_log"]  # 3 steps x batch 2 x 2 processes


@pytest.mark.slow
@pytest.mark.subprocess
def test_each_rank_holds_half_of_the_parameters_gradients_and_optimizer_state(runs):
    full = runs["one"][0]["held"]
    assert full["exp_avg"] == full["trainable"] > 0 and full["frozen"] > full["trainable"]
    held = [r["held"] for r in runs["fsdp"]]
    for key in ("trainable", "frozen", "exp_avg"):
        assert sum(h[key] for h in held) == full[key], key  # the shards tile each tensor, no padding counted
        for h in held:
            assert 0.45 * full[key] <= h[key] <= 0.55 * full[key], (key, [h[key] for h in held], full[key])
    for rank in runs["fsdp"]:
        # gradients only for the rank's trainable shard: the frozen layers are sharded and get none
        assert [s["grads"] for s in rank["steps"]] == [rank["held"]["trainable"]] * 3
    assert [r["held"]["exp_avg"] for r in runs["ddp"]] == [full["exp_avg"]] * 2  # DDP: a full copy on each rank


@pytest.mark.slow
@pytest.mark.subprocess
def test_fsdp_losses_equal_ddp_at_every_step_with_the_head_blocks_recomputed(runs):
    for fsdp, ddp in zip(runs["fsdp"], runs["ddp"]):
        assert [s["index"] for s in fsdp["steps"]] == [s["index"] for s in ddp["steps"]]
        for step, (f, d) in enumerate(zip(fsdp["steps"], ddp["steps"]), start=1):
            assert f["terms"].keys() == d["terms"].keys() == {"loss_oft", "loss_pi", "loss_gr00t", "loss_caption"}
            for name in f["terms"]:
                assert f["terms"][name] == pytest.approx(d["terms"][name], rel=1e-5), (step, name)
            assert f["loss"] == pytest.approx(d["loss"], rel=1e-5) and f["grad_norm"] == pytest.approx(
                d["grad_norm"], rel=1e-5), step
            # --policy.gradient_checkpointing recomputes each PI layer and GR00T block (depth 2 each) once
            assert f["recomputed"] == ["DiTBlock", "Qwen3ExpertLayer"] and f["recomputations"] == 4
    for step in (1, 2):  # the moments each step starts from: the two shards add up to DDP's full copy
        for key in ("exp_avg_abs_sum", "exp_avg_sq_sum"):
            shards = sum(rank["steps"][step][key] for rank in runs["fsdp"])
            assert shards == pytest.approx(runs["ddp"][0]["steps"][step][key], rel=1e-5), (step, key)
    losses = [s["terms"]["loss_oft"] for s in runs["fsdp"][0]["steps"]]
    assert losses[0] != losses[1] != losses[2]  # the updates move the weights: a later step's equality checks them


@pytest.mark.slow
@pytest.mark.subprocess
def test_first_step_equals_one_process_with_the_global_batch(runs):
    one = runs["one"][0]["steps"][0]
    first = [r["steps"][0] for r in runs["fsdp"]]
    assert first[0]["index"] + first[1]["index"] == one["index"]  # the same four samples, dealt in order
    # equal sample sizes and weights: the mean of the ranks' means is the global batch's mean
    oft = sum(s["terms"]["loss_oft"] for s in first) / 2
    assert oft == pytest.approx(one["terms"]["loss_oft"], rel=1e-6)


@pytest.mark.slow
@pytest.mark.subprocess
def test_the_checkpoint_holds_the_full_weights_and_optimizer_state_of_ddp(runs):
    fsdp, ddp = runs["fsdp_step3"], runs["tmp"] / "ddp" / "checkpoints" / "000003"
    weights_fsdp = load_file(fsdp / "pretrained_model" / "model.safetensors")
    weights_ddp = load_file(ddp / "pretrained_model" / "model.safetensors")
    tied = "backbone.vlm.model.language_model.embed_tokens.weight"  # FSDP's gathered copy keeps both tied names
    assert weights_fsdp.keys() - weights_ddp.keys() == {tied}
    assert torch.equal(weights_fsdp[tied], weights_fsdp["backbone.vlm.lm_head.weight"])
    for name, tensor in weights_ddp.items():
        torch.testing.assert_close(weights_fsdp[name], tensor, rtol=1e-5, atol=1e-6, msg=name)
    state_fsdp = load_file(fsdp / "training_state" / "optimizer_state.safetensors")
    state_ddp = load_file(ddp / "training_state" / "optimizer_state.safetensors")
    groups_fsdp = json.loads((fsdp / "training_state" / "optimizer_param_groups.json").read_text())
    groups_ddp = json.loads((ddp / "training_state" / "optimizer_param_groups.json").read_text())
    pairs = [(n, i) for gf, gd in zip(groups_fsdp, groups_ddp, strict=True)
             for n, i in zip(gf["params"], gd["params"], strict=True)]  # FSDP names the parameters, DDP counts them
    assert len(pairs) == runs["one"][0]["held"]["exp_avg_tensors"]
    for name, index in pairs:
        for moment in ("exp_avg", "exp_avg_sq"):
            ddp_moment = state_ddp[f"state/{index}/{moment}"]
            torch.testing.assert_close(state_fsdp[f"state/{name}/{moment}"], ddp_moment, rtol=1e-4,
                                       atol=1e-4 * ddp_moment.abs().max().item(), msg=f"{name} {moment}")


@pytest.mark.slow
@pytest.mark.subprocess
def test_resume_continues_the_deterministic_terms_exactly(runs):
    assert "Resuming data order at epoch 0, sample 8" in runs["resume_log"]
    for original, resumed in zip(runs["fsdp"], runs["resumed"]):
        step3, again = original["steps"][2], resumed["steps"][0]
        assert again["index"] == step3["index"]
        for key in ("exp_avg_abs_sum", "exp_avg_sq_sum"):  # the AdamW moments this rank's shard resumes with
            assert again[key] == pytest.approx(step3[key], rel=1e-6), key
        for name in ("loss_oft", "loss_caption"):  # the weights, and the caption stream's samples
            assert again["terms"][name] == pytest.approx(step3["terms"][name], rel=1e-6), name


@pytest.mark.slow
@pytest.mark.subprocess
def test_the_fsdp_checkpoint_acts_in_one_process(runs):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_vlact import VLActPolicy

    model = runs["fsdp_step3"] / "pretrained_model"
    policy = VLActPolicy.from_pretrained(model)
    weights = load_file(model / "model.safetensors")
    assert all(torch.equal(policy.state_dict()[name], tensor) for name, tensor in weights.items())
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(model))
    frame = LeRobotDataset("local/libero_demo", root=runs["data"])[0]
    batch = {k: v[None] if torch.is_tensor(v) else [v] for k, v in frame.items() if not k.startswith("action")}
    policy.eval()
    with torch.no_grad():
        chunk = policy.predict_action_chunk(pre(batch))
    assert chunk.shape == (1, 4, 7) and torch.isfinite(chunk).all()
