"""`vlact-make-demo-captions OUT_DIR --dataset ROOT`: a small LLaVA-style caption set for the demo.

The paper co-trains on LLaVA-ReCap-CC3M; offline, the demo captions frames of its own LIBERO
recording instead: every `--every`-th frame of the first camera becomes `OUT_DIR/images/NNNNN.png`
and one sample of `OUT_DIR/captions.json` in the LLaVA conversation format
(`--policy.caption_data=OUT_DIR/captions.json`), captioned with the episode's task.
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

import numpy as np
from PIL import Image


def make_demo_captions(out_dir: Path, dataset_root: Path, every: int = 10, overwrite: bool = False) -> Path:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    out_dir = Path(out_dir)
    if out_dir.exists() and any(out_dir.iterdir()):
        if not overwrite:
            raise FileExistsError(f"{out_dir} is not empty; pass --overwrite to replace it")
        shutil.rmtree(out_dir)
    dataset = LeRobotDataset(f"local/{Path(dataset_root).name}", root=dataset_root)
    camera = dataset.meta.camera_keys[0]
    (out_dir / "images").mkdir(parents=True, exist_ok=True)
    rows = []
    for index in range(0, len(dataset), every):
        item = dataset[index]
        pixels = (item[camera].permute(1, 2, 0).numpy() * 255).round().clip(0, 255).astype(np.uint8)
        name = f"images/{index:05d}.png"
        Image.fromarray(pixels).save(out_dir / name)
        rows.append({"image": name, "conversations": [
            {"from": "human", "value": "<image>\nDescribe the image."},
            {"from": "gpt", "value": f"A robot arm at a table, about to {item['task'].rstrip('.')}."},
        ]})
    path = out_dir / "captions.json"
    path.write_text(json.dumps(rows, indent=1))
    return path


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out_dir", type=Path)
    parser.add_argument("--dataset", type=Path, required=True, help="a local LeRobot dataset root")
    parser.add_argument("--every", type=int, default=10, help="caption every n-th frame")
    parser.add_argument("--overwrite", action="store_true")
    args = parser.parse_args(argv)
    path = make_demo_captions(args.out_dir, args.dataset, args.every, args.overwrite)
    print(f"wrote {len(json.loads(path.read_text()))} caption samples to {path}")
