"""The held-out action error of any LeRobot policy checkpoint, measured the same way for VLAct and ACT.

The held-out episodes are LeRobot's (`--dataset.eval_split`: the last ceil(n * split) episodes of
each task). Per frame, the policy's predicted chunk (`predict_action_chunk`, through the
checkpoint's own pre- and postprocessor) is compared with the recorded actions of the next
chunk_size steps; the error is the mean |predicted - recorded| over every unpadded element, in the
dataset's action units. The same error over each held-out episode's first frame alone is the
episode-start error: there every episode of a scripted task has the same robot state, so only the
images tell where the object is.
"""

from __future__ import annotations

import math
from pathlib import Path

import torch
from lerobot.configs.policies import PreTrainedConfig
from lerobot.datasets.factory import resolve_delta_timestamps
from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
from lerobot.policies.factory import get_policy_class, make_pre_post_processors

import lerobot_vlact.policies.vlact  # noqa: F401  (registers --policy.type=vlact, as LeRobot's plugin discovery does)


def held_out_episodes(meta: LeRobotDatasetMetadata, split: float) -> list[int]:
    if "tasks" not in meta.episodes.column_names:  # LeRobot's own split reads it too, and fails with a KeyError
        raise ValueError(f"{meta.root}/meta/episodes: expected a 'tasks' column (LeRobot's --dataset.eval_split "
                         f"groups episodes by task), found {meta.episodes.column_names[:4]}...; LeRobot 0.6.1's "
                         "lerobot-edit-dataset convert_image_to_video writes episodes without it")
    by_task: dict[str, list[int]] = {}
    for episode, tasks in enumerate(meta.episodes["tasks"]):
        by_task.setdefault(tasks[0] if tasks else "", []).append(episode)
    return [e for episodes in by_task.values() for e in episodes[len(episodes) - math.ceil(len(episodes) * split):]]


def episode_starts(config, data: Path, split: float) -> tuple[LeRobotDataset, list[int], list[int], list[int]]:
    """The dataset at `data` with `config`'s action chunks, each episode's first frame index, and
    its training and held-out episodes (LeRobot's `--dataset.eval_split`)."""
    meta = LeRobotDatasetMetadata(f"local/{data.name}", root=data)
    dataset = LeRobotDataset(f"local/{data.name}", root=data, delta_timestamps=resolve_delta_timestamps(config, meta))
    starts = [int(index) for index in meta.episodes["dataset_from_index"]]
    held = held_out_episodes(meta, split)
    return dataset, starts, [e for e in range(len(starts)) if e not in held], held


@torch.no_grad()
def held_out_l1(checkpoint: Path, data: Path, split: float, batch_size: int = 8) -> tuple[float, float]:
    """(held-out L1 over every frame, over each held-out episode's first frame)."""
    config = PreTrainedConfig.from_pretrained(checkpoint)
    policy = get_policy_class(config.type).from_pretrained(checkpoint).eval()
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(checkpoint))
    meta = LeRobotDatasetMetadata(f"local/{data.name}", root=data)
    dataset = LeRobotDataset(f"local/{data.name}", root=data, episodes=held_out_episodes(meta, split),
                             delta_timestamps=resolve_delta_timestamps(policy.config, meta))
    total, count, start_total, start_count = 0.0, 0, 0.0, 0
    for batch in torch.utils.data.DataLoader(dataset, batch_size=batch_size, shuffle=False):
        recorded, pad = batch["action"].clone(), batch["action_is_pad"].clone()
        for key in meta.camera_keys:
            if batch[key].dtype == torch.uint8:  # as lerobot-train converts decoded frames
                batch[key] = batch[key].float() / 255.0
        predicted = post(policy.predict_action_chunk(pre(batch)))[:, : recorded.shape[1]]
        valid = ~pad[..., None].expand_as(recorded)
        error = (predicted - recorded).abs()
        total += error[valid].sum().item()
        count += int(valid.sum())
        start = valid & (batch["frame_index"] == 0).view(-1, 1, 1)
        start_total += error[start].sum().item()
        start_count += int(start.sum())
    return total / max(count, 1), start_total / max(start_count, 1)


def blind_start_l1(data: Path, split: float, chunk: int) -> float:
    """The episode-start error of a policy that ignores the images: the training episodes' mean
    first chunk against each held-out episode's first `chunk` recorded actions, in action units."""
    meta = LeRobotDatasetMetadata(f"local/{data.name}", root=data)
    held_out = set(held_out_episodes(meta, split))
    frames = LeRobotDataset(f"local/{data.name}", root=data).hf_dataset.with_format("torch")
    starts: dict[bool, list[torch.Tensor]] = {True: [], False: []}
    for episode, first, last in zip(meta.episodes["episode_index"], meta.episodes["dataset_from_index"],
                                    meta.episodes["dataset_to_index"]):
        starts[episode in held_out].append(frames[first:min(last, first + chunk)]["action"])
    length = min(len(a) for a in starts[True] + starts[False])
    mean = torch.stack([a[:length] for a in starts[False]]).mean(0)
    return torch.stack([(a[:length] - mean).abs().mean() for a in starts[True]]).mean().item()
