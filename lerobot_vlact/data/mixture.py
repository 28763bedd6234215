"""`vlact-build-mixture MIXTURE.yaml`: several robots' LeRobot datasets -> one pre-training dataset.

LeRobot 0.6.1 trains on exactly one dataset, so the mixture is written as one LeRobotDataset
(`LeRobotDataset.create` / `add_frame`) that stock `lerobot-train --policy.type=vlact` reads:
- cameras renamed to the mixture's shared names and resized to `image_size`;
- `action` in the 20-dim layout after the cleaning rules (NaN where a slot or step is unsupervised);
- `observation.state` zero-padded to the widest source;
- `observation.vlact_embodiment` (the frame's index in the embodiment table) and
  `observation.vlact_sample_weight` (mixture weight; 0 for a discarded chunk), read by the
  policy (never normalised: they are not policy input features);
- `meta/vlact_mixture.json`: the embodiment table, the sources and the cleaning report.

Mixture weights are honoured as per-frame loss weights: a source with weight w and n kept
frames gets w / sum(w) * N / n on each, so under LeRobot's uniform sampling every source's share
of the loss is w / sum(w) (paper: dual-arm : single-arm = 1 : 2).

MIXTURE.yaml:
    repo_id: local/vlact_mixture
    root: outputs/mixture           # must not exist yet
    image_size: [224, 224]
    chunk_size: 50                  # the policy's chunk, for the chunk-discard rule
    cameras: [observation.images.cam0, observation.images.cam1]
    sources:
      - repo_id: local/franka_data  # and/or root: /data/franka_data
        embodiment: franka          # a built-in name or an embodiment file
        weight: 2
        cameras: {observation.images.image: observation.images.cam0, observation.images.wrist: observation.images.cam1}
"""

from __future__ import annotations

import argparse
import json
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch.nn.functional as F

from lerobot_vlact.embodiments import LAYOUT_DIM, Embodiment, get_embodiment
from lerobot_vlact.policies.vlact.configuration_vlact import MIXTURE_FILE
from lerobot_vlact.policies.vlact.layout_batch import EMBODIMENT_KEY, WEIGHT_KEY, embodiment_spec

from .cleaning import GripperBounds, clean_episode, is_valid_task


@dataclass
class Source:
    dataset: object  # LeRobotDataset
    name: str
    embodiment: Embodiment
    weight: float
    cameras: dict[str, str]


def _open_sources(spec: dict) -> list[Source]:
    """Every source opened and checked before anything is written."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    shared = list(spec.get("cameras", []))
    sources = []
    for index, entry in enumerate(spec.get("sources") or []):
        where = f"sources[{index}]"
        if "repo_id" not in entry and "root" not in entry:
            raise ValueError(f"{where}: expected 'repo_id' and/or 'root', found {sorted(entry)}")
        embodiment = get_embodiment(str(entry.get("embodiment", "")))
        repo_id = entry.get("repo_id", f"local/{Path(entry['root']).name}")
        dataset = LeRobotDataset(repo_id, root=entry.get("root"))
        action_dim = dataset.meta.features["action"]["shape"][0]
        if action_dim != embodiment.action_dim:
            raise ValueError(
                f"{where} ({repo_id}): embodiment '{embodiment.name}' expects {embodiment.action_dim}-dim "
                f"actions, the dataset has {action_dim}"
            )
        cameras = dict(entry.get("cameras") or {})
        for source_key, target in cameras.items():
            if source_key not in dataset.meta.camera_keys:
                raise KeyError(f"{where} ({repo_id}): camera '{source_key}' not in the dataset, which has {dataset.meta.camera_keys}")
            if target not in shared:
                raise KeyError(f"{where} ({repo_id}): camera target '{target}' is not one of the mixture's cameras {shared}")
        missing = sorted(set(shared) - set(cameras.values()))
        if missing:
            raise KeyError(f"{where} ({repo_id}): no source camera mapped to {missing}")
        weight = float(entry.get("weight", 1.0))
        if weight <= 0:
            raise ValueError(f"{where} ({repo_id}): weight must be > 0, found {weight}")
        sources.append(Source(dataset, repo_id, embodiment, weight, cameras))
    if not sources or not shared:
        raise ValueError("mixture: expected at least one source and one shared camera name")
    return sources


def _state_dim(source: Source) -> int:
    feature = source.dataset.meta.features.get("observation.state")
    return feature["shape"][0] if feature else 0


def _episode_ranges(dataset) -> list[tuple[int, int, str]]:
    episodes = dataset.meta.episodes
    return [(e["dataset_from_index"], e["dataset_to_index"], e["tasks"][0]) for e in episodes]


def build_mixture(spec: dict) -> dict:
    """Write the mixture described by `spec` (the YAML's content); returns the report."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = Path(spec["root"])
    if root.exists():
        raise FileExistsError(f"mixture root {root} already exists; nothing written")
    sources = _open_sources(spec)
    height, width = spec.get("image_size", [224, 224])
    chunk = int(spec.get("chunk_size", 50))
    table: list[Embodiment] = []
    for source in sources:
        if source.embodiment not in table:
            table.append(source.embodiment)
    state_dim = max(_state_dim(s) for s in sources)

    # Pass 1: clean every source, so per-frame weights can honour the mixture weights.
    cleaned, report = [], {}
    for source in sources:
        actions = np.asarray(source.dataset.hf_dataset.with_format("numpy")["action"], dtype=np.float64)
        grippers = [i for i, k in enumerate(source.embodiment.kinds) if k == "gripper"]
        bounds = GripperBounds.fit(actions[:, grippers].reshape(-1)) if grippers else None
        counts: Counter = Counter()
        episodes = []
        for start, stop, task in _episode_ranges(source.dataset):
            if not is_valid_task(task):
                counts["episodes_dropped_task"] += 1
                counts["steps_dropped_task"] += stop - start
                continue
            layout, valid, rule_counts = clean_episode(actions[start:stop], source.embodiment,
                                                       source.dataset.meta.fps, chunk, bounds)
            counts.update(rule_counts)
            episodes.append((start, stop, task, layout, valid))
        kept = sum(int(e[4].sum()) for e in episodes)
        counts["episodes_kept"] = len(episodes)
        counts["samples_kept"] = kept
        report[source.name] = dict(counts)
        cleaned.append((source, episodes, kept))
    total_weight = sum(s.weight for s in sources)
    total_kept = sum(kept for _, _, kept in cleaned)

    features = {cam: {"dtype": "image", "shape": (height, width, 3), "names": ["height", "width", "channels"]}
                for cam in spec["cameras"]}
    features["action"] = {"dtype": "float32", "shape": (LAYOUT_DIM,), "names": None}
    if state_dim:
        features["observation.state"] = {"dtype": "float32", "shape": (state_dim,), "names": None}
    features[EMBODIMENT_KEY] = {"dtype": "float32", "shape": (1,), "names": None}
    features[WEIGHT_KEY] = {"dtype": "float32", "shape": (1,), "names": None}
    output = LeRobotDataset.create(repo_id=spec["repo_id"], fps=sources[0].dataset.meta.fps, features=features,
                                   root=root, robot_type="vlact_mixture", use_videos=False)
    try:
        for source, episodes, kept in cleaned:
            frame_weight = source.weight / total_weight * total_kept / max(kept, 1)
            embodiment_id = float(table.index(source.embodiment))
            for start, stop, task, layout, valid in episodes:
                for offset, index in enumerate(range(start, stop)):
                    item = source.dataset[index]
                    frame = {"task": task, "action": layout[offset],
                             EMBODIMENT_KEY: np.array([embodiment_id], dtype=np.float32),
                             WEIGHT_KEY: np.array([frame_weight if valid[offset] else 0.0], dtype=np.float32)}
                    for source_key, target in source.cameras.items():
                        image = F.interpolate(item[source_key][None].float(), size=(height, width),
                                              mode="bilinear", antialias=True, align_corners=False)[0]
                        frame[target] = (image.clamp(0, 1).permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
                    if state_dim:
                        state = np.zeros(state_dim, dtype=np.float32)
                        if "observation.state" in item:
                            native = item["observation.state"].numpy()
                            state[: native.shape[0]] = native
                        frame["observation.state"] = state
                    output.add_frame(frame)
                output.save_episode()
    finally:
        output.finalize()
    info = {"embodiments": [embodiment_spec(e) for e in table],
            "sources": [{"name": s.name, "embodiment": s.embodiment.name, "weight": s.weight} for s in sources],
            "report": report}
    (root / "meta" / MIXTURE_FILE).write_text(json.dumps(info, indent=2))
    return info


def main(argv: list[str] | None = None) -> None:
    import yaml

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("mixture", type=Path, help="mixture YAML (see the module docstring)")
    args = parser.parse_args(argv)
    info = build_mixture(yaml.safe_load(args.mixture.read_text()))
    print("cleaning report (per source):")
    for name, counts in info["report"].items():
        print(f"  {name}: " + ", ".join(f"{k}={v}" for k, v in sorted(counts.items())))
    print(f"embodiments: {[e['name'] for e in info['embodiments']]}")

