"""OFT head: K action-query tokens in the prompt; an MLP maps each query's hidden state to an action.

Paper (appendix "Details of Action Heads"): a_hat_{t+k} = g(h_k), trained with L1, one pass.
The K queries are K distinct learned embeddings owned by the head (`query_embeddings`): the
backbone places them at the query positions of its first trainable layer, so they train
whatever is frozen below and are re-initialised with the head.
With `oft_use_state` (off by default: the paper's OFT reads no state) the normalised
proprioceptive state, projected per embodiment, is added to every query's hidden state before
the MLP, as OpenVLA-OFT's proprio input does for LIBERO.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from .base import ActionHead, HeadInputs, init_linear, per_sample_mean
from .embodiment_linear import EmbodimentLinear
from .spec import HeadFields
from .wrap import WrapLoss, wrap_loss_from, wrap_term


@dataclass
class OFTFields(HeadFields):
    """oft_hidden_dim: width of the OFT MLP (the paper: 5120 for the 2560-wide 4B backbone).
    oft_num_blocks: residual blocks in the OFT MLP (the paper: 2).
    oft_use_state: add the projected `observation.state` to the query states (off: the paper)."""

    oft_hidden_dim: int = 5120
    oft_num_blocks: int = 2
    oft_use_state: bool = False


class ResidualBlock(nn.Module):
    """x + Linear(GELU(Linear(LayerNorm(x))))."""

    def __init__(self, dim: int):
        super().__init__()
        self.net = nn.Sequential(nn.LayerNorm(dim), nn.Linear(dim, dim), nn.GELU(), nn.Linear(dim, dim))

    def forward(self, x: Tensor) -> Tensor:
        return x + self.net(x)


class OFTHead(ActionHead):
    """(B, K, D) query states -> (B, K, action_dim) actions, K = chunk_size."""

    compile_targets = ("forward",)

    def __init__(self, input_dim: int, hidden_dim: int, num_blocks: int, chunk_size: int, action_dim: int,
                 wrap: WrapLoss | None = None, state_dim: int = 0, num_embodiments: int = 1):
        super().__init__()
        self.n_queries = chunk_size
        self.query_positions = slice(-chunk_size, None)  # alone; the policy assigns its own slice
        self.wrap = wrap
        self.query_embeddings = nn.Parameter(torch.empty(chunk_size, input_dim))
        self.mlp = nn.Sequential(
            nn.LayerNorm(input_dim),
            nn.Linear(input_dim, hidden_dim),
            nn.GELU(),
            *[ResidualBlock(hidden_dim) for _ in range(num_blocks)],
            nn.LayerNorm(hidden_dim),
            nn.Linear(hidden_dim, action_dim),
        )
        init_linear(self)
        nn.init.trunc_normal_(self.query_embeddings, std=0.02)
        self.state_in = EmbodimentLinear(num_embodiments, state_dim, input_dim) if state_dim else None

    def forward(self, z: Tensor, inputs: HeadInputs | None = None) -> Tensor:
        queries = z[:, self.query_positions].float()
        if self.state_in is not None:
            if inputs is None or inputs.state is None:
                raise KeyError("OFT head with --policy.oft_use_state=true: expected 'observation.state' in the batch, "
                               "found none")
            ids = inputs.embodiment_id
            ids = torch.zeros(z.shape[0], dtype=torch.long, device=z.device) if ids is None else ids.long()
            queries = queries + self.state_in(inputs.state.float(), ids)[:, None]
        return self.mlp(queries)

    def loss(self, z: Tensor, z_mask: Tensor, targets, inputs: HeadInputs) -> Tensor:
        prediction = self(z, inputs)
        loss = per_sample_mean((prediction - targets.actions).abs(), targets.valid)
        if self.wrap is not None and targets.periodic is not None:  # L_total = L_action + L_wrap
            on_joints = targets.valid * targets.periodic[:, None, :]
            loss = loss + wrap_term(self.wrap, prediction, targets.actions, on_joints)
        return loss

    def sample(self, z: Tensor, z_mask: Tensor, inputs: HeadInputs, noise: Tensor | None = None) -> Tensor:
        return self(z, inputs)


def build_oft(config, z_dim: int, state_dim: int, num_embodiments: int) -> OFTHead:
    return OFTHead(z_dim, config.oft_hidden_dim, config.oft_num_blocks, config.chunk_size, config.action_dim,
                   wrap_loss_from(config), state_dim if config.oft_use_state else 0, num_embodiments)
