"""Does the recipe learn? VLAct and LeRobot's ACT on the same expert demonstrations, side by side.

One run: record N expert episodes in the simulator (LIBERO's scripted pick-and-place or ALOHA's
scripted bimanual expert), train VLAct (the tiny random Qwen3-VL from `vlact-make-tiny-backbone`,
the README's fine-tuning flags) and ACT (from scratch: no pretrained ResNet offline) with the same
steps, batch, chunk and held-out split through stock `lerobot-train`, evaluate every saved
checkpoint with stock `lerobot-eval`, and measure both policies' held-out action error the same way
(`bench/learning_metrics.py`). Writes results.json, results.md (success and held-out L1 against
training steps, each policy's wall time) and learning.png under --workdir. Every command is printed
before it runs.

    .venv/bin/python bench/learning.py --env libero --task 0 --episodes 20 --steps 3000 --eval-every 1000
    .venv/bin/python bench/learning.py --env aloha --task transfer_cube --episodes 20 --steps 3000
    .venv/bin/python bench/learning.py --data DATASET_ROOT ...   # reuse a recording of the same env and task
"""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
import time
from pathlib import Path

from learning_metrics import blind_start_l1, held_out_l1
from learning_report import write_report
from lerobot_vlact.success_rate import eval_rate_text

BIN = Path(sys.executable).parent
ENVIRONMENTS = {  # what the recorder writes and what lerobot-eval must be given to feed the same back
    "libero": dict(cameras=["observation.images.image", "observation.images.image2"], embodiment="franka_libero"),
    "aloha": dict(cameras=["observation.images.top"], embodiment="aloha"),
}
ALOHA_TASKS = {"transfer_cube": "AlohaTransferCube-v0", "insertion": "AlohaInsertion-v0"}


def run(command: list[str], log: Path) -> float:
    """Run a stock command as a user would, its output to `log`; seconds taken (a failure stops the bench)."""
    print("$ " + shlex.join(command), flush=True)
    started = time.time()
    with log.open("w") as sink:
        code = subprocess.run(command, stdout=sink, stderr=subprocess.STDOUT).returncode
    if code:
        raise SystemExit(f"exit {code}: {shlex.join(command)}; see {log}")
    return time.time() - started


def record(args, data: Path, logs: Path) -> None:
    if args.env == "libero":
        command = [str(BIN / "vlact-record-libero-demo"), str(data), "--suite", args.suite, "--task-ids",
                   str(args.task), "--episodes", str(args.episodes), "--height", str(args.size), "--width",
                   str(args.size), "--max-steps", str(args.max_steps)]
    else:
        command = [str(BIN / "vlact-record-aloha-demo"), str(data), "--task", args.task, "--episodes",
                   str(args.episodes)]
    run(command, logs / "record.log")


def train_flags(args, data: Path, out: Path) -> list[str]:
    """What both policies share: the data, its held-out split, the loop."""
    return [f"--dataset.repo_id=local/{data.name}", f"--dataset.root={data}", f"--dataset.eval_split={args.eval_split}",
            f"--eval_steps={args.eval_every}", f"--output_dir={out}", f"--steps={args.steps}",
            f"--batch_size={args.batch}", f"--save_freq={args.eval_every}", "--num_workers=1", "--log_freq=50",
            "--wandb.enable=false", "--policy.push_to_hub=false", "--policy.device=cpu",
            f"--policy.chunk_size={args.chunk}", f"--policy.n_action_steps={args.chunk}"]


def policy_flags(args, backbone: Path) -> dict[str, list[str]]:
    return {
        "vlact": ["--policy.type=vlact", f"--policy.vlm_name_or_path={backbone}", "--policy.heads=[oft]",
                  f"--policy.oft_use_state={str(args.state).lower()}", f"--policy.oft_image_readout={args.image_readout}",
                  "--policy.dtype=float32", f"--policy.image_size=[{args.policy_size[0]},{args.policy_size[1]}]",
                  "--policy.oft_hidden_dim=128", "--policy.optimizer_lr=1e-3",
                  f"--policy.optimizer_lr_backbone={args.backbone_lr}",
                  "--policy.scheduler_warmup_steps=50", f"--policy.scheduler_decay_steps={args.steps}",
                  *(["--policy.action_layout=true", f"--policy.embodiment={ENVIRONMENTS[args.env]['embodiment']}"]
                    if args.layout else [])],
        "act": ["--policy.type=act", "--policy.pretrained_backbone_weights=null"],
    }


def eval_flags(args) -> list[str]:
    if args.env == "libero":
        env = ["--env.type=libero", f"--env.task={args.suite}", f"--env.task_ids=[{args.task}]",
               f"--env.observation_height={args.size}", f"--env.observation_width={args.size}",
               f"--env.episode_length={args.max_steps}"]
    else:
        # LeRobot 0.6.1 makes a batch of ALOHA envs in forkserver workers that never import gym_aloha
        # ("Namespace gym_aloha not found"): the batch steps in this process instead
        env = ["--env.type=aloha", f"--env.task={ALOHA_TASKS[args.task]}", "--eval.use_async_envs=false"]
    return [*env, f"--eval.n_episodes={args.eval_episodes}", f"--eval.batch_size={args.eval_batch}",
            "--policy.device=cpu"]


def check_same_settings(path: Path, settings: dict, parser: argparse.ArgumentParser) -> None:
    """A resumed bench must run what the first one ran (the policies may differ)."""
    if not path.is_file():
        print(f"--resume: {path} is absent (a workdir of an older bench/learning.py): its settings are not checked",
              flush=True)
        return
    changed = {k: (v, settings.get(k)) for k, v in json.loads(path.read_text()).items() if settings.get(k) != v}
    if changed:
        parser.error("--resume: these settings differ from the first run's (first, now): " +
                     ", ".join(f"{k}: {a!r}, {b!r}" for k, (a, b) in changed.items()))


def image_size(text: str) -> tuple[int, int]:
    """`128` -> (128, 128); `192x256` -> (192, 256)."""
    sides = text.lower().split("x")
    if len(sides) not in (1, 2) or not all(side.isdigit() for side in sides):
        raise argparse.ArgumentTypeError(f"expected SIDE or HEIGHTxWIDTH in pixels, found {text!r}")
    return int(sides[0]), int(sides[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", choices=sorted(ENVIRONMENTS), default="libero")
    parser.add_argument("--suite", default="libero_object", help="LIBERO suite")
    parser.add_argument("--task", default="0", help="LIBERO task id, or an ALOHA task: transfer_cube | insertion")
    parser.add_argument("--episodes", type=int, default=20, help="expert demonstrations")
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--eval-every", type=int, default=1000, help="checkpoint, held-out and simulator eval period")
    parser.add_argument("--eval-episodes", type=int, default=20)
    parser.add_argument("--eval-batch", type=int, default=1,
                        help="simulators stepped in parallel processes by lerobot-eval (--eval.batch_size); LIBERO "
                             "still starts episode i at init state i")
    parser.add_argument("--eval-split", type=float, default=0.1, help="share of the episodes held out")
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--chunk", type=int, default=10)
    parser.add_argument("--size", type=int, default=128, help="camera size recorded and simulated (LIBERO)")
    parser.add_argument("--policy-size", type=image_size, default=(128, 128),
                        help="VLAct's --policy.image_size: SIDE, or HEIGHTxWIDTH (ALOHA's 480 x 640 keeps its "
                             "aspect at 192x256)")
    parser.add_argument("--max-steps", type=int, default=280, help="LIBERO episode length")
    parser.add_argument("--policies", nargs="+", default=["vlact", "act"], choices=["vlact", "act"])
    parser.add_argument("--state", action=argparse.BooleanOptionalAction, default=True,
                        help="VLAct's OFT head reads observation.state (--policy.oft_use_state), as ACT does")
    parser.add_argument("--image-readout", type=int, default=0,
                        help="VLAct's OFT head also reads the image tokens through a readout of this rank "
                             "(--policy.oft_image_readout; 0: the paper's OFT)")
    parser.add_argument("--layout", action="store_true",
                        help="VLAct predicts in the paper's 20-dim layout (--policy.action_layout=true with the env's "
                             "built-in embodiment) instead of the dataset's native dims with LeRobot's normaliser")
    parser.add_argument("--backbone-size", default="tiny", help="vlact-make-tiny-backbone --size")
    parser.add_argument("--backbone-lr", type=float, default=1e-4,
                        help="VLAct's --policy.optimizer_lr_backbone (the heads learn at 1e-3)")
    parser.add_argument("--data", type=Path, help="an existing recording of this env and task (else one is recorded)")
    parser.add_argument("--workdir", type=Path, required=True, help="a new folder for data, runs and results")
    parser.add_argument("--resume", action="store_true",
                        help="continue --workdir: finished trainings and evaluations are kept, the rest is run")
    args = parser.parse_args()
    if args.env == "aloha" and args.task not in ALOHA_TASKS:
        parser.error(f"--task: expected one of {sorted(ALOHA_TASKS)} for --env aloha, found {args.task!r}")
    settings = {k: str(v) for k, v in vars(args).items() if k not in ("policies", "resume")}
    if args.data is not None and not (args.data / "meta" / "info.json").is_file():
        parser.error(f"--data: expected a LeRobot dataset root (meta/info.json), found none under {args.data}")
    if args.workdir.exists() and not args.resume:
        parser.error(f"--workdir: expected a new folder, found {args.workdir} (results are never overwritten; "
                     "--resume continues it)")
    if args.resume:
        check_same_settings(args.workdir / "settings.json", settings, parser)
    logs = args.workdir / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    (args.workdir / "settings.json").write_text(json.dumps(settings, indent=1))
    data, backbone = args.data or args.workdir / f"{args.env}_demo", args.workdir / "tiny_backbone"
    if not (data / "meta" / "info.json").is_file():
        record(args, data, logs)
    if not (backbone / "config.json").is_file():
        run([str(BIN / "vlact-make-tiny-backbone"), str(backbone), "--size", args.backbone_size], logs / "backbone.log")
    results = {"args": {k: str(v) for k, v in vars(args).items()}, "policies": {},
               "blind_start_l1": blind_start_l1(data, args.eval_split, args.chunk)}
    for name in args.policies:
        out = args.workdir / name
        timing = out / "train_seconds.txt"  # written once training has finished: a resumed bench reuses the run
        if out.exists() and not timing.is_file():
            raise SystemExit(f"{out}: an unfinished training (no {timing.name}); remove it to train {name} again")
        if not timing.is_file():
            seconds = run([str(BIN / "lerobot-train"), *policy_flags(args, backbone)[name],
                           *train_flags(args, data, out)], logs / f"train_{name}.log")
            timing.write_text(f"{seconds:.0f}\n")
        points = []
        for checkpoint in sorted((out / "checkpoints").glob("[0-9]*")):
            model = checkpoint / "pretrained_model"
            if not (checkpoint / "eval" / "eval_info.json").is_file():
                run([str(BIN / "lerobot-eval"), f"--policy.path={model}", *eval_flags(args),
                     f"--output_dir={checkpoint / 'eval'}"], logs / f"eval_{name}_{checkpoint.name}.log")
            overall = json.loads((checkpoint / "eval" / "eval_info.json").read_text())["overall"]
            every_frame, episode_start = held_out_l1(model, data, args.eval_split)
            points.append({"step": int(checkpoint.name), "success": overall["pc_success"],
                           "held_out_l1": every_frame, "held_out_start_l1": episode_start, "checkpoint": str(model)})
            print(f"{name} step {points[-1]['step']}: success {eval_rate_text(overall)}, "
                  f"held-out L1 {every_frame:.4f} (episode start {episode_start:.4f})", flush=True)
        results["policies"][name] = {"train_seconds": float(timing.read_text()), "points": points}
    (args.workdir / "results.json").write_text(json.dumps(results, indent=1))
    write_report(results, args.workdir)
    print((args.workdir / "results.md").read_text())


if __name__ == "__main__":
    main()
