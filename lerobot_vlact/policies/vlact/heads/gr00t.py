"""GR00T head: a DiT flow-matching motor module.

Noisy actions (and optionally the proprioceptive state, as one extra token) are embedded by a
linear projection; DiT blocks alternate cross-attention to z (even blocks, honouring z's padding
mask) and self-attention over the motor tokens (odd blocks); every block is conditioned on the
flow time through AdaLN (shift, scale, gate; zero-initialised). A linear projection decodes the
action tokens.

By default the projections are shared by every embodiment, as in the authors' head: slots that
mean the same thing for two robots (the grippers, the end-effector deltas) are encoded and
decoded by the same weights, and no state is read. `gr00t_embodiment_conditioning=true` gives
each embodiment of the table its own projections (GR00T N1.x style, a deviation from the paper):
stacked weights gathered per sample (`EmbodimentLinear`), no data-dependent indexing and no host
sync; an embodiment absent from a batch gets zero gradient (see `embodiment_linear`).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from .base import HeadInputs, init_linear
from .checkpointing import run_blocks
from .embodiment_linear import EmbodimentLinear
from .flow import FlowHead, flow_args
from .gr00t_authors import GR00TAuthorsHead
from .layers import Attention, TimeEmbedding, feed_forward, zero_init
from .spec import HeadFields

logger = logging.getLogger(__name__)
NETWORKS = ("vlact", "authors")


@dataclass
class GR00TFields(HeadFields):
    """gr00t_width, gr00t_depth, gr00t_heads: the GR00T DiT (16 x 768, 12 heads).
    gr00t_use_state: add a proprioceptive state token (off: the authors pre-train without state).
    gr00t_embodiment_conditioning: one action input/output (and state) projection per entry of
    the embodiment table instead of the authors' shared ones. Unset (None) is the shared head,
    except when restoring a checkpoint whose config.json predates this field: that checkpoint was
    trained with the per-embodiment head, and it is rebuilt (`adopt_stored`). A policy records
    the value its head was built with, so its own checkpoints say which.
    gr00t_network: `vlact`, the network of this file, or `authors`, the authors' own network
    (`gr00t_authors.py`, LeRobot's GR00T blocks, needs diffusers), which also reads:
    gr00t_hidden_size (their decoder's and state encoder's hidden width), gr00t_output_dim (the
    DiT's output width), gr00t_future_tokens (learned tokens before the action tokens),
    gr00t_max_positions (rows of their action position table), gr00t_dropout (the DiT's),
    gr00t_interleave_self_attention (odd DiT blocks self-attend instead of reading z),
    gr00t_block_positions (0: none; N: diffusers' sinusoidal position code over N positions in
    every DiT block, their DiT's `positional_embeddings="sinusoidal"`)."""

    gr00t_width: int = 768
    gr00t_depth: int = 16
    gr00t_heads: int = 12
    gr00t_use_state: bool = False
    gr00t_embodiment_conditioning: bool | None = None
    gr00t_network: str = "vlact"
    gr00t_hidden_size: int = 1024
    gr00t_output_dim: int = 1024
    gr00t_future_tokens: int = 32
    gr00t_max_positions: int = 1024
    gr00t_dropout: float = 0.2
    gr00t_interleave_self_attention: bool = True
    gr00t_block_positions: int = 0

    def check(self) -> None:
        if self.gr00t_network not in NETWORKS:
            raise ValueError(f"--policy.gr00t_network: expected one of {list(NETWORKS)}, found {self.gr00t_network!r}")

    def adopt_stored(self, stored: dict) -> None:
        """A checkpoint written before `gr00t_embodiment_conditioning` existed has the per-embodiment
        GR00T head (the only one then); a value set for this run is kept."""
        predates_field = "gr00t" in stored.get("heads", []) and "gr00t_embodiment_conditioning" not in stored
        if self.gr00t_embodiment_conditioning is None and predates_field and "gr00t" in self.heads:
            logger.info("GR00T head: the checkpoint's config.json predates gr00t_embodiment_conditioning; "
                        "rebuilding the per-embodiment head it was trained with")
            self.gr00t_embodiment_conditioning = True


class DiTBlock(nn.Module):
    def __init__(self, width: int, heads: int, z_dim: int | None):
        super().__init__()
        self.norm_attn = nn.LayerNorm(width, elementwise_affine=False)
        self.attn = Attention(width, heads, kv_dim=z_dim)
        self.norm_ff = nn.LayerNorm(width, elementwise_affine=False)
        self.ff = feed_forward(width, 4 * width)
        self.ada = zero_init(nn.Linear(width, 6 * width))
        self.is_cross = z_dim is not None

    def forward(self, x: Tensor, cond: Tensor, z_kv, z_mask: Tensor) -> Tensor:
        s1, b1, g1, s2, b2, g2 = self.ada(cond)[:, None].chunk(6, dim=-1)
        h = self.norm_attn(x) * (1 + s1) + b1
        kv = z_kv if self.is_cross else self.attn.project_kv(h)
        x = x + (1 + g1) * self.attn(h, kv, z_mask if self.is_cross else None)
        h = self.norm_ff(x) * (1 + s2) + b2
        return x + (1 + g2) * self.ff(h)


class GR00THead(FlowHead):
    """Velocity field v(x_t, t; z, state[, embodiment]); z's keys/values projected once per pass.
    `conditioned`: per-embodiment projections (`EmbodimentLinear`) instead of shared `nn.Linear`s."""

    gradient_checkpointing = False  # recompute each block in backward (set by the policy)

    @classmethod
    def shape_mismatch_hint(cls, key: str, saved: tuple, wanted: tuple) -> str | None:
        """A per-embodiment checkpoint (stacked (E, out, in) projections) against a shared head, or back."""
        if key != "action_in.weight" or len(saved) == len(wanted):
            return None
        per_embodiment = len(saved) == 3
        return (f"the checkpoint's GR00T head is {'per-embodiment' if per_embodiment else 'shared'}: pass "
                f"--policy.gr00t_embodiment_conditioning={str(per_embodiment).lower()}, or --policy.reset_heads=true "
                "for a fresh head")

    def __init__(self, z_dim: int, width: int, depth: int, heads: int, state_dim: int,
                 num_embodiments: int, conditioned: bool, **flow):
        super().__init__(**flow)
        self.use_state = state_dim > 0
        self.conditioned = conditioned

        def projection(in_features: int, out_features: int) -> nn.Module:
            if conditioned:
                return EmbodimentLinear(num_embodiments, in_features, out_features)
            return nn.Linear(in_features, out_features)

        self.z_norm = nn.LayerNorm(z_dim)
        self.action_in = projection(self.action_dim, width)
        self.state_in = projection(state_dim, width) if self.use_state else None
        self.position = nn.Parameter(torch.zeros(1, self.chunk_size + int(self.use_state), width))
        self.time = TimeEmbedding(width)
        self.blocks = nn.ModuleList(DiTBlock(width, heads, z_dim if i % 2 == 0 else None) for i in range(depth))
        self.final_norm = nn.LayerNorm(width, elementwise_affine=False)
        self.final_ada = zero_init(nn.Linear(width, 2 * width))
        self.action_out = projection(width, self.action_dim)
        init_linear(self)
        for block in self.blocks:
            zero_init(block.ada)
        zero_init(self.final_ada)
        nn.init.trunc_normal_(self.position, std=0.02)

    def context(self, z: Tensor, z_mask: Tensor, inputs: HeadInputs) -> dict:
        z = self.z_norm(z.to(self.z_norm.weight.dtype))
        ids = inputs.embodiment_id
        ids = torch.zeros(z.shape[0], dtype=torch.long, device=z.device) if ids is None else ids.long()
        context = {"kv": [b.attn.project_kv(z) if b.is_cross else None for b in self.blocks],
                   "mask": z_mask, "ids": ids}
        if self.use_state:
            if inputs.state is None:
                raise KeyError("GR00T head with --policy.gr00t_use_state=true: expected 'observation.state' in the "
                               "batch, found none")
            context["state_token"] = self.project(self.state_in, inputs.state.float(), ids)[:, None]
        return context

    def project(self, layer: nn.Module, x: Tensor, ids: Tensor) -> Tensor:
        """x (B, ..., in) -> (B, ..., out): row b through embodiment ids[b]'s layer, or the shared one."""
        return layer(x, ids) if self.conditioned else layer(x)

    def velocity(self, x_t: Tensor, t: Tensor, context: dict) -> Tensor:
        x = self.project(self.action_in, x_t, context["ids"])
        if self.use_state:
            x = torch.cat([context["state_token"], x], dim=1)
        x = x + self.position
        cond = self.time(t)
        recompute = self.gradient_checkpointing and self.training
        x = run_blocks(self.blocks, x, cond, context["kv"], context["mask"], recompute)
        shift, scale = self.final_ada(cond)[:, None].chunk(2, dim=-1)
        x = self.final_norm(x) * (1 + scale) + shift
        return self.project(self.action_out, x[:, -self.chunk_size :], context["ids"])


def build_gr00t(config, z_dim: int, state_dim: int, num_embodiments: int) -> FlowHead:
    """The `gr00t` head: this file's network, or the authors' with `gr00t_network=authors`."""
    if config.gr00t_embodiment_conditioning is None:  # unset: the authors' shared head, recorded
        config.gr00t_embodiment_conditioning = False
    state_dim = state_dim if config.gr00t_use_state else 0
    if config.gr00t_network == "authors":
        return GR00TAuthorsHead(
            z_dim, config.gr00t_width, config.gr00t_depth, config.gr00t_heads, config.gr00t_hidden_size,
            config.gr00t_output_dim, config.gr00t_future_tokens, config.gr00t_max_positions, config.gr00t_dropout,
            config.gr00t_interleave_self_attention, config.gr00t_block_positions, state_dim, num_embodiments,
            config.gr00t_embodiment_conditioning, **flow_args(config),
        )
    return GR00THead(
        z_dim, config.gr00t_width, config.gr00t_depth, config.gr00t_heads,
        state_dim, num_embodiments,
        config.gr00t_embodiment_conditioning, **flow_args(config),
    )
