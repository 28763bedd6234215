"""VLAct's GR00T head against LeRobot 0.6.1's own GR00T N1.7, on the same tiny Qwen3-VL.

Both models read the same backbone (the same random Qwen3-VL folder, every layer trained), the
same token sequence (VLAct's prompt: two 224 x 224 images and the instruction) and the same
action chunk; their DiTs have the same depth x width (`--dit-depth` x `--dit-width`), chunk and
denoising steps. Timed in alternation in one process (`common.interleaved`):
- training step: forward + backward + AdamW step from the same preprocessed batch (cameras in
  [0, 1], task strings): VLAct's `policy.forward`, and for GR00T the tokenisation, image
  normalisation and patch layout its processor would do (made with VLAct's own tokenizer and
  patcher, so both pay the same for them) then `GR00TN17.forward`;
- chunk: `predict_action_chunk` against the same input preparation then `GR00TN17.get_action`.
GR00T N1.7 is built as LeRobot's `GrootPolicy` builds it (`GR00TN17`), its backbone from the
folder's config (no download), twice: "groot", a DiT alone as VLAct's head is (no VL
self-attention stack), and "groot+vl" with N1.7's own VL self-attention stack before the DiT
(4 layers at the backbone's width in 64-dim heads, as N1.7's 32 x 64 = 2048 on its 2B backbone),
which VLAct's head does not have. Ratios are to "groot". Needs `diffusers` at LeRobot's `groot` pin
(`.venv/bin/pip install -e ".[bench]"`; `dm-tree` comes with the ALOHA extra); not part of the tests.

    OMP_NUM_THREADS=2 .venv/bin/python bench/gr00t_vs_lerobot.py --repeats 10
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import torch
from lerobot.configs.types import FeatureType, PolicyFeature

from lerobot_vlact import VLActConfig, VLActPolicy, make_vlact_pre_post_processors
from lerobot_vlact.policies.vlact.pixels import images_to_patches
from lerobot_vlact.prompt_text import format_prompt
from lerobot_vlact.testing.tiny_backbone import make_tiny_backbone

sys.path.insert(0, str(Path(__file__).parent))
from common import interleaved, training_step  # noqa: E402

CAMS = ("observation.images.image", "observation.images.image2")
STATE_DIM, ACTION_DIM = 8, 7
TASK = "pick up the black bowl"


def vlact_policy(vlm: str, args, noise_draws: int) -> VLActPolicy:
    config = VLActConfig(
        vlm_name_or_path=vlm, device="cpu", dtype="float32", heads=["gr00t"], embodiment="franka",
        chunk_size=args.chunk, n_action_steps=args.chunk, flow_steps=args.steps, flow_noise_draws=noise_draws,
        gr00t_width=args.dit_width, gr00t_depth=args.dit_depth, gr00t_heads=args.dit_heads,
        input_features={**{c: PolicyFeature(FeatureType.VISUAL, (3, 224, 224)) for c in CAMS},
                        "observation.state": PolicyFeature(FeatureType.STATE, (STATE_DIM,))},
        output_features={"action": PolicyFeature(FeatureType.ACTION, (ACTION_DIM,))},
    )
    return VLActPolicy(config)


def stock_vision_tower(policy: VLActPolicy) -> VLActPolicy:
    """The policy with transformers' own patch convolution, per-pass position interpolation and
    image-by-image vision attention (what VLAct ran before patch_projection.py, vision_positions.py
    and vision_attention.py), to measure what they save."""
    from transformers.models.qwen3_vl.modeling_qwen3_vl import Qwen3VLVisionAttention

    visual = policy.backbone.vlm.model.visual
    visual.patch_embed.proj.__class__ = torch.nn.Conv3d
    del visual.fast_pos_embed_interpolate  # the instance attributes; the class's methods are back
    del visual.forward
    for block in visual.blocks:
        block.attn.__class__ = Qwen3VLVisionAttention
    return policy


def groot_model(vlm: str, hidden: int, n_layers: int, args, vl_layers: int, vl_heads: int, vl_head_dim: int):
    from lerobot.policies.groot.groot_n1_7 import GR00TN17, GR00TN17Config

    head_dim = args.dit_width // args.dit_heads
    config = GR00TN17Config(
        model_name=vlm, model_dtype="float32", dtype="float32", tune_llm=True, tune_visual=True,
        select_layer=n_layers, backbone_embedding_dim=hidden, hidden_size=args.dit_width,
        input_embedding_dim=args.dit_width, max_state_dim=STATE_DIM, max_action_dim=ACTION_DIM,
        action_horizon=args.chunk, num_inference_timesteps=args.steps,
        diffusion_model_cfg={"positional_embeddings": None, "num_layers": args.dit_depth,
                             "num_attention_heads": args.dit_heads, "attention_head_dim": head_dim,
                             "norm_type": "ada_norm", "dropout": 0.2, "final_dropout": True,
                             "output_dim": args.dit_width, "interleave_self_attention": True},
        vl_self_attention_cfg={"positional_embeddings": None, "num_layers": vl_layers,
                               "num_attention_heads": vl_heads, "attention_head_dim": vl_head_dim,
                               "dropout": 0.2, "final_dropout": True},
    )
    return GR00TN17(config, transformers_loading_kwargs={}, load_backbone_weights=False)


def groot_inputs(policy: VLActPolicy, batch: dict) -> dict:
    """The tensors LeRobot's GR00T processor hands `GR00TN17`, made with VLAct's tokenizer and patcher
    so both backbones read the same sequence."""
    backbone = policy.backbone
    size = batch[CAMS[0]].shape[0]
    input_ids, mask = backbone.tokenize([format_prompt("franka", TASK)] * size, len(CAMS), 0)
    images = torch.stack([batch[c] for c in CAMS], dim=1).flatten(0, 1)
    pixels, grid = images_to_patches(images, backbone.pixel_mean, backbone.pixel_std, backbone.patch_size,
                                     backbone.temporal_patch_size, backbone.merge_size)
    inputs = {"input_ids": input_ids, "attention_mask": mask, "pixel_values": pixels, "image_grid_thw": grid,
              "state": batch["observation.state"][:, None], "embodiment_id": torch.zeros(size, dtype=torch.long)}
    if "action" in batch:  # training; at inference GR00T reads an action only for real-time chunking
        inputs.update(action=batch["action"], action_mask=torch.ones_like(batch["action"]))
    return inputs


def groot_step(model, policy: VLActPolicy, batch: dict, optimizer):
    def step():
        loss = model(groot_inputs(policy, batch))["loss"]
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
    return step


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", default="tiny", choices=["tiny", "mid"])
    parser.add_argument("--batch-size", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--chunk", type=int, default=16)
    parser.add_argument("--steps", type=int, default=4, help="denoising (Euler) steps per chunk")
    parser.add_argument("--dit-depth", type=int, default=4)
    parser.add_argument("--dit-width", type=int, default=128)
    parser.add_argument("--dit-heads", type=int, default=4)
    args = parser.parse_args()
    torch.manual_seed(0)
    print(f"size={args.size} batch={args.batch_size} chunk={args.chunk} steps={args.steps} "
          f"DiT {args.dit_depth} x {args.dit_width} ({args.dit_heads} heads) "
          f"threads={torch.get_num_threads()} repeats={args.repeats}")
    with tempfile.TemporaryDirectory() as tmp:
        vlm = str(make_tiny_backbone(tmp, size=args.size))
        b = args.batch_size
        batch = {c: torch.rand(b, 3, 224, 224) for c in CAMS}
        batch.update(action=torch.randn(b, args.chunk, ACTION_DIM), task=[TASK] * b,
                     action_is_pad=torch.zeros(b, args.chunk, dtype=torch.bool))
        batch["observation.state"] = torch.randn(b, STATE_DIM)
        stats = {k: {"mean": torch.zeros(d), "std": torch.ones(d)}
                 for k, d in (("action", ACTION_DIM), ("observation.state", STATE_DIM))}
        policies = {f"vlact R={r}": vlact_policy(vlm, args, r) for r in (2, 1)}
        policies["vlact R=2, stock tower"] = stock_vision_tower(vlact_policy(vlm, args, 2))
        pre, _ = make_vlact_pre_post_processors(policies["vlact R=2"].config, stats)
        inputs = pre(dict(batch))
        text = policies["vlact R=2"].backbone.vlm.config.text_config
        grootes = {"groot": groot_model(vlm, text.hidden_size, text.num_hidden_layers, args, 0, 1, 1),
                   "groot+vl": groot_model(vlm, text.hidden_size, text.num_hidden_layers, args, 4,
                                           max(1, text.hidden_size // 64), min(64, text.hidden_size))}
        reference = policies["vlact R=2"]
        counts = {"vlact": sum(p.numel() for p in policies["vlact R=2"].heads["gr00t"].parameters()),
                  **{k: sum(p.numel() for p in m.action_head.parameters()) for k, m in grootes.items()}}
        print("head parameters:", {k: f"{v:,}" for k, v in counts.items()})

        train = {k: training_step(p.train(), inputs, torch.optim.AdamW(p.parameters(), lr=1e-5))
                 for k, p in policies.items()}
        for key, model in grootes.items():
            train[key] = groot_step(model.train(), reference, inputs, torch.optim.AdamW(model.parameters(), lr=1e-5))
        train_s = interleaved(train, args.repeats, "cpu")
        for model in [*policies.values(), *grootes.values()]:
            model.eval()
        observed = {k: v for k, v in inputs.items() if k != "action"}
        stock = policies["vlact R=2, stock tower"]
        chunk = {"vlact": lambda: reference.predict_action_chunk(inputs),
                 "vlact, stock tower": lambda: stock.predict_action_chunk(inputs),
                 **{key: (lambda m=model: m.get_action(groot_inputs(reference, observed))) for key, model in grootes.items()}}
        with torch.no_grad():
            chunk_s = interleaved(chunk, args.repeats, "cpu")
    print("training step (s, ratio to groot):")
    for key, value in train_s.items():
        print(f"  {key:24s} {value:8.4f}  x{value / train_s['groot']:.3f}")
    print(f"chunk at {args.steps} steps (s, ratio to groot):")
    for key, value in chunk_s.items():
        print(f"  {key:24s} {value:8.4f}  x{value / chunk_s['groot']:.3f}")


if __name__ == "__main__":
    main()
