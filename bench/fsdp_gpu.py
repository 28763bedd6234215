"""FSDP with configs/accelerate/fsdp_4b.yaml on N processes: what tests/test_fsdp.py checks on two gloo CPU
processes, for a machine with at least 2 GPUs (bench/gpu.sh runs it there). On GPUs it runs what the CPU test
cannot: accelerate's own FSDP mode (no CPU shim), NCCL, bf16 mixed precision (the recipe's dtype),
sync_module_states, and LeRobot's full-state-dict gather with offload_to_cpu (the path the CPU test replaces).

    python bench/fsdp_gpu.py                         # every GPU, tiny backbone, bf16
    python bench/fsdp_gpu.py --size 4b               # Qwen3-VL-4B dimensions (random weights, built offline)
    python bench/fsdp_gpu.py --device cpu            # the same steps on 2 gloo CPU processes (checks the script)

Runs FSDP (3 steps, checkpoints at 2 and 3), DDP (the same), FSDP resumed from step 2, and loads the step-3
checkpoint in one process to act. Prints a table and PASS/FAIL per check; --out FILE writes them as JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
from pathlib import Path

import torch
import yaml

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
LAUNCH = ROOT / "tests" / "fsdp_launch.py"
TINY_HEADS = ["--policy.oft_hidden_dim=64", "--policy.pi_width=32", "--policy.pi_depth=2", "--policy.pi_heads=4",
              "--policy.pi_mlp_dim=64", "--policy.pi_kv_heads=2", "--policy.pi_head_dim=8", "--policy.gr00t_width=32",
              "--policy.gr00t_depth=2", "--policy.gr00t_heads=4"]


def port() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return str(s.getsockname()[1])


def launch(prefix: list[str], flags: list[str], record: Path) -> list[dict]:
    """tests/fsdp_launch.py (stock lerobot-train plus its per-rank record) under `prefix`; the ranks' records."""
    record.mkdir()
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_DATASETS_OFFLINE": "1", "TOKENIZERS_PARALLELISM": "false",
           "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "1"), "VLACT_TRAIN_RECORD": str(record)}
    result = subprocess.run([*prefix, str(LAUNCH), *flags], env=env, capture_output=True, text=True)
    if result.returncode != 0:
        sys.exit(f"{' '.join(prefix)} failed (exit {result.returncode}):\n{(result.stdout + result.stderr)[-6000:]}")
    return [json.loads(p.read_text()) for p in sorted(record.glob("rank*.json"))]


def inputs(tmp: Path, size: str) -> tuple[Path, Path, Path]:
    """A random backbone, a LIBERO-shaped dataset (2 episodes x 12 frames) and its caption set."""
    from lerobot_vlact.testing.datasets_like import libero_like

    vlm, data, captions = tmp / "vlm", tmp / "data", tmp / "captions"
    subprocess.run([str(BIN / "vlact-make-tiny-backbone"), str(vlm), "--size", size], check=True,
                   capture_output=True)
    libero_like(data, tasks=("pick up the black bowl", "open the top drawer"), steps=12)
    subprocess.run([str(BIN / "vlact-make-demo-captions"), str(captions), "--dataset", str(data)], check=True,
                   capture_output=True)
    return vlm, data, next(captions.glob("*.json"))


def rel(a: float, b: float) -> float:
    return abs(a - b) / max(abs(b), 1e-12)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", choices=("cuda", "cpu"), default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--processes", type=int, default=max(torch.cuda.device_count(), 2))
    parser.add_argument("--size", choices=("tiny", "mid", "4b"), default="tiny")
    parser.add_argument("--batch", type=int, default=2)
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    n, cpu = args.processes, args.device == "cpu"
    tmp = Path(tempfile.mkdtemp(prefix="vlact_fsdp_"))
    vlm, data, captions = inputs(tmp, args.size)

    config = yaml.safe_load((ROOT / "configs" / "accelerate" / "fsdp_4b.yaml").read_text())
    config["num_processes"] = n
    if cpu:  # as tests/test_fsdp.py: float32, and no sync_module_states (torch refuses it on CPU)
        config["mixed_precision"] = "no"
        config["fsdp_config"]["fsdp_sync_module_states"] = False
    (tmp / "fsdp.yaml").write_text(yaml.safe_dump(config))
    fsdp = [str(BIN / "accelerate"), "launch", "--config_file", str(tmp / "fsdp.yaml"), "--main_process_port", port()]
    ddp = [str(BIN / "accelerate"), "launch", "--multi_gpu", "--num_processes", str(n), "--num_machines", "1",
           "--mixed_precision", "no" if cpu else "bf16", "--dynamo_backend", "no", "--main_process_port", port()]

    def flags(out: str, steps: int, save_freq: int) -> list[str]:
        return ["--policy.type=vlact", f"--policy.vlm_name_or_path={vlm}", f"--policy.device={args.device}",
                f"--policy.dtype={'float32' if cpu else 'bfloat16'}", "--policy.push_to_hub=false",
                "--policy.chunk_size=4", "--policy.n_action_steps=4", "--policy.image_size=[64,64]",
                "--policy.heads=[oft,pi,gr00t]", *(TINY_HEADS if args.size == "tiny" else []),
                "--policy.freeze_vision_encoder=true", "--policy.freeze_llm_layers=0.5",
                "--policy.gradient_checkpointing=true", f"--policy.caption_data={captions}",
                "--policy.caption_batch_size=2", "--policy.caption_num_workers=0",
                "--policy.optimizer_lr=1e-3", "--policy.optimizer_lr_backbone=1e-3",
                "--policy.scheduler_warmup_steps=1", "--policy.scheduler_decay_steps=10",
                "--dataset.repo_id=local/libero_demo", f"--dataset.root={data}", f"--output_dir={tmp / out}",
                f"--steps={steps}", f"--batch_size={args.batch}", "--num_workers=0", f"--save_freq={save_freq}",
                "--log_freq=1", "--wandb.enable=false"]

    runs = {"fsdp": launch(fsdp, flags("fsdp", 3, 2), tmp / "rec_fsdp")}
    shutil.copytree(tmp / "fsdp" / "checkpoints" / "000003", tmp / "fsdp_step3")
    runs["ddp"] = launch(ddp, flags("ddp", 3, 3), tmp / "rec_ddp")
    resume = tmp / "fsdp" / "checkpoints" / "000002" / "pretrained_model" / "train_config.json"
    runs["resumed"] = launch(fsdp, ["--resume=true", f"--config_path={resume}"], tmp / "rec_resumed")

    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_vlact import VLActPolicy

    model = tmp / "fsdp_step3" / "pretrained_model"
    policy = VLActPolicy.from_pretrained(model).eval()
    pre, _ = make_pre_post_processors(policy.config, pretrained_path=str(model))
    frame = LeRobotDataset("local/libero_demo", root=data)[0]
    batch = {k: v[None] if torch.is_tensor(v) else [v] for k, v in frame.items() if not k.startswith("action")}
    with torch.no_grad():
        chunk = policy.predict_action_chunk(pre(batch))

    full = runs["ddp"][0]["held"]["exp_avg"]
    shares = [r["held"]["exp_avg"] / full for r in runs["fsdp"]]
    terms = runs["fsdp"][0]["steps"][0]["terms"]
    worst = max(rel(f["terms"][k], d["terms"][k]) for fr, dr in zip(runs["fsdp"], runs["ddp"])
                for f, d in zip(fr["steps"], dr["steps"]) for k in terms)
    resumed = max(rel(r["steps"][0]["terms"][k], o["steps"][2]["terms"][k])
                  for o, r in zip(runs["fsdp"], runs["resumed"]) for k in ("loss_oft", "loss_caption"))
    tolerance = 1e-5 if cpu else 2e-2  # bf16 on GPUs: FSDP and DDP reduce in other orders
    checks = {
        "accelerate in FSDP mode on every rank": all(r["held"]["distributed_type"] == "FSDP" for r in runs["fsdp"]),
        f"exp_avg per rank {[f'{s:.3f}' for s in shares]} of the full {full}, shards add up":
            abs(sum(shares) - 1) < 1e-9 and all(abs(s - 1 / n) < 0.2 / n for s in shares),
        f"FSDP vs DDP loss terms, max relative difference {worst:.2e} < {tolerance:g}": worst < tolerance,
        f"resumed step 3 OFT and caption loss, max relative difference {resumed:.2e}": resumed < tolerance,
        f"step-3 checkpoint acts in one process: chunk {tuple(chunk.shape)}":
            chunk.shape == (1, 4, 7) and bool(torch.isfinite(chunk).all()),
    }
    print(f"| run | step | {' | '.join(terms)} |  ({n} x {args.device}, backbone {args.size}; runs in {tmp})")
    print(f"|---|---|{'---|' * len(terms)}")
    for name, records in runs.items():
        for i, steps in enumerate(zip(*(r["steps"] for r in records))):
            mean = {k: sum(s["terms"][k] for s in steps) / len(steps) for k in terms}
            step = i + (3 if name == "resumed" else 1)
            print(f"| {name} | {step} | {' | '.join(f'{v:.6f}' for v in mean.values())} |")
    for check, passed in checks.items():
        print(f"{'PASS' if passed else 'FAIL'}  {check}")
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
        device = torch.cuda.get_device_name(0) if not cpu else "cpu"
        args.out.write_text(json.dumps({"machine": device, "processes": n, "size": args.size, "commit": commit,
                                        "command": " ".join(sys.argv), "checks": checks, "runs": runs}, indent=1))
    sys.exit(0 if all(checks.values()) else 1)


if __name__ == "__main__":
    main()
