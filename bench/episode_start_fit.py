"""Can a VLAct policy fit the episode-start chunks it is trained on? A memorisation check.

`bench/episode_start_probe.py` shows whether a stage of the image path carries the object's place;
this shows whether gradient descent can use it. It trains the checkpoint's architecture, from its
random initial weights (or the checkpoint's own with `--from-checkpoint`), on the first `--frames`
frames of the training episodes alone (a few hundred samples), with AdamW at constant learning
rates, the policy's own loss and its preset's gradient clipping (`optimizer_grad_clip_norm`). Every
`--every` steps it prints the first-chunk L1 (native units) on the training episodes and on the
held-out ones, beside a policy blind to the images (the training episodes' mean first chunk). A
policy that cannot bring the training error below the blind one cannot read the object from the
image at all, whatever it would generalise; `--backbone-lr 0` trains the heads alone on the
backbone's fixed output, and `--backbone DIR` puts another random backbone (another size) under the
same heads; `--image-readout R` gives the OFT head a readout of the image tokens.

    .venv/bin/python bench/episode_start_fit.py --policy.path=CKPT --data DATASET_ROOT --frames 5 --steps 2000
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch
from learning_metrics import episode_starts
from lerobot.configs.policies import PreTrainedConfig
from lerobot.policies.factory import get_policy_class, make_pre_post_processors
from torch.utils.data import default_collate

import lerobot_vlact.policies.vlact  # noqa: F401  (registers --policy.type=vlact)


@torch.no_grad()
def first_chunk_l1(policy, pre, post, first_frames: list[dict]) -> float:
    """Mean |predicted - recorded| of each episode's first chunk, native units."""
    policy.eval()
    errors = []
    for first in range(0, len(first_frames), 8):
        frames = first_frames[first:first + 8]
        predicted = post(policy.predict_action_chunk(pre(default_collate(frames))))
        errors.append((predicted - torch.stack([f["action"] for f in frames])).abs().mean((1, 2)))
    policy.train()
    return torch.cat(errors).mean().item()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy.path", dest="policy_path", type=Path, required=True)
    parser.add_argument("--data", type=Path, required=True, help="the LeRobot dataset root the policy trained on")
    parser.add_argument("--split", type=float, default=0.1, help="the --dataset.eval_split of its training")
    parser.add_argument("--frames", type=int, default=5, help="frames from each training episode's start")
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--every", type=int, default=500)
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--lr", type=float, default=1e-3, help="the heads' learning rate")
    parser.add_argument("--backbone-lr", type=float, default=1e-3, help="the backbone's (0: heads alone)")
    parser.add_argument("--from-checkpoint", action="store_true", help="start from the checkpoint's weights")
    parser.add_argument("--image-readout", type=int, default=None,
                        help="the OFT head's image-token readout rank (--policy.oft_image_readout; default: the checkpoint's)")
    parser.add_argument("--backbone", type=Path, default=None,
                        help="another random backbone to train instead (`vlact-make-tiny-backbone DIR --size mid`)")
    args = parser.parse_args()
    torch.manual_seed(0)
    config = PreTrainedConfig.from_pretrained(args.policy_path)
    config.optimizer_lr, config.optimizer_lr_backbone = args.lr, args.backbone_lr
    if args.image_readout is not None:
        config.oft_image_readout = args.image_readout
    if args.backbone is not None:
        if args.from_checkpoint:
            parser.error("--backbone trains another backbone from its own weights; drop --from-checkpoint")
        config.vlm_name_or_path, config.vlm_config = str(args.backbone), None  # built from that folder's config
    policy_class = get_policy_class(config.type)
    if args.from_checkpoint:
        policy = policy_class.from_pretrained(args.policy_path, config=config)
    else:
        policy = policy_class(config)
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(args.policy_path))
    dataset, starts, train, held = episode_starts(policy.config, args.data, args.split)
    samples = [dataset[starts[e] + f] for e in train for f in range(args.frames)]
    train_first, held_first = samples[::args.frames], [dataset[starts[e]] for e in held]
    mean_chunk = torch.stack([f["action"] for f in train_first]).mean(0)
    blind = {name: torch.stack([(mean_chunk - f["action"]).abs().mean() for f in frames]).mean().item()
             for name, frames in (("train", train_first), ("held", held_first))}
    print(f"{len(samples)} samples ({args.frames} frames x {len(train)} training episodes), {len(held)} held out; "
          f"blind first-chunk L1: training {blind['train']:.4f}, held out {blind['held']:.4f}")
    optimizer = torch.optim.AdamW(policy.get_optim_params(), betas=tuple(config.optimizer_betas), weight_decay=0.0)
    policy.train()
    started = time.perf_counter()
    for step in range(1, args.steps + 1):
        picked = torch.randint(len(samples), (args.batch_size,)).tolist()
        loss, _ = policy.forward(pre(default_collate([samples[i] for i in picked])))
        optimizer.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(policy.parameters(), config.optimizer_grad_clip_norm)
        optimizer.step()
        if step % args.every == 0 or step == args.steps:
            print(f"step {step}: loss {loss.item():.4f}, first-chunk L1 training "
                  f"{first_chunk_l1(policy, pre, post, train_first):.4f}, held out "
                  f"{first_chunk_l1(policy, pre, post, held_first):.4f} ({time.perf_counter() - started:.0f} s)",
                  flush=True)


if __name__ == "__main__":
    main()
