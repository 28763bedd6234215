"""`vlact-plot-actions --policy.path=P --dataset.repo_id=R [--dataset.root=D] --episode=N`: a PNG of
predicted versus ground-truth actions, one panel per action dimension, over one episode.

The policy runs as in evaluation: a chunk is predicted from the frame where it starts and its
first `n_action_steps` actions are drawn; ground truth is the dataset's native action.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from lerobot_vlact.feature_names import feature_names


def dimension_labels(features: dict, dims: int) -> list[str]:
    """The panel label of each action dimension: the dataset's `features["action"]["names"]` (a
    list, or LeRobot's older {"motors": [...]} form), `dim i` only where it names none."""
    names = feature_names(features.get("action"))
    if names is None:
        return [f"dim {d}" for d in range(dims)]
    if len(names) != dims:
        raise ValueError(f"features['action']['names']: expected {dims} names (one per action dimension), "
                         f"found {len(names)}: {names}")
    return names


def predict_episode(policy_path: str, repo_id: str, root: str | None, episode: int
                    ) -> tuple[np.ndarray, np.ndarray, str, list[str]]:
    """(T, d) predicted and (T, d) ground-truth native actions, the episode's task, and the d
    dimension labels."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_vlact import VLActPolicy

    dataset = LeRobotDataset(repo_id, root=root)
    if not 0 <= episode < dataset.meta.total_episodes:
        raise ValueError(f"--episode: expected 0..{dataset.meta.total_episodes - 1} for {repo_id}, found {episode}")
    info = dataset.meta.episodes[episode]
    start, stop = info["dataset_from_index"], info["dataset_to_index"]
    policy = VLActPolicy.from_pretrained(policy_path)
    policy.eval()
    pre, post = make_pre_post_processors(policy.config, pretrained_path=policy_path)
    keys = [k for k in policy.config.input_features] + ["task"]
    predicted, truth = [], []
    with torch.no_grad():
        for t in range(start, stop, policy.config.n_action_steps):
            frame = dataset[t]
            batch = pre({k: frame[k] for k in keys if k in frame})
            chunk = policy.predict_action_chunk(batch)[0, : policy.config.n_action_steps]
            predicted.extend(post(step[None])[0].cpu().numpy() for step in chunk)
        for t in range(start, stop):
            truth.append(dataset[t]["action"].numpy())
    truth = np.stack(truth)
    return (np.stack(predicted)[: stop - start], truth, info["tasks"][0],
            dimension_labels(dataset.meta.features, truth.shape[1]))


def plot(predicted: np.ndarray, truth: np.ndarray, title: str, out: Path, labels: list[str] | None = None) -> Path:
    """One panel per dimension, its y-label from `labels` (default `dim i`)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    dims = truth.shape[1]
    labels = labels or [f"dim {d}" for d in range(dims)]
    fig, axes = plt.subplots(dims, 1, figsize=(8, 1.6 * dims), sharex=True, squeeze=False)
    for d, ax in enumerate(axes[:, 0]):
        ax.plot(truth[:, d], label="ground truth", color="black", linewidth=1.2)
        ax.plot(predicted[:, d], label="predicted", color="tab:orange", linewidth=1.0)
        ax.set_ylabel(labels[d])
    axes[0, 0].legend(loc="upper right", fontsize=7)
    axes[-1, 0].set_xlabel("frame")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=80)
    plt.close(fig)
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy.path", dest="policy_path", required=True)
    parser.add_argument("--dataset.repo_id", dest="repo_id", required=True)
    parser.add_argument("--dataset.root", dest="root", default=None)
    parser.add_argument("--episode", type=int, default=0)
    parser.add_argument("--output", type=Path, default=None, help="PNG path (default: actions_episode_N.png)")
    args = parser.parse_args(argv)
    predicted, truth, task, labels = predict_episode(args.policy_path, args.repo_id, args.root, args.episode)
    out = plot(predicted, truth, f"{args.repo_id} episode {args.episode}: {task}",
               args.output or Path(f"actions_episode_{args.episode}.png"), labels)
    print(f"wrote {out} ({truth.shape[1]} action dims, {truth.shape[0]} frames)")
