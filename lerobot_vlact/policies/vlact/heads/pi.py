"""PI head: a flow-matching action expert (pi0-style), and its field group.

Two experts (`--policy.pi_expert`): "qwen3", the authors' (Qwen3 decoder layers, `pi_qwen3.py`),
and "gelu", this file's earlier expert, kept so that its checkpoints still load: a transformer
over the K noisy action tokens with learned positions; in every layer the tokens self-attend
(bidirectionally), then cross-attend to z (a new, zero-initialised cross-attention per layer,
honouring z's padding mask), then pass a GELU MLP. Time conditions every sub-block through
adaptive RMSNorm (scale, shift and a residual gate from the time embedding; gates start at
zero). With `gradient_checkpointing` each layer is recomputed in the backward pass (see
`checkpointing`).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from .base import HeadInputs, init_linear
from .checkpointing import run_blocks
from .flow import FlowHead, flow_args
from .layers import Attention, TimeEmbedding, feed_forward, zero_init
from .pi_qwen3 import PIQwen3Head, expert_config
from .spec import HeadFields

logger = logging.getLogger(__name__)
PI_EXPERTS = ("qwen3", "gelu")


@dataclass
class PIFields(HeadFields):
    """pi_expert: "qwen3" (the authors' Qwen3 decoder layers) or "gelu" (the earlier GELU
    transformer). Unset (None) is "qwen3", except when restoring a checkpoint whose config.json
    predates this field: that checkpoint has the GELU expert, and it is rebuilt (`adopt_stored`).
    A policy records the expert it built, so its own checkpoints say which.
    pi_width, pi_depth, pi_heads, pi_mlp_dim: the expert's layers (Qwen3-0.6B: 28 x 1024,
    16 heads, MLP 3072); the qwen3 expert also reads pi_kv_heads (grouped-query attention) and
    pi_head_dim (Qwen3-0.6B: 8 and 128).
    pi_expert_name_or_path: a Qwen3 language model (folder or hub id; the authors use
    Qwen3-0.6B) whose config builds the qwen3 expert and whose decoder layers and final norm
    initialise it, each tensor reported; None: random initialisation from the fields.
    pi_causal: causal self-attention over the action tokens (the authors' code in effect),
    false: bidirectional (qwen3 expert; the gelu expert is bidirectional).
    pi_qwen3_config: the qwen3 expert's Hugging Face config, filled in when the head is first
    built; a restored policy builds the expert from it and never reads
    pi_expert_name_or_path again. Leave it unset."""

    pi_expert: str | None = None
    pi_width: int = 1024
    pi_depth: int = 28
    pi_heads: int = 16
    pi_mlp_dim: int = 3072
    pi_kv_heads: int = 8
    pi_head_dim: int = 128
    pi_expert_name_or_path: str | None = None
    pi_causal: bool = True
    pi_qwen3_config: dict | None = None

    def check(self) -> None:
        if self.pi_expert not in (None, *PI_EXPERTS):
            raise ValueError(f"--policy.pi_expert: expected one of {list(PI_EXPERTS)}, found {self.pi_expert!r}")

    def adopt_stored(self, stored: dict) -> None:
        """A checkpoint written before `pi_expert` existed has the GELU expert (the only one then);
        a value set for this run is kept."""
        predates_field = "pi" in stored.get("heads", []) and "pi_expert" not in stored
        if self.pi_expert is None and predates_field and "pi" in self.heads:
            logger.info("PI head: the checkpoint's config.json predates pi_expert; rebuilding the GELU expert "
                        "it was trained with")
            self.pi_expert = "gelu"


class AdaRMSNorm(nn.Module):
    """RMSNorm whose scale/shift and the following residual's gate come from the condition."""

    def __init__(self, dim: int, cond_dim: int, eps: float = 1e-6):
        super().__init__()
        self.eps = eps
        self.modulation = zero_init(nn.Linear(cond_dim, 3 * dim))

    def forward(self, x: Tensor, cond: Tensor) -> tuple[Tensor, Tensor]:
        scale, shift, gate = self.modulation(cond)[:, None].chunk(3, dim=-1)
        normed = x * torch.rsqrt(x.float().pow(2).mean(-1, keepdim=True) + self.eps).to(x.dtype)
        return normed * (1 + scale) + shift, gate


class ExpertLayer(nn.Module):
    """The gelu expert's layer: self-attention, cross-attention to z, MLP, each gated by time."""

    def __init__(self, width: int, heads: int, mlp_dim: int, z_dim: int):
        super().__init__()
        self.norm_self = AdaRMSNorm(width, width)
        self.self_attn = Attention(width, heads)
        self.norm_cross = AdaRMSNorm(width, width)
        self.cross_attn = Attention(width, heads, kv_dim=z_dim)
        self.norm_mlp = AdaRMSNorm(width, width)
        self.mlp = feed_forward(width, mlp_dim)

    def forward(self, x: Tensor, cond: Tensor, z_kv, z_mask: Tensor) -> Tensor:
        h, gate = self.norm_self(x, cond)
        x = x + (1 + gate) * self.self_attn(h, self.self_attn.project_kv(h))
        h, gate = self.norm_cross(x, cond)
        x = x + (1 + gate) * self.cross_attn(h, z_kv, z_mask)
        h, gate = self.norm_mlp(x, cond)
        return x + (1 + gate) * self.mlp(h)


class PIHead(FlowHead):
    """The gelu expert: velocity field v(x_t, t; z); z's per-layer keys/values projected once per pass."""

    gradient_checkpointing = False  # recompute each layer in backward (set by the policy)

    def __init__(self, z_dim: int, width: int, depth: int, heads: int, mlp_dim: int, **flow):
        super().__init__(**flow)
        self.action_in = nn.Linear(self.action_dim, width)
        self.position = nn.Parameter(torch.zeros(1, self.chunk_size, width))
        self.time = TimeEmbedding(width)
        self.layers = nn.ModuleList(ExpertLayer(width, heads, mlp_dim, z_dim) for _ in range(depth))
        self.final_norm = nn.RMSNorm(width)
        self.action_out = nn.Linear(width, self.action_dim)
        init_linear(self)
        for layer in self.layers:
            for norm in (layer.norm_self, layer.norm_cross, layer.norm_mlp):
                zero_init(norm.modulation)
            zero_init(layer.cross_attn.out)
        nn.init.trunc_normal_(self.position, std=0.02)

    def context(self, z: Tensor, z_mask: Tensor, inputs: HeadInputs) -> dict:
        z = z.to(self.action_in.weight.dtype)
        return {"kv": [layer.cross_attn.project_kv(z) for layer in self.layers], "mask": z_mask}

    def velocity(self, x_t: Tensor, t: Tensor, context: dict) -> Tensor:
        x = self.action_in(x_t) + self.position
        cond = self.time(t)
        recompute = self.gradient_checkpointing and self.training
        x = run_blocks(self.layers, x, cond, context["kv"], context["mask"], recompute)
        return self.action_out(self.final_norm(x))


def build_pi(config, z_dim: int, state_dim: int, num_embodiments: int) -> FlowHead:
    if config.pi_expert is None:  # unset: the authors' expert, recorded
        config.pi_expert = "qwen3"
    if config.pi_expert == "gelu":
        if config.pi_expert_name_or_path is not None:
            raise ValueError("--policy.pi_expert_name_or_path: the gelu expert has no pretrained layers, expected "
                             f"none (or --policy.pi_expert=qwen3), found {config.pi_expert_name_or_path!r}")
        return PIHead(z_dim, config.pi_width, config.pi_depth, config.pi_heads, config.pi_mlp_dim,
                      **flow_args(config))
    return PIQwen3Head(z_dim, expert_config(config), config.pi_causal, config.pi_expert_name_or_path,
                       **flow_args(config))
