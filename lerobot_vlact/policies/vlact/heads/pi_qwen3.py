"""PI head with the authors' action expert: transformers' Qwen3 decoder layers around the flow.

Each expert layer keeps a `Qwen3DecoderLayer`'s self-attention (grouped-query, RoPE, q/k norms)
and SwiGLU MLP as transformers builds them (and as a Qwen3 language model's weights fill them,
`qwen3_source`). What is new around them:
- its two RMSNorms become `AdaRMSNorm`s: Qwen3's RMSNorm times (1 + scale) plus shift, both
  from the flow-time embedding through a zero-initialised projection, so at initialisation the
  layer computes exactly the Qwen3 layer;
- between self-attention and MLP, a cross-attention to z (projected to the expert's width by
  LayerNorm + Linear when the widths differ) behind its own AdaRMSNorm; it honours z's padding
  mask and its output projection starts at zero. Its keys/values are projected once per chunk
  (`context`) and reused by every Euler step;
- self-attention is causal over the action tokens with `causal` (the authors' code in effect:
  transformers' SDPA attention without a mask is causal), bidirectional without.
The final norm is adaptive too. Tokens: action_in(x_t) plus a learned position per chunk step,
with RoPE positions 0..K-1; time: sin/cos of t in [0, 1] (periods up to 10^4) then an MLP.
Residuals are ungated (x + sublayer). With `gradient_checkpointing` each layer is recomputed
in the backward pass (see `checkpointing`).
"""

from __future__ import annotations

import logging

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from transformers import Qwen3Config
from transformers.models.qwen3.modeling_qwen3 import Qwen3DecoderLayer, Qwen3RMSNorm, Qwen3RotaryEmbedding

from .base import HeadInputs, init_linear
from .checkpointing import run_blocks
from .flow import FlowHead
from .layers import TimeEmbedding, zero_init
from .qwen3_source import load_qwen3_weights, read_qwen3_config

logger = logging.getLogger(__name__)
FIELD_KEYS = {"pi_width": "hidden_size", "pi_depth": "num_hidden_layers", "pi_heads": "num_attention_heads",
              "pi_mlp_dim": "intermediate_size", "pi_kv_heads": "num_key_value_heads", "pi_head_dim": "head_dim"}


class AdaRMSNorm(Qwen3RMSNorm):
    """Qwen3RMSNorm(x) * (1 + scale) + shift, (scale, shift) = modulation(cond); `weight` is Qwen3's."""

    def __init__(self, dim: int, cond_dim: int, eps: float):
        super().__init__(dim, eps)
        self.modulation = zero_init(nn.Linear(cond_dim, 2 * dim, bias=False))

    def forward(self, x: Tensor, cond: Tensor) -> Tensor:
        scale, shift = self.modulation(cond)[:, None].chunk(2, dim=-1)
        return super().forward(x) * (1 + scale) + shift


class CrossAttention(nn.Module):
    """Action tokens (B, K, width) attend to z (B, L, width) where z_mask (B, L) is 1; the heads
    of the layer's self-attention (grouped-query). `project_kv(z)` -> (k, v), each
    (B, kv_heads, L, head_dim)."""

    def __init__(self, config: Qwen3Config):
        super().__init__()
        width, self.head_dim = config.hidden_size, config.head_dim
        self.heads, self.kv_heads = config.num_attention_heads, config.num_key_value_heads
        self.q_proj = nn.Linear(width, self.heads * self.head_dim, bias=False)
        self.k_proj = nn.Linear(width, self.kv_heads * self.head_dim, bias=False)
        self.v_proj = nn.Linear(width, self.kv_heads * self.head_dim, bias=False)
        self.o_proj = nn.Linear(self.heads * self.head_dim, width, bias=False)

    def _split(self, x: Tensor) -> Tensor:
        return x.view(*x.shape[:2], -1, self.head_dim).transpose(1, 2)

    def project_kv(self, z: Tensor) -> tuple[Tensor, Tensor]:
        return self._split(self.k_proj(z)), self._split(self.v_proj(z))

    def forward(self, x: Tensor, kv: tuple[Tensor, Tensor], z_mask: Tensor) -> Tensor:
        groups = self.heads // self.kv_heads
        k, v = (t.repeat_interleave(groups, dim=1) for t in kv)
        out = F.scaled_dot_product_attention(self._split(self.q_proj(x)), k, v, attn_mask=z_mask[:, None, None].bool())
        return self.o_proj(out.transpose(1, 2).flatten(2))


class Qwen3ExpertLayer(nn.Module):
    """x -> x + self_attn(norm(x)) -> x + cross_attn(norm(x), z) -> x + mlp(norm(x)), each norm
    an AdaRMSNorm of the flow time; self_attn and mlp are those of `Qwen3DecoderLayer(config, index)`."""

    def __init__(self, config: Qwen3Config, index: int, causal: bool):
        super().__init__()
        width, eps = config.hidden_size, config.rms_norm_eps
        qwen3 = Qwen3DecoderLayer(config, index)
        self.self_attn, self.mlp = qwen3.self_attn, qwen3.mlp
        self.input_layernorm = AdaRMSNorm(width, width, eps)
        self.cross_attn_norm = AdaRMSNorm(width, width, eps)
        self.cross_attn = CrossAttention(config)
        self.post_attention_layernorm = AdaRMSNorm(width, width, eps)
        self.causal = causal

    def forward(self, x: Tensor, cond: Tensor, z_kv, z_mask: Tensor, cos: Tensor, sin: Tensor) -> Tensor:
        attended, _ = self.self_attn(hidden_states=self.input_layernorm(x, cond), position_embeddings=(cos, sin),
                                     attention_mask=None, is_causal=self.causal)
        x = x + attended
        x = x + self.cross_attn(self.cross_attn_norm(x, cond), z_kv, z_mask)
        return x + self.mlp(self.post_attention_layernorm(x, cond))


class PIQwen3Head(FlowHead):
    """Velocity field v(x_t, t; z) of the Qwen3 expert; `source`: the Qwen3 language model whose
    weights `init_from_pretrained` loads into a fresh head (None: keep the random init)."""

    gradient_checkpointing = False  # recompute each layer in backward (set by the policy)

    def __init__(self, z_dim: int, expert: Qwen3Config, causal: bool, source: str | None = None, **flow):
        super().__init__(**flow)
        width = expert.hidden_size
        expert._attn_implementation = "sdpa"  # its `is_causal` argument sets the mask (eager would ignore it)
        self.source = source
        self.z_proj = nn.Sequential(nn.LayerNorm(z_dim), nn.Linear(z_dim, width)) if z_dim != width else nn.Identity()
        self.action_in = nn.Linear(self.action_dim, width)
        self.position = nn.Parameter(torch.zeros(1, self.chunk_size, width))
        self.time = TimeEmbedding(width, max_period=10_000.0, time_scale=1.0)
        self.rotary = Qwen3RotaryEmbedding(expert)
        self.layers = nn.ModuleList(Qwen3ExpertLayer(expert, i, causal) for i in range(expert.num_hidden_layers))
        self.final_norm = AdaRMSNorm(width, width, expert.rms_norm_eps)
        self.action_out = nn.Linear(width, self.action_dim)
        init_linear(self)
        for module in self.modules():
            if isinstance(module, AdaRMSNorm):
                zero_init(module.modulation)
        for layer in self.layers:
            zero_init(layer.cross_attn.o_proj)
        nn.init.trunc_normal_(self.position, std=0.02)

    def init_from_pretrained(self) -> dict | None:
        return None if self.source is None else load_qwen3_weights(self, self.source)

    def context(self, z: Tensor, z_mask: Tensor, inputs: HeadInputs) -> dict:
        z = self.z_proj(z.to(self.action_in.weight.dtype))
        return {"kv": [layer.cross_attn.project_kv(z) for layer in self.layers], "mask": z_mask}

    def velocity(self, x_t: Tensor, t: Tensor, context: dict) -> Tensor:
        x = self.action_in(x_t) + self.position
        cond = self.time(t)
        positions = torch.arange(x.shape[1], device=x.device).expand(x.shape[0], -1)
        cos, sin = self.rotary(x, positions)
        recompute = self.gradient_checkpointing and self.training
        x = run_blocks(self.layers, x, cond, context["kv"], context["mask"], recompute, cos, sin)
        return self.action_out(self.final_norm(x, cond))


def _from_fields(config) -> Qwen3Config:
    """Qwen3-0.6B's settings (RoPE theta 10^6, RMSNorm eps 10^-6, SiLU, no biases) at the fields' sizes."""
    if config.pi_heads % config.pi_kv_heads:
        raise ValueError(f"--policy.pi_kv_heads: expected a divisor of --policy.pi_heads={config.pi_heads}, "
                         f"found {config.pi_kv_heads}")
    sizes = {key: getattr(config, field) for field, key in FIELD_KEYS.items()}
    return Qwen3Config(**sizes, rms_norm_eps=1e-6, max_position_embeddings=40960, hidden_act="silu",
                       attention_bias=False, rope_parameters={"rope_type": "default", "rope_theta": 1_000_000.0})


def expert_config(config) -> Qwen3Config:
    """The qwen3 expert's Hugging Face config: the stored `pi_qwen3_config` (a restored policy; the
    fields must agree with it), else that of `pi_expert_name_or_path` (the fields are set from it),
    else one made from the fields. Recorded in `pi_qwen3_config`."""
    if config.pi_qwen3_config is not None:
        expert = Qwen3Config(**config.pi_qwen3_config)
        for field, key in FIELD_KEYS.items():
            if getattr(config, field) != getattr(expert, key):
                raise ValueError(
                    f"--policy.{field}: expected {getattr(expert, key)}, the {key} of the expert this policy was "
                    f"built with (--policy.pi_qwen3_config), found {getattr(config, field)}"
                )
    elif config.pi_expert_name_or_path is not None:
        expert = read_qwen3_config(config.pi_expert_name_or_path)
        taken = {field: getattr(expert, key) for field, key in FIELD_KEYS.items()}
        logger.info("PI expert: the sizes of %s: %s", config.pi_expert_name_or_path, taken)
        for field, value in taken.items():
            setattr(config, field, value)
    else:
        expert = _from_fields(config)
    config.pi_qwen3_config = expert.to_dict()
    return expert
