"""Run the README's recipe block command by command, at a small scale: what `scripts/demo.sh` does.

The commands run exactly as the README shows them (in a bash shell, in WORKDIR), with scale
arguments appended (later flags win in both argparse and draccus): the tiny backbone instead of
Qwen3-VL-4B, small heads, few steps, CPU. Nothing is substituted inside a command. `--block study`
runs the README's head-transfer study block instead (after the recipe, in the same WORKDIR).

    python scripts/run_recipe.py [--block recipe|study] [--scale toy|tiny] [--workdir DIR] [--readme README.md]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shlex
import subprocess
import sys
import time
from pathlib import Path

from lerobot_vlact.success_rate import eval_rate_text

REPO = Path(__file__).resolve().parents[1]
HEADINGS = {"recipe": "## The recipe, step by step", "study": "## The head-transfer study"}
HEADING = HEADINGS["recipe"]
TINY_BACKBONE = "outputs/demo/tiny_qwen3_vl"

SCALES = {  # pre-training steps; fine-tuning steps per stage (LIBERO, LoRA, ALOHA); LIBERO episodes x frames;
    # camera and backbone image sizes; LIBERO eval episodes; ALOHA episodes recorded and steps per evaluated
    # ALOHA episode (LeRobot's full episode is 400). The toy LIBERO fine-tuning gets most of the training time;
    # the LoRA and ALOHA stages show that their commands work. Measured times and success: docs/benchmarks.md.
    "toy": dict(steps=300, finetune_steps=dict(finetune=600, finetune_lora=100, finetune_aloha=200), episodes=6,
                frames=280, size=128, policy_size=128, eval_episodes=3, aloha_episodes=2, aloha_eval_steps=400),
    "tiny": dict(steps=2, finetune_steps=dict(finetune=2, finetune_lora=2, finetune_aloha=2), episodes=2, frames=20,
                 size=64, policy_size=32, eval_episodes=1, aloha_episodes=1, aloha_eval_steps=10),
}


def recipe_commands(readme: Path, heading: str = HEADING) -> list[str]:
    """The commands of the first ```bash block after `heading` (continuations joined)."""
    text = readme.read_text()
    start = text.index(heading)
    block = re.search(r"```bash\n(.*?)```", text[start:], re.S).group(1)
    commands, current = [], ""
    for line in block.splitlines():
        if line.strip().startswith("#") and not current:
            continue
        current += line.rstrip("\\").rstrip() + " " if line.rstrip().endswith("\\") else line.strip()
        if not line.rstrip().endswith("\\"):
            if current.strip():
                commands.append(current.strip())
            current = ""
    return commands


def scale_arguments(command: str, scale: dict) -> list[str]:
    """What the README command gets appended at this scale (by program and stage)."""
    program = command.split()[0]
    size, steps = scale["size"], scale["steps"]
    heads = head_arguments(steps)
    if program == "vlact-head-transfer":  # every cell: the pre-training's backbone and scale, the LIBERO eval's
        n = scale["finetune_steps"]["finetune"]
        train = [*heads, f"--policy.vlm_name_or_path={TINY_BACKBONE}", f"--policy.scheduler_decay_steps={n}",
                 f"--steps={n}", f"--save_freq={n}", f"--policy.image_size=[{scale['policy_size']},{scale['policy_size']}]"]
        return [f"--train-flags={shlex.join(train)}",
                f"--eval-flags={shlex.join(scale_arguments('lerobot-eval --env.type=libero', scale))}"]
    if program == "vlact-record-libero-demo":
        return ["--episodes", str(scale["episodes"]), "--max-steps", str(scale["frames"]),
                "--height", str(size), "--width", str(size)]
    if program == "vlact-record-aloha-demo":
        return ["--episodes", str(scale["aloha_episodes"])]
    if program == "lerobot-train" and "--resume=true" in command:
        return [f"--steps={steps + 2}", f"--save_freq={steps + 2}", "--log_freq=1"]
    if program == "lerobot-train" and "--policy.path=" in command:
        n = scale["finetune_steps"][train_stage(command)]
        return [*heads, f"--policy.scheduler_decay_steps={n}", f"--steps={n}", f"--save_freq={n}"]
    if program == "lerobot-train":
        return [*heads, f"--policy.vlm_name_or_path={TINY_BACKBONE}", "--policy.caption_batch_size=2",
                "--policy.caption_num_workers=0", f"--policy.scheduler_decay_steps={steps}", f"--steps={steps}",
                f"--save_freq={steps}", f"--policy.image_size=[{scale['policy_size']},{scale['policy_size']}]"]
    if program == "lerobot-eval" and "--env.type=aloha" in command:  # gym-aloha renders 480 x 640 whatever is asked
        return ["--policy.device=cpu", f"--env.episode_length={scale['aloha_eval_steps']}", "--eval.n_episodes=1",
                "--eval.batch_size=1"]
    if program == "lerobot-eval":
        return ["--policy.device=cpu", f"--env.observation_height={size}", f"--env.observation_width={size}",
                f"--env.episode_length={scale['frames'] + 20}", f"--eval.n_episodes={scale['eval_episodes']}",
                "--eval.batch_size=1"]
    return []


def head_arguments(steps: int) -> list[str]:
    """Small heads, chunk 10, float32 on the CPU: every training stage at a demo scale."""
    return ["--policy.dtype=float32", "--policy.device=cpu", "--policy.oft_hidden_dim=128", "--policy.pi_width=64",
            "--policy.pi_depth=2", "--policy.pi_heads=4", "--policy.pi_kv_heads=2", "--policy.pi_head_dim=16",
            "--policy.pi_mlp_dim=128", "--policy.gr00t_width=64",
            "--policy.gr00t_depth=2", "--policy.gr00t_heads=4", "--policy.chunk_size=10", "--policy.n_action_steps=10",
            "--policy.optimizer_lr=1e-3", "--policy.optimizer_lr_backbone=1e-4", "--policy.scheduler_warmup_steps=10",
            "--batch_size=8", "--num_workers=1", f"--log_freq={min(10, steps)}", "--wandb.enable=false"]


def train_stage(command: str) -> str:
    """A lerobot-train command's stage name (its log file and summary line)."""
    if "--resume" in command:
        return "resume"
    if "--policy.path=" not in command:
        return "pretrain"
    return "finetune_lora" if "--peft." in command else "finetune_aloha" if "aloha_demo" in command else "finetune"


def run_logged(command: str, workdir: Path, env: dict, log: Path) -> int:
    """Run one shell command, streaming its output to the terminal and to `log`."""
    log.parent.mkdir(parents=True, exist_ok=True)
    with log.open("w") as sink, subprocess.Popen(["bash", "-c", command], cwd=workdir, env=env, text=True,
                                                 stdout=subprocess.PIPE, stderr=subprocess.STDOUT) as process:
        for line in process.stdout:
            sys.stdout.write(line)
            sink.write(line)
    return process.returncode


def summary(workdir: Path, logs: list[Path]) -> list[str]:
    """Each stage's outputs and a few numbers: frames kept per source, first and last logged loss, success."""
    lines = []
    mixture = workdir / "outputs/demo/mixture/meta/vlact_mixture.json"
    if mixture.is_file():
        report = json.loads(mixture.read_text())["report"]
        for name, counts in report.items():
            if isinstance(counts, dict):
                lines.append(f"mixture   {name}: {counts['frames_kept']} of {counts['frames']} frames kept")
    for log in logs:
        losses = re.findall(r"step:(\S+) .*? loss:([0-9.]+)", log.read_text())
        if losses:
            lines.append(f"{log.stem:<9} loss {losses[0][1]} (step {losses[0][0]}) -> {losses[-1][1]} (step {losses[-1][0]})")
    for stage in ("pretrain", "finetune", "finetune_aloha"):
        checkpoint = workdir / f"outputs/demo/{stage}/checkpoints/last/pretrained_model"
        if checkpoint.exists():
            lines.append(f"{stage:<9} checkpoint {checkpoint.resolve()}")
    for simulator, folder in (("LIBERO", "eval"), ("ALOHA", "eval_aloha")):
        evaluation = workdir / f"outputs/demo/{folder}/eval_info.json"
        if evaluation.is_file():
            overall = json.loads(evaluation.read_text())["overall"]
            lines.append(f"eval      {simulator} success {eval_rate_text(overall)} ({evaluation.resolve()})")
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scale", choices=sorted(SCALES), default="toy")
    parser.add_argument("--workdir", type=Path, default=REPO)
    parser.add_argument("--readme", type=Path, default=REPO / "README.md")
    parser.add_argument("--block", choices=sorted(HEADINGS), default="recipe")
    args = parser.parse_args(argv)
    scale = SCALES[args.scale]
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_DATASETS_OFFLINE": "1", "TOKENIZERS_PARALLELISM": "false",
           "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "PATH": f"{Path(sys.executable).parent}:{os.environ['PATH']}"}
    commands = recipe_commands(args.readme, HEADINGS[args.block])
    logs = []
    for number, command in enumerate(commands, 1):
        extra = " ".join(shlex.quote(a) for a in scale_arguments(command, scale))
        print(f"\n== [{number}/{len(commands)}] {command}" + (f"\n   + {extra}" if extra else ""), flush=True)
        started = time.time()
        stage = {"lerobot-train": train_stage(command)}.get(command.split()[0], command.split()[0])
        prefix = "" if args.block == "recipe" else f"{args.block}_"  # the recipe's logs keep their names
        log = args.workdir / "outputs/demo/logs" / f"{prefix}{number:02d}_{stage}.log"
        code = run_logged(f"{command} {extra}", args.workdir, env, log)
        if code != 0:
            print(f"== step {number} failed (exit {code}): {command}; its output: {log}", file=sys.stderr)
            return code
        if command.startswith("lerobot-train"):
            logs.append(log)
        print(f"== step {number} done in {time.time() - started:.0f} s", flush=True)
    print("\n== summary")
    for line in summary(args.workdir, logs):
        print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
