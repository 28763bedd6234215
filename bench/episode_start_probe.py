"""Where along the image path does a policy lose the object's place? A ridge-regression probe.

At each episode's first frame a scripted task's robot state is the same in every episode, so only
the image tells where the object is. This fits, on the training episodes' first frames, a ridge
regression from three stages of a VLAct checkpoint's image path to one recorded action (dim
`--dim` at step `--step` of the episode), and reports its error on the held-out episodes
(LeRobot's `--dataset.eval_split`) beside predicting the training mean:
- the first camera's image resized to `--policy.image_size` (pixels);
- that image's vision tower output tokens, flattened (their order keeps each token's place);
- the backbone's last hidden states at the action-query positions (what the OFT head reads).
A stage that predicts far better than the mean carries the object's place; where the error returns
to the mean's, the place is lost. Beside each error it prints the stage's spread across episodes
(`token_spread`): how far the token that differs most between episodes differs, relative to the
stage's typical token. A ridge regression standardises every feature, so it reads a spread of 1% as
well as one of 50%; gradient descent on the OFT head does not. `--fresh` probes the checkpoint's
architecture at its random initial weights instead (the backbone at `vlm_name_or_path`).

    .venv/bin/python bench/episode_start_probe.py --policy.path=CKPT --data DATASET_ROOT --dim 7 --step 49
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch
import torch.nn.functional as F
from learning_metrics import episode_starts
from lerobot.configs.policies import PreTrainedConfig
from lerobot.policies.factory import get_policy_class, make_pre_post_processors
from torch.utils.data import default_collate

import lerobot_vlact.policies.vlact  # noqa: F401  (registers --policy.type=vlact)
from lerobot_vlact.policies.vlact.pixels import images_to_patches


def ridge_error(features: torch.Tensor, target: torch.Tensor, train: list[int], test: list[int],
                strength: float) -> float:
    """Mean |error| on `test` of a ridge regression fitted on `train` (features standardised on train)."""
    x = features.double()
    x = (x - x[train].mean(0)) / (x[train].std(0) + 1e-6)
    y = target.double()
    gram = x[train] @ x[train].T
    weights = torch.linalg.solve(gram + strength * torch.eye(len(train), dtype=x.dtype), y[train] - y[train].mean())
    return (x[test] @ x[train].T @ weights + y[train].mean() - y[test]).abs().mean().item()


def token_spread(tokens: torch.Tensor) -> float:
    """Largest, over token positions t, of |std over episodes of tokens[:, t]|, divided by the stage's
    mean token size |tokens[e, t]| over episodes and positions (Euclidean norms over the last dim);
    tokens: (episodes, positions, dim)."""
    x = tokens.double()
    return (x.std(0).norm(dim=-1).max() / x.norm(dim=-1).mean()).item()


@torch.no_grad()
def stage_features(policy, pre, frames: list[dict], camera: str) -> dict[str, torch.Tensor]:
    """(episodes, positions, dim) at the three stages, one row per first frame (pixels: one position per pixel)."""
    backbone = policy.backbone
    images = torch.stack([frame[camera] for frame in frames]).float()
    small = F.interpolate(images, size=tuple(policy.config.image_size), mode="bilinear", antialias=True,
                          align_corners=False)
    pixels, grid = images_to_patches(small, backbone.pixel_mean, backbone.pixel_std, backbone.patch_size,
                                     backbone.temporal_patch_size, backbone.merge_size)
    tokens = backbone.vlm.model.visual(pixels, grid_thw=grid).pooler_output
    queries = []
    for first in range(0, len(frames), 8):
        z, _ = policy._encode(pre(default_collate(frames[first:first + 8])))
        queries.append(z[:, -policy.n_queries:])
    return {"pixels": small.flatten(2).transpose(1, 2),
            "vision tower output": tokens.reshape(len(frames), -1, tokens.shape[-1]),
            "query states": torch.cat(queries)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy.path", dest="policy_path", type=Path, required=True)
    parser.add_argument("--data", type=Path, required=True, help="the LeRobot dataset root the policy trained on")
    parser.add_argument("--split", type=float, default=0.1, help="the --dataset.eval_split of its training")
    parser.add_argument("--dim", type=int, required=True, help="action dim to predict")
    parser.add_argument("--step", type=int, required=True, help="episode step whose recorded action is predicted")
    parser.add_argument("--strength", type=float, default=100.0, help="ridge penalty")
    parser.add_argument("--fresh", action="store_true", help="the architecture at its initial random weights")
    args = parser.parse_args()
    config = PreTrainedConfig.from_pretrained(args.policy_path)
    policy_class = get_policy_class(config.type)
    policy = (policy_class(config) if args.fresh else policy_class.from_pretrained(args.policy_path)).eval()
    pre, _ = make_pre_post_processors(policy.config, pretrained_path=str(args.policy_path))
    dataset, starts, train, test = episode_starts(policy.config, args.data, args.split)
    recorded = dataset.hf_dataset.with_format("torch")
    target = torch.stack([recorded[start + args.step]["action"][args.dim] for start in starts])
    frames = [dataset[start] for start in starts]
    mean_error = (target[train].mean() - target[test]).abs().mean().item()
    print(f"{len(train)} training / {len(test)} held-out episodes; action dim {args.dim} at step {args.step}; "
          f"predicting the training mean errs by {mean_error:.4f}")
    for stage, tokens in stage_features(policy, pre, frames, dataset.meta.camera_keys[0]).items():
        features = tokens.flatten(1)
        error = ridge_error(features, target, train, test, args.strength)
        print(f"{stage:>20}: {error:.4f} ({features.shape[1]} features, {1 - error / mean_error:+.0%} vs the mean; "
              f"spread across episodes {token_spread(tokens):.2%})")


if __name__ == "__main__":
    main()
