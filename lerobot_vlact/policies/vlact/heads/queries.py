"""Action-query ownership: each head with queries gets its own slice of the query block.

The query block is the last `sum(n_queries)` tokens of the prompt: one run per query-owning
head, in `--policy.heads` order. With a single owner (OFT today) the block is exactly its
`n_queries` positions at the end, so prompts, positions and state-dict names are those of a
policy that knows only that head.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
from torch import Tensor

from .base import ActionHead


def assign_query_positions(heads: Mapping[str, ActionHead]) -> int:
    """Set each owner's `query_positions` (its slice of z's sequence axis, counted from the end)
    and return the block's length (0 when no head owns queries)."""
    total = sum(head.n_queries for head in heads.values())
    start = -total
    for head in heads.values():
        if head.n_queries:
            stop = start + head.n_queries
            head.query_positions = slice(start, stop if stop else None)
            start = stop
    return total


def query_placement(heads: Mapping[str, ActionHead]) -> str:
    """How the owners' embeddings meet the placeholders' states at the first trainable layer:
    "observed" (added to them) or "injected" (replacing them); every owner must agree."""
    modes = {head.query_mode for head in heads.values() if head.n_queries}
    if len(modes) > 1:
        raise ValueError(f"heads owning action queries: expected one query mode, found {sorted(modes)} "
                         "(set --policy.oft_query_mode)")
    return modes.pop() if modes else "observed"


def query_embeddings(heads: Mapping[str, ActionHead]) -> Tensor | None:
    """(block length, D) every owner's `query_embeddings` in block order, or None without owners."""
    owned = [head.query_embeddings for head in heads.values() if head.n_queries]
    if not owned:
        return None
    return owned[0] if len(owned) == 1 else torch.cat(owned)
