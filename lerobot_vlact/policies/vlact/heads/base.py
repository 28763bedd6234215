"""What every action head provides; the policy only talks to heads through this contract."""

from __future__ import annotations

from abc import ABC, abstractmethod

from torch import Tensor, nn


class ActionHead(nn.Module, ABC):
    """Reads the backbone latent z and predicts an action chunk (B, chunk_size, action_dim).

    z: (B, L, D) last hidden states, left-padded; z_mask: (B, L), 1 on real tokens.
    `n_queries` action-query tokens are appended to the prompt for this head (0 if none):
    they are the last `n_queries` positions of z. `extras` holds optional per-sample inputs:
    "state" (B, state_dim) normalised proprioception, "embodiment_id" (B,) long.
    """

    n_queries: int = 0

    @abstractmethod
    def loss(self, z: Tensor, z_mask: Tensor, actions: Tensor, valid: Tensor, extras: dict) -> Tensor:
        """Scalar training loss; valid (B, chunk_size, action_dim) float weights, 0 where a target
        does not count (padding, an embodiment's inactive slots, cleaned steps)."""

    @abstractmethod
    def sample(self, z: Tensor, z_mask: Tensor, extras: dict, noise: Tensor | None = None) -> Tensor:
        """Predicted chunk (B, chunk_size, action_dim) for inference (`noise`: flow heads' start)."""


def masked_mean(values: Tensor, valid: Tensor) -> Tensor:
    """Weighted mean of `values` with weights `valid` (a finite 0 when every weight is 0)."""
    valid = valid.to(values.dtype)
    return (values * valid).sum() / valid.sum().clamp_min(1e-6)


def init_linear(module: nn.Module) -> None:
    """Truncated-normal weights and zero biases for every Linear in `module`."""
    for layer in module.modules():
        if isinstance(layer, nn.Linear):
            nn.init.trunc_normal_(layer.weight, std=0.02)
            if layer.bias is not None:
                nn.init.zeros_(layer.bias)



