"""What every action head provides; the policy only talks to heads through this contract."""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

from torch import Tensor, nn


@dataclass(frozen=True)
class HeadInputs:
    """Per-sample inputs a head may read besides z: `state` (B, state_dim) normalised
    proprioception (None without `observation.state`), `embodiment_id` (B,) long (None: row 0)."""

    state: Tensor | None = None
    embodiment_id: Tensor | None = None


class ActionHead(nn.Module, ABC):
    """Reads the backbone latent z and predicts an action chunk (B, chunk_size, action_dim).

    z: (B, L, D) last hidden states, left-padded; z_mask: (B, L), 1 on real tokens.
    Query ownership: a head with `n_queries` > 0 owns that many action-query tokens and their
    embeddings (`query_embeddings`, (n_queries, D)). The policy appends every owner's queries to
    the prompt, one block per head in `--policy.heads` order, and tells each head its slice of z
    (`query_positions`, counted from the end; see `queries.py`): z[:, head.query_positions].
    `compile_targets`: the methods `--policy.compile_model` compiles (none by default).
    """

    n_queries: int = 0
    query_positions: slice = slice(0, 0)
    compile_targets: tuple[str, ...] = ()
    is_flow: bool = False  # integrates a velocity field at inference (PI, GR00T): RTC applies

    @abstractmethod
    def loss(self, z: Tensor, z_mask: Tensor, targets, inputs: HeadInputs) -> Tensor:
        """Per-sample training loss (B,): each sample's mean over its own supervised elements
        (`targets.valid`), plus the wrap-aware term on its absolute-joint elements. Unweighted:
        the policy applies `targets.weight` and reduces over the batch."""

    @abstractmethod
    def sample(self, z: Tensor, z_mask: Tensor, inputs: HeadInputs, noise: Tensor | None = None) -> Tensor:
        """Predicted chunk (B, chunk_size, action_dim) for inference (`noise`: flow heads' start)."""


def per_sample_mean(values: Tensor, valid: Tensor) -> Tensor:
    """(N, ...) values and 0/1 weights -> (N,) mean over each row's valid elements (0 if none)."""
    valid = valid.to(values.dtype)
    dims = tuple(range(1, values.ndim))
    return (values * valid).sum(dims) / valid.sum(dims).clamp_min(1.0)


def init_linear(module: nn.Module) -> None:
    """Truncated-normal weights and zero biases for every Linear in `module`."""
    for layer in module.modules():
        if isinstance(layer, nn.Linear):
            nn.init.trunc_normal_(layer.weight, std=0.02)
            if layer.bias is not None:
                nn.init.zeros_(layer.bias)
