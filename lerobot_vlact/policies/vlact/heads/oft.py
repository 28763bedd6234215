"""OFT head: K action-query tokens in the prompt; an MLP maps each query's hidden state to an action.

Paper (appendix "Details of Action Heads"): a_hat_{t+k} = g(h_k), trained with L1, one pass.
"""

from __future__ import annotations

from torch import Tensor, nn

from .base import ActionHead, init_linear, masked_mean
from .wrap import WrapLoss, split_periodic, wrap_term


class ResidualBlock(nn.Module):
    """x + Linear(GELU(Linear(LayerNorm(x))))."""

    def __init__(self, dim: int):
        super().__init__()
        self.net = nn.Sequential(nn.LayerNorm(dim), nn.Linear(dim, dim), nn.GELU(), nn.Linear(dim, dim))

    def forward(self, x: Tensor) -> Tensor:
        return x + self.net(x)


class OFTHead(ActionHead):
    """(B, K, D) query states -> (B, K, action_dim) actions, K = chunk_size."""

    def __init__(self, input_dim: int, hidden_dim: int, num_blocks: int, chunk_size: int, action_dim: int,
                 wrap: WrapLoss | None = None):
        super().__init__()
        self.n_queries = chunk_size
        self.wrap = wrap
        self.mlp = nn.Sequential(
            nn.LayerNorm(input_dim),
            nn.Linear(input_dim, hidden_dim),
            nn.GELU(),
            *[ResidualBlock(hidden_dim) for _ in range(num_blocks)],
            nn.LayerNorm(hidden_dim),
            nn.Linear(hidden_dim, action_dim),
        )
        init_linear(self)

    def forward(self, z: Tensor) -> Tensor:
        return self.mlp(z[:, -self.n_queries :].float())

    def loss(self, z: Tensor, z_mask: Tensor, actions: Tensor, valid: Tensor, extras: dict) -> Tensor:
        prediction = self(z)
        if self.wrap is None:
            return masked_mean((prediction - actions).abs(), valid)
        plain, periodic = split_periodic(valid, extras.get("periodic"))
        loss = masked_mean((prediction - actions).abs(), plain)
        if periodic is not None:  # absolute joints: the wrap-aware residual instead of the raw one
            loss = loss + self.wrap.weight * wrap_term(prediction, actions, periodic, self.wrap.blend)
        return loss

    def sample(self, z: Tensor, z_mask: Tensor, extras: dict, noise: Tensor | None = None) -> Tensor:
        return self(z)
