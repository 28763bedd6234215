"""`vlact-fit-fast-tokenizer --dataset.repo_id=R [--dataset.root=D] --chunk-size=T OUT`: fit a FAST
action tokenizer on a LeRobot dataset's action chunks, offline, into the folder OUT.

Every window of T consecutive actions inside an episode is a chunk (`--stride` apart; at most
`--max-chunks`, a seeded sample). Actions are normalised first with LeRobot's own normaliser and
the dataset's statistics (`--normalization`, as `lerobot-train-tokenizer` does; MEAN_STD is
LeRobot's default for actions), so the tokenizer sees what a policy trained with that
normalisation predicts. In a VLAct mixture (20-dim layout, IDENTITY) a slot the frame's robot does
not have is NaN and is encoded as 0. OUT is the folder format of `heads/fast_tokenizer.py`
(LeRobot's); an existing OUT is never overwritten.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

MODES = ("MEAN_STD", "MIN_MAX", "QUANTILES", "QUANTILE10", "IDENTITY")


def episode_windows(actions: np.ndarray, episodes: np.ndarray, length: int, stride: int) -> np.ndarray:
    """(N, length, A): every window of `length` consecutive rows of one episode, `stride` apart."""
    windows = []
    for episode in np.unique(episodes):
        rows = actions[episodes == episode]
        windows += [rows[i:i + length] for i in range(0, len(rows) - length + 1, stride)]
    if not windows:
        raise ValueError(f"--chunk-size: expected episodes of at least {length} frames, found none that long")
    return np.stack(windows)


def normalised_actions(dataset, mode: str) -> np.ndarray:
    """The dataset's actions (frames, A) through LeRobot's NormalizerProcessorStep in `mode`."""
    import torch
    from lerobot.configs.types import FeatureType, NormalizationMode, PolicyFeature
    from lerobot.lerobot_types import TransitionKey
    from lerobot.processor import NormalizerProcessorStep, create_transition

    actions = np.asarray(dataset.hf_dataset.with_format("numpy")["action"], dtype=np.float32)
    if mode == "IDENTITY":
        return actions
    stats = (dataset.meta.stats or {}).get("action")
    if not stats:
        raise KeyError(f"--normalization={mode}: expected statistics for 'action' in the dataset's meta/stats.json, "
                       "found none (pass --normalization=IDENTITY, or recompute the dataset's statistics)")
    step = NormalizerProcessorStep(features={"action": PolicyFeature(FeatureType.ACTION, (actions.shape[1],))},
                                   norm_map={FeatureType.ACTION: NormalizationMode[mode]}, stats={"action": stats})
    return step(create_transition(action=torch.from_numpy(actions)))[TransitionKey.ACTION].numpy()


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path, help="the tokenizer folder to create (new)")
    parser.add_argument("--dataset.repo_id", dest="repo_id", required=True)
    parser.add_argument("--dataset.root", dest="root", default=None)
    parser.add_argument("--chunk-size", type=int, required=True, help="actions per chunk (the policy's chunk_size)")
    parser.add_argument("--stride", type=int, default=1)
    parser.add_argument("--max-chunks", type=int, default=50_000)
    parser.add_argument("--normalization", choices=MODES, default="MEAN_STD")
    parser.add_argument("--scale", type=float, default=10.0, help="DCT coefficients are multiplied by this, then rounded")
    parser.add_argument("--vocab-size", type=int, default=1024, help="BPE vocabulary size")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    if args.out.exists():
        parser.error(f"OUT: expected a new folder, found {args.out} (remove it or choose another)")
    if args.chunk_size < 1 or args.stride < 1 or args.max_chunks < 1:
        parser.error("--chunk-size / --stride / --max-chunks: expected >= 1, found "
                     f"{args.chunk_size} / {args.stride} / {args.max_chunks}")
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_vlact.policies.vlact.heads.fast_tokenizer import FastTokenizer

    dataset = LeRobotDataset(args.repo_id, root=args.root)
    actions = np.nan_to_num(normalised_actions(dataset, args.normalization), nan=0.0)
    episodes = np.asarray(dataset.hf_dataset.with_format("numpy")["episode_index"]).reshape(-1)
    chunks = episode_windows(actions, episodes, args.chunk_size, args.stride)
    if len(chunks) > args.max_chunks:
        chunks = chunks[np.sort(np.random.default_rng(args.seed).choice(len(chunks), args.max_chunks, replace=False))]
    tokenizer = FastTokenizer.fit(chunks, scale=args.scale, vocab_size=args.vocab_size)
    tokenizer.save(args.out)
    lengths = [len(t) for t in tokenizer.encode(chunks)]
    print(f"wrote {args.out}: FAST tokenizer of {args.vocab_size} tokens fitted on {len(chunks)} chunks of "
          f"{args.chunk_size} x {chunks.shape[2]} ({args.normalization}), {np.mean(lengths):.1f} tokens a chunk "
          f"(max {max(lengths)}) for {chunks.shape[1] * chunks.shape[2]} coefficients")
