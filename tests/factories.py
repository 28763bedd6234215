"""Configs, stats, batches and policies shaped like LIBERO's (two cameras, 8-dim state, 7-dim action), and the
console commands the tests run (lerobot-train, lerobot-eval, an interrupted vlact-build-mixture)."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from functools import cache
from pathlib import Path

import numpy as np

import torch
from lerobot.configs.types import FeatureType, PolicyFeature

from lerobot_vlact import VLActConfig, VLActPolicy, make_vlact_pre_post_processors

CAMERAS = ("observation.images.image", "observation.images.image2")
STATE_DIM, ACTION_DIM, CHUNK = 8, 7, 4


def make_config(vlm: str, **overrides) -> VLActConfig:
    fields = dict(
        vlm_name_or_path=vlm,
        dtype="float32",
        device="cpu",
        chunk_size=CHUNK,
        n_action_steps=CHUNK,
        oft_hidden_dim=64,
        image_size=(64, 64),
        embodiment="franka",
        input_features={
            **{cam: PolicyFeature(FeatureType.VISUAL, (3, 48, 48)) for cam in CAMERAS},
            "observation.state": PolicyFeature(FeatureType.STATE, (STATE_DIM,)),
        },
        output_features={"action": PolicyFeature(FeatureType.ACTION, (ACTION_DIM,))},
    )
    fields.update(overrides)
    config = VLActConfig(**fields)
    if "fast" in config.heads and config.fast_tokenizer_path is None and config.pretrained_path is None:
        config.fast_tokenizer_path = str(fast_tokenizer_for(config.chunk_size, config.action_dim))
    return config


@cache
def fast_tokenizer_for(chunk: int, dim: int) -> Path:
    """A FAST tokenizer folder for (chunk, dim) chunks, fitted once per test process on smooth random
    chunks at the scale of normalised actions (vocabulary 512)."""
    from lerobot_vlact.policies.vlact.heads.fast_tokenizer import FastTokenizer

    rng = np.random.default_rng(0)
    steps = np.linspace(0, 1, chunk)[None, :, None]
    chunks = rng.normal(0, 1, (400, 1, dim)) + rng.normal(0, 1, (400, 1, dim)) * steps
    folder = Path(tempfile.mkdtemp(prefix="vlact_fast_")) / f"fast_{chunk}x{dim}"
    return FastTokenizer.fit(chunks, scale=10.0, vocab_size=512).save(folder)


def make_policy(vlm: str, seed: int = 0, stats: dict | None = None, **overrides):
    """(policy, preprocessor, postprocessor) for `make_config(vlm, **overrides)`: the weights drawn after
    torch.manual_seed(seed), the processors normalising with `stats` (default `make_stats()`)."""
    torch.manual_seed(seed)
    config = make_config(vlm, **overrides)
    policy = VLActPolicy(config)
    return (policy, *make_vlact_pre_post_processors(config, make_stats() if stats is None else stats))


def make_stats() -> dict:
    return {
        "observation.state": {"mean": torch.zeros(STATE_DIM), "std": torch.ones(STATE_DIM)},
        "action": {"mean": torch.full((ACTION_DIM,), 0.1), "std": torch.full((ACTION_DIM,), 2.0)},
    }


def make_batch(batch_size: int = 2, seed: int = 0, with_action: bool = True) -> dict:
    """A raw (un-preprocessed) batch as lerobot-train's dataloader gives it."""
    g = torch.Generator().manual_seed(seed)
    batch = {cam: torch.rand(batch_size, 3, 48, 48, generator=g) for cam in CAMERAS}
    batch["observation.state"] = torch.randn(batch_size, STATE_DIM, generator=g)
    batch["task"] = ["pick up the black bowl", "open the top drawer of the cabinet"][:batch_size] * (
        1 + batch_size // 2
    )
    batch["task"] = batch["task"][:batch_size]
    if with_action:
        batch["action"] = torch.randn(batch_size, CHUNK, ACTION_DIM, generator=g)
        batch["action_is_pad"] = torch.zeros(batch_size, CHUNK, dtype=torch.bool)
    return batch


TINY_HEADS = dict(
    pi_width=32, pi_depth=2, pi_heads=4, pi_mlp_dim=64, pi_kv_heads=2, pi_head_dim=8,
    gr00t_width=32, gr00t_depth=2, gr00t_heads=4,
)
TINY_HEAD_FLAGS = [f"--policy.{name}={value}" for name, value in TINY_HEADS.items()]  # the same, for lerobot-train


def adamw(policy, lr: float) -> torch.optim.AdamW:
    """AdamW over the policy's trainable parameters at one learning rate (tests fit a batch fast)."""
    return torch.optim.AdamW([p for group in policy.get_optim_params() for p in group["params"]], lr=lr)


BIN = Path(sys.executable).parent
SIZE = 64  # camera height/width of the recorded LIBERO demo and of the eval env
ENV = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_DATASETS_OFFLINE": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}


SHORT_SCHEDULE = ("--policy.scheduler_warmup_steps=1", "--policy.scheduler_decay_steps=10")  # for a few-step run


def train_command(vlm: str, data, out, *extra: str, repo_id: str = "local/libero_demo", steps: int = 2,
                  save_freq: int | None = None, batch_size: int = 2, hidden: int = 64, image: int = 32,
                  log_freq: int = 1, push_to: str | None = None) -> list[str]:
    """Stock lerobot-train of a tiny VLAct (float32 on CPU, chunk 4, OFT width `hidden`, images `image` square) on
    the dataset `repo_id` at `data`, `steps` steps saving every `save_freq` (default: once, at the end); pushed to
    `push_to` if given, else not pushed. `extra` flags come last."""
    hub = ["--policy.push_to_hub=true", f"--policy.repo_id={push_to}"] if push_to else ["--policy.push_to_hub=false"]
    return [str(BIN / "lerobot-train"), "--policy.type=vlact", f"--policy.vlm_name_or_path={vlm}",
            "--policy.dtype=float32", "--policy.device=cpu", *hub, "--policy.chunk_size=4", "--policy.n_action_steps=4",
            f"--policy.oft_hidden_dim={hidden}", f"--policy.image_size=[{image},{image}]", f"--dataset.repo_id={repo_id}",
            f"--dataset.root={data}", f"--output_dir={out}", f"--steps={steps}", f"--batch_size={batch_size}",
            "--num_workers=0", f"--save_freq={save_freq or steps}", f"--log_freq={log_freq}", "--wandb.enable=false", *extra]


def libero_eval_command(model_dir, out, *extra: str, episodes: int = 1, length: int = 8) -> list[str]:
    """Stock lerobot-eval of the checkpoint `model_dir` on CPU: `episodes` episodes of LIBERO-Object task 0, each
    at most `length` steps, cameras SIZE x SIZE, its eval_info.json in `out`. `extra` flags come first."""
    return [str(BIN / "lerobot-eval"), f"--policy.path={model_dir}", "--policy.device=cpu", *extra,
            "--env.type=libero", "--env.task=libero_object", "--env.task_ids=[0]",
            f"--env.observation_height={SIZE}", f"--env.observation_width={SIZE}", f"--env.episode_length={length}",
            f"--eval.n_episodes={episodes}", "--eval.batch_size=1", f"--output_dir={out}"]


def acting_heads(output: str) -> list[str]:
    """The heads a policy acted with, in order, as its log line names them (modeling_vlact.py, once per policy)."""
    return re.findall(r"VLAct acts with its '(\w+)' head", output)


def eval_one_libero_episode(model_dir: Path, out: Path, *extra: str) -> tuple[dict, list[str]]:
    """Stock lerobot-eval, one short episode of LIBERO-Object task 0; its eval_info.json and the heads it acted with."""
    output = run(libero_eval_command(model_dir, out, *extra))
    return json.loads((out / "eval_info.json").read_text()), acting_heads(output)


def stop_process(process: subprocess.Popen, timeout: int = 30) -> None:
    """Ends a server a test started: terminate, then kill if it has not exited within `timeout` s."""
    process.terminate()
    try:
        process.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait(timeout=timeout)


def run(cmd: list[str], timeout: int = 600, cwd: Path | None = None) -> str:
    """Run a console command as a user would (in `cwd`); its output, or a failure showing the tail."""
    result = subprocess.run(cmd, env=ENV, capture_output=True, text=True, timeout=timeout, cwd=cwd)
    output = result.stdout + result.stderr
    assert result.returncode == 0, f"{' '.join(cmd)}\nexit {result.returncode}\n{output[-6000:]}"
    return output


EXIT_ABORT = "terminate called without an active exception"


def edit_dataset(args: list[str]) -> str:
    """`lerobot-edit-dataset ARGS` as a user runs it; its output. LeRobot 0.6.1's tool sometimes aborts
    at interpreter exit, after it has written and reported its output (SIGABRT with EXIT_ABORT as its
    last line, without our plugin loaded: 1 in 12 runs of one delete_episodes command, two at once, on
    this 2-core machine). Such a run counts as done; what it wrote is checked by the caller. Any other
    failure fails the test."""
    tool = str(BIN / "lerobot-edit-dataset")
    result = subprocess.run([tool, *args], env=ENV, capture_output=True, text=True, timeout=600)
    output = result.stdout + result.stderr
    aborted_at_exit = result.returncode == -6 and output.rstrip().endswith(EXIT_ABORT)
    assert result.returncode == 0 or aborted_at_exit, f"{tool} {' '.join(args)}\nexit {result.returncode}\n{output[-6000:]}"
    return output


def stop_build_at(spec: Path, rank: int, episodes: int, sig: int, pause: Path, timeout: float = 300) -> tuple[bool, int]:
    """vlact-build-mixture on `spec`, sent `sig` (to its process group, as Ctrl-C at a terminal) exactly when the
    writer of shard `rank` has saved `episodes` episodes: the shard writer's test hook (VLACT_TEST_PAUSE_SHARD,
    data/mixture/shard.py) writes `pause` there and waits. Whether the build got there, and its exit code."""
    from lerobot_vlact.data.mixture.shard import PAUSE_HOOK  # datatrove: imported by the build tests only

    pause.unlink(missing_ok=True)
    # SIGINT acts as at a terminal, even where the tests run in the background (whose children ignore it)
    process = subprocess.Popen([str(BIN / "vlact-build-mixture"), str(spec)],
                               env={**ENV, PAUSE_HOOK: f"{rank}:{episodes}:{pause}"}, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
                               preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.time() + timeout
    while not pause.exists() and process.poll() is None and time.time() < deadline:
        time.sleep(0.05)
    if process.poll() is None:
        os.killpg(process.pid, sig)
    return pause.exists(), process.wait(timeout=timeout)


def folder_digest(folder: Path) -> dict[str, str]:
    """sha256 of every file under `folder` by relative path (and '' for empty folders): bit-identity."""
    import hashlib

    return {p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else ""
            for p in sorted(folder.rglob("*"))}


def grant_hub_access(monkeypatch, user: str = "someone") -> None:
    """The start-up push check (policies/vlact/hub_access.py) sees a token and a Hub that knows it:
    only its network answers are replaced, the tests themselves stay offline."""
    from types import SimpleNamespace

    from huggingface_hub import HfApi

    module = "lerobot_vlact.policies.vlact.hub_access"
    monkeypatch.setattr(f"{module}.constants", SimpleNamespace(HF_HUB_OFFLINE=False, ENDPOINT="https://hub.invalid"))
    monkeypatch.setattr(f"{module}.get_token", lambda: "hf_test_token")
    monkeypatch.setattr(HfApi, "whoami", lambda api, token=None, **kw: {"name": user})


def make_tiny_qwen3_lm(folder: Path, seed: int = 7, mlp: int = 48):
    """A tiny random Qwen3ForCausalLM saved to `folder` (32 wide, 2 layers, 4 heads, 2 KV heads of 8, MLP `mlp`),
    its norms randomised too, so that a norm left at its initial ones would show; returns its state dict."""
    from transformers import Qwen3Config, Qwen3ForCausalLM

    torch.manual_seed(seed)
    config = Qwen3Config(hidden_size=32, intermediate_size=mlp, num_hidden_layers=2, num_attention_heads=4,
                         num_key_value_heads=2, head_dim=8, vocab_size=64, tie_word_embeddings=True)
    lm = Qwen3ForCausalLM(config)
    with torch.no_grad():
        for name, param in lm.named_parameters():
            if name.endswith("norm.weight"):
                param.copy_(1 + 0.1 * torch.randn_like(param))
    lm.save_pretrained(folder)
    return {k: v.clone() for k, v in lm.state_dict().items()}

