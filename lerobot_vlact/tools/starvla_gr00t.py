"""The authors' GR00T head in one of their checkpoints -> the `gr00t` head with `gr00t_network=authors`.

Their head (`FlowmatchingActionHead`, GR00T_ActionHeader.py) sits under `gr00t_action_model.` in
VLAct's hybrid framework (QwenHybrid_xrobot_padding.py) and under `action_model.` in starVLA's
Qwen-GR00T framework; it is recognised by its `future_tokens.weight`. Its sizes are read from the
tensors (width, depth, output and hidden widths, future tokens, position rows, interleaved
self-attention, a block position code, a state encoder), the rest from config.yaml's
`framework.action_model` (attention heads, DiT dropout, chunk, flow settings). Its tensors go
through `authors_state_dict_map`.
"""

from __future__ import annotations

import re

from torch import Tensor

from lerobot_vlact.policies.vlact.heads.gr00t_authors import TIME_BUCKETS, authors_state_dict_map

PREFIXES = ("gr00t_action_model.", "action_model.")
TARGET_PREFIX = "heads.gr00t."
DIT_SIZES = {"DiT-B": (12, 64), "DiT-L": (32, 48)}  # their DiTConfig: attention heads, head width
DIT_DEFAULT_DROPOUT = 0.1  # their DiT's default, where diffusion_model_cfg sets none
FLOW_KEYS = {"num_inference_timesteps": "flow_steps", "noise_beta_alpha": "flow_beta_alpha",
             "noise_beta_beta": "flow_beta_beta", "noise_s": "flow_time_scale",
             "repeated_diffusion_steps": "flow_noise_draws"}
INT_FIELDS = ("flow_steps", "flow_noise_draws")


def find_gr00t_prefix(state: dict[str, Tensor]) -> str | None:
    """The key prefix of the checkpoint's GR00T head, None without one."""
    return next((p for p in PREFIXES if f"{p}future_tokens.weight" in state), None)


def _attention_heads(action: dict, width: int, where: str) -> int:
    dit = action.get("diffusion_model_cfg") or {}
    named = DIT_SIZES.get(action.get("action_model_type"), (None, None))
    heads = dit.get("num_attention_heads", named[0])
    head_dim = dit.get("attention_head_dim", named[1])
    if heads is None or head_dim is None:
        raise ValueError(f"{where}: expected framework.action_model.action_model_type ({' or '.join(DIT_SIZES)}) or "
                         "diffusion_model_cfg.num_attention_heads and attention_head_dim, to size the GR00T head's "
                         f"attention; found action_model_type {action.get('action_model_type')!r}")
    if heads * head_dim != width:
        raise ValueError(f"{where}: the GR00T head's DiT is {heads} heads x {head_dim} by config.yaml, expected "
                         f"{width} wide as its future_tokens")
    return int(heads)


def gr00t_head(state: dict[str, Tensor], prefix: str, action: dict, where: str) -> tuple[dict, dict[str, Tensor]]:
    """(VLActConfig fields, `heads.gr00t.*` tensors) of the head under `prefix`; `action` is
    config.yaml's framework.action_model ({} without config.yaml), `where` names the source."""
    theirs = {k[len(prefix):]: v for k, v in state.items() if k.startswith(prefix)}
    if "position_embedding.weight" not in theirs:
        raise ValueError(f"{where}: expected {prefix}position_embedding.weight (their add_pos_embed), not found")
    if action.get("num_timestep_buckets", TIME_BUCKETS) != TIME_BUCKETS:
        raise ValueError(f"{where}: expected num_timestep_buckets {TIME_BUCKETS}, found {action['num_timestep_buckets']}")
    window = action.get("future_action_window_size")
    if window is None:
        raise ValueError(f"{where}: expected framework.action_model.future_action_window_size in config.yaml (the "
                         "GR00T head's chunk is that + 1), found none")
    future = theirs["future_tokens.weight"]
    width = future.shape[1]
    blocks = sorted({int(m.group(1)) for k in theirs if (m := re.match(r"model\.transformer_blocks\.(\d+)\.", k))})
    keys = [theirs[f"model.transformer_blocks.{i}.attn1.to_k.weight"].shape[1] for i in blocks]
    interleave = len(keys) > 1 and keys[1] == width and keys[0] != width  # odd blocks read width, not z
    code = theirs.get("model.transformer_blocks.0.pos_embed.pe")
    dit = action.get("diffusion_model_cfg") or {}
    fields = dict(
        heads=["gr00t"], gr00t_network="authors", gr00t_width=width, gr00t_depth=len(blocks),
        gr00t_heads=_attention_heads(action, width, where), gr00t_future_tokens=future.shape[0],
        gr00t_hidden_size=theirs["action_decoder.layer1.weight"].shape[0],
        gr00t_output_dim=theirs["model.proj_out_2.weight"].shape[0],
        gr00t_max_positions=theirs["position_embedding.weight"].shape[0],
        gr00t_interleave_self_attention=interleave, gr00t_block_positions=0 if code is None else code.shape[1],
        gr00t_dropout=float(dit.get("dropout", DIT_DEFAULT_DROPOUT)),
        gr00t_use_state="state_encoder.layer1.weight" in theirs, gr00t_embodiment_conditioning=False,
        chunk_size=int(window) + 1, n_action_steps=int(window) + 1,
    )
    for key, ours in FLOW_KEYS.items():
        if key in action:
            fields[ours] = (int if ours in INT_FIELDS else float)(action[key])
    tensors = {TARGET_PREFIX + k: v.contiguous() for k, v in authors_state_dict_map(theirs).items()}
    return fields, tensors
