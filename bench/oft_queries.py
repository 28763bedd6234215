"""What each OFT query mode costs in pre-training (vision tower, embeddings and lower half of the LLM frozen):
the training step, timed in alternation, and the tensors autograd saves for backward in one
forward (counted by storage with saved-tensor hooks, so the count does not depend on the load).

    .venv/bin/python bench/oft_queries.py                 # CPU proxy: the "mid" backbone
    .venv/bin/python bench/oft_queries.py --size 4b       # on a GPU
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import torch
from heads import CAMS, PAPER_HEADS, PROXY_HEADS, policy_config

from lerobot_vlact import VLActPolicy, make_vlact_pre_post_processors
from lerobot_vlact.testing.tiny_backbone import make_tiny_backbone

sys.path.insert(0, str(Path(__file__).parent))
from common import interleaved, training_step  # noqa: E402

MODES = ("observed", "injected")


def saved_for_backward_mb(policy, inputs: dict) -> float:
    """MiB of distinct storages autograd keeps for backward during one training forward."""
    storages = {}

    def pack(tensor):
        storage = tensor.untyped_storage()
        storages[storage.data_ptr()] = storage.nbytes()
        return tensor

    with torch.autograd.graph.saved_tensors_hooks(pack, lambda tensor: tensor):
        loss, _ = policy.forward(inputs)
    del loss
    return sum(storages.values()) / 2**20


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", default="mid", choices=["tiny", "mid", "4b"])
    parser.add_argument("--batch-size", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    device = "cuda" if torch.cuda.is_available() else "cpu"
    dtype = "bfloat16" if device == "cuda" else "float32"
    head_dims = {k: v for k, v in (PAPER_HEADS if args.size == "4b" else PROXY_HEADS).items() if k.startswith("oft")}
    print(f"device={device} dtype={dtype} size={args.size} batch={args.batch_size} chunk=50 "
          f"threads={torch.get_num_threads()} freeze: vision + half the LLM")
    with tempfile.TemporaryDirectory() as tmp:
        vlm = str(make_tiny_backbone(tmp, size=args.size))
        batch = {c: torch.rand(args.batch_size, 3, 224, 224) for c in CAMS}
        batch.update(action=torch.randn(args.batch_size, 50, 7), task=["pick up the black bowl"] * args.batch_size,
                     action_is_pad=torch.zeros(args.batch_size, 50, dtype=torch.bool),
                     **{"observation.state": torch.randn(args.batch_size, 8)})
        stats = {k: {"mean": torch.zeros(d), "std": torch.ones(d)} for k, d in (("action", 7), ("observation.state", 8))}
        autocast = torch.autocast(device, dtype=getattr(torch, dtype), enabled=dtype != "float32")
        steps, saved = {}, {}
        for mode in MODES:
            torch.manual_seed(0)
            config = policy_config(vlm, ["oft"], head_dims, device, dtype, oft_query_mode=mode,
                                   freeze_vision_encoder=True, freeze_llm_layers=0.5,
                                   freeze_embeddings=True)
            policy = VLActPolicy(config).to(device).train()
            inputs = make_vlact_pre_post_processors(config, stats)[0](dict(batch))
            with autocast:
                saved[mode] = saved_for_backward_mb(policy, inputs)
            steps[mode] = training_step(policy, inputs, torch.optim.AdamW(policy.get_optim_params(), lr=1e-5), autocast)
        seconds = interleaved(steps, args.repeats, device)
    print("mode       step (s)  ratio to injected  saved for backward (MiB)")
    for mode in MODES:
        print(f"{mode:10s} {seconds[mode]:8.4f}  x{seconds[mode] / seconds['injected']:.3f}  {saved[mode]:10.1f}")


if __name__ == "__main__":
    main()
