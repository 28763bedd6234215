"""Scratch inputs for tests/probes/reliability_probes.py, made as a user would make them.

Under one scratch folder: the tiny backbone (written by `vlact-make-tiny-backbone`), LeRobot
datasets shaped like LIBERO's and AgileX's (lerobot_vlact/testing/datasets_like.py, `LeRobotDataset.create`), one
with NaN actions and one with inf state, a mixture built by `vlact-build-mixture`, a checkpoint
trained by `lerobot-train` from a backbone folder typed relative to the run's working directory,
a run folder in starVLA's released layout, and a LLaVA-style caption set. A setup step that
fails stops the bench: a probe is only meaningful on good inputs.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]

import lerobot_policy_vlact  # noqa: F401  (as LeRobot's CLIs do first: quiets the torchcodec probe)
from lerobot_vlact.testing.datasets_like import agilex_actions, agilex_like, libero_actions, libero_like, write_dataset

BIN = Path(sys.executable).parent
ENV = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_DATASETS_OFFLINE": "1", "TOKENIZERS_PARALLELISM": "false",
       "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
LIBERO_CAMERAS = {"observation.images.image": "observation.images.cam0",
                  "observation.images.image2": "observation.images.cam1"}
AGILEX_CAMERAS = {"observation.images.cam_high": "observation.images.cam0",
                  "observation.images.cam_left_wrist": "observation.images.cam1"}
SMALL_POLICY = ["--policy.dtype=float32", "--policy.device=cpu", "--policy.push_to_hub=false", "--policy.chunk_size=4",
                "--policy.n_action_steps=4", "--policy.oft_hidden_dim=32", "--policy.image_size=[32,32]",
                "--policy.pi_width=32", "--policy.pi_depth=2", "--policy.pi_heads=4", "--policy.pi_kv_heads=2",
                "--policy.pi_head_dim=8", "--policy.pi_mlp_dim=64",
                "--policy.gr00t_width=32", "--policy.gr00t_depth=2", "--policy.gr00t_heads=4"]
TRAIN_LOOP = ["--steps=1", "--batch_size=2", "--num_workers=0", "--save_freq=1", "--log_freq=1", "--wandb.enable=false"]


def cli(name: str) -> str:
    return str(BIN / name)


def run_setup(cmd: list[str], cwd: Path | None = None, timeout: int = 600) -> str:
    """A setup command that must succeed; its output."""
    result = subprocess.run(cmd, env=ENV, cwd=cwd, capture_output=True, text=True, timeout=timeout)
    output = result.stdout + result.stderr
    if result.returncode != 0:
        raise RuntimeError(f"setup failed: {' '.join(cmd)}\nexit {result.returncode}\n{output[-4000:]}")
    return output


def digest(path: Path) -> str | None:
    """sha256 of a file, or of a folder's relative names and bytes; None when the path is absent."""
    if not path.exists():
        return None
    sha = hashlib.sha256()
    for item in [path] if path.is_file() else sorted(path.rglob("*")):
        sha.update(item.relative_to(path).as_posix().encode() if path.is_dir() else b"")
        sha.update(item.read_bytes() if item.is_file() else b"<dir>")
    return sha.hexdigest()


def write_yaml(path: Path, data) -> Path:
    import yaml

    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


@dataclass
class Fixtures:
    scratch: Path
    tiny: Path  # backbone folder
    libero: Path  # LIBERO-shaped, 2 episodes x 12 frames, 64x64 images
    libero_long: Path  # the same with 2 x 60 frames (a build long enough to interrupt)
    agilex: Path  # AgileX-shaped, video cameras
    libero_14d: Path  # LIBERO's cameras and state, AgileX's 14-dim actions
    nan: Path  # LIBERO-shaped, episode 1 frames 0-3 with a NaN action dim
    inf_state: Path  # LIBERO-shaped, episode 0 frame 5 with an inf state value
    mixture: Path  # built by vlact-build-mixture from libero + agilex
    work: Path  # the training run's working directory (holds my_backbone/ and run/)
    checkpoint: Path  # work/run/checkpoints/last/pretrained_model (absolute)
    reference_png: Path  # vlact-plot-actions of the checkpoint, run in `work`
    starvla: Path  # <run>/checkpoints/steps_10_pytorch_model.pt
    captions: Path  # captions/captions.json, 4 LLaVA samples with images img0..img3.png

    def mixture_spec(self, root: Path, libero: Path | None = None) -> dict:
        return {"repo_id": "local/mixture", "root": str(root), "image_size": [32, 32], "chunk_size": 4,
                "cameras": ["observation.images.cam0", "observation.images.cam1"],
                "sources": [
                    {"root": str(libero or self.libero), "repo_id": "local/libero", "embodiment": "franka_libero",
                     "weight": 2, "cameras": dict(LIBERO_CAMERAS)},
                    {"root": str(self.agilex), "repo_id": "local/agilex", "embodiment": "agilex", "weight": 1,
                     "cameras": dict(AGILEX_CAMERAS)}]}


def _set_parquet_value(root: Path, key: str, row: int, dim: int, value: float) -> None:
    """Edit one value of a dataset's parquet data in place (a recording glitch after the fact)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = next((root / "data").rglob("*.parquet"))
    table = pq.read_table(path)
    column = table.column(key).to_pylist()
    column[row][dim] = value
    field = table.schema.field(key)
    table = table.set_column(table.schema.get_field_index(key), key, pa.array(column, type=field.type))
    pq.write_table(table, path)


def _starvla_run(folder: Path, tiny: Path) -> Path:
    """A run folder as starVLA's trainer leaves it: config.yaml naming the base VLM, the state dict
    (backbone under qwen_vl_interface.model., head under action_model.) in checkpoints/."""
    import torch
    from transformers import Qwen3VLForConditionalGeneration

    model = Qwen3VLForConditionalGeneration.from_pretrained(tiny)
    state = {f"qwen_vl_interface.model.{k}": v for k, v in model.state_dict().items()}
    state["action_model.model.fc2.weight"] = torch.randn(7, 8)
    (folder / "checkpoints").mkdir(parents=True)
    torch.save(state, folder / "checkpoints" / "steps_10_pytorch_model.pt")
    (folder / "config.yaml").write_text(f"framework:\n  name: QwenOFT\n  qwenvl:\n    base_vlm: {tiny}\n")
    return folder / "checkpoints" / "steps_10_pytorch_model.pt"


def _captions(folder: Path) -> Path:
    from PIL import Image

    folder.mkdir(parents=True)
    texts = ["a red bowl on a wooden table", "a robot arm opens the drawer", "the black bowl is next to the plate",
             "a stove with a pot on top"]
    rows = []
    for i, text in enumerate(texts):
        pixels = np.random.default_rng(i).integers(0, 255, (40, 56, 3), dtype=np.uint8)
        Image.fromarray(pixels).save(folder / f"img{i}.png")
        turns = [{"from": "human", "value": "<image>\nDescribe the image."}, {"from": "gpt", "value": text}]
        rows.append({"image": f"img{i}.png", "conversations": turns})
    (folder / "captions.json").write_text(json.dumps(rows, indent=1))
    return folder / "captions.json"


def make_fixtures(scratch: Path, log=print) -> Fixtures:
    data = scratch / "data"
    log("setup: tiny backbone (vlact-make-tiny-backbone)")
    tiny = scratch / "tiny_vlm"
    run_setup([cli("vlact-make-tiny-backbone"), str(tiny)])
    log("setup: datasets (LeRobotDataset.create)")
    tasks = ("put the alphabet soup in the basket", "pick up the ketchup and place it in the basket")
    libero = libero_like(data / "libero", tasks=tasks, steps=12, size=(64, 64))
    libero_long = libero_like(data / "libero_long", tasks=tasks, steps=60, size=(64, 64))
    agilex = agilex_like(data / "agilex", tasks=("fold the towel", "stack the cups"), steps=12)
    rng = np.random.default_rng(1)
    libero_14d = write_dataset(data / "libero_14d", cameras=list(LIBERO_CAMERAS), size=(64, 64), fps=10,
                               robot_type="agilex", episodes=[(agilex_actions(12, rng), t) for t in tasks], state_dim=8,
                               video=False)
    rng = np.random.default_rng(0)
    episodes = [(libero_actions(12, rng), tasks[0]), (libero_actions(12, rng), tasks[1])]
    episodes[1][0][:4, 2] = np.nan  # a third of episode 1's actions
    nan = write_dataset(data / "libero_nan", cameras=list(LIBERO_CAMERAS), size=(64, 64), fps=10, robot_type="panda",
                        episodes=episodes, state_dim=8, video=False)
    inf_state = libero_like(data / "libero_inf_state", tasks=tasks, steps=12, size=(64, 64))
    _set_parquet_value(inf_state, "observation.state", row=5, dim=3, value=float("inf"))

    work = scratch / "work"
    fx = Fixtures(scratch, tiny, libero, libero_long, agilex, libero_14d, nan, inf_state, scratch / "mixture", work,
                  work / "run" / "checkpoints" / "last" / "pretrained_model", scratch / "reference_actions.png",
                  Path(), Path())
    log("setup: mixture (vlact-build-mixture)")
    run_setup([cli("vlact-build-mixture"), str(write_yaml(scratch / "mixture.yaml", fx.mixture_spec(fx.mixture)))])
    log("setup: checkpoint (lerobot-train from the relative backbone folder my_backbone/)")
    fx.work.mkdir()
    shutil.copytree(tiny, fx.work / "my_backbone")
    run_setup([cli("lerobot-train"), "--policy.type=vlact", "--policy.vlm_name_or_path=my_backbone", *SMALL_POLICY,
               "--dataset.repo_id=local/libero", f"--dataset.root={libero}", "--output_dir=run", *TRAIN_LOOP],
              cwd=fx.work)
    run_setup([cli("vlact-plot-actions"), f"--policy.path={fx.checkpoint}", "--dataset.repo_id=local/libero",
               f"--dataset.root={libero}", "--episode=1", f"--output={fx.reference_png}"], cwd=fx.work)
    log("setup: starVLA run folder, caption set")
    fx.starvla = _starvla_run(scratch / "starvla_run", tiny)
    fx.captions = _captions(scratch / "captions")
    return fx
