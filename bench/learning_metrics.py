"""The held-out action error of any LeRobot policy checkpoint, measured the same way for VLAct and ACT.

The held-out episodes are LeRobot's (`--dataset.eval_split`: the last ceil(n * split) episodes of
each task). Per frame, the policy's predicted chunk (`predict_action_chunk`, through the
checkpoint's own pre- and postprocessor) is compared with the recorded actions of the next
chunk_size steps; the error is the mean |predicted - recorded| over every unpadded element, in the
dataset's action units.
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
    by_task: dict[str, list[int]] = {}
    for episode, tasks in enumerate(meta.episodes["tasks"]):
        by_task.setdefault(tasks[0] if tasks else "", []).append(episode)
    return [e for episodes in by_task.values() for e in episodes[len(episodes) - math.ceil(len(episodes) * split):]]


@torch.no_grad()
def held_out_l1(checkpoint: Path, data: Path, split: float, batch_size: int = 8) -> float:
    config = PreTrainedConfig.from_pretrained(checkpoint)
    policy = get_policy_class(config.type).from_pretrained(checkpoint).eval()
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(checkpoint))
    meta = LeRobotDatasetMetadata(f"local/{data.name}", root=data)
    dataset = LeRobotDataset(f"local/{data.name}", root=data, episodes=held_out_episodes(meta, split),
                             delta_timestamps=resolve_delta_timestamps(policy.config, meta))
    total, count = 0.0, 0
    for batch in torch.utils.data.DataLoader(dataset, batch_size=batch_size, shuffle=False):
        recorded, pad = batch["action"].clone(), batch["action_is_pad"].clone()
        for key in meta.camera_keys:
            if batch[key].dtype == torch.uint8:  # as lerobot-train converts decoded frames
                batch[key] = batch[key].float() / 255.0
        predicted = post(policy.predict_action_chunk(pre(batch)))[:, : recorded.shape[1]]
        valid = ~pad[..., None].expand_as(recorded)
        total += (predicted - recorded).abs()[valid].sum().item()
        count += int(valid.sum())
    return total / max(count, 1)
