"""New vocabulary entries owned by a head: token ids past the backbone's embedding table.

`extend_vocabulary(vlm, heads, name)` gives the token ids `first, first + 1, ...` (first = the rows
of Qwen3-VL's input embedding) to the rows of `heads[name].token_embeddings` (n, D), the FAST
head's action tokens. The head is looked up at every call, so the rows are those of whatever
module holds that place now (PEFT's trained copy of a head among its `modules_to_save`). Prompts, the vision tower's placeholder scatter, the rotary positions and the KV
cache then treat them as any other token id. The rows stay the head's parameters (trained,
frozen, reset and saved with the head, `heads.<name>.token_embeddings`); the backbone's own
table, its shape and its state-dict names are untouched, so a checkpoint without the head loads
as before. The embedding module's class is swapped for a subclass (its parameters stay where
they are); it looks the ids up in both tables and keeps each id's own row.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn


class ExtendedVocabularyEmbedding(nn.Embedding):
    """`nn.Embedding` whose ids >= `num_embeddings` are rows of `vlact_rows_owner[0][vlact_rows_owner[1]]`'s
    `token_embeddings`."""

    vlact_rows_owner: tuple[nn.ModuleDict, str]  # set with object.__setattr__: not a child of this module

    def forward(self, ids: Tensor) -> Tensor:
        base = super().forward(ids.clamp(max=self.num_embeddings - 1))
        heads, name = self.vlact_rows_owner
        rows = heads[name].token_embeddings
        extra = F.embedding((ids - self.num_embeddings).clamp(0, rows.shape[0] - 1), rows)
        return torch.where((ids >= self.num_embeddings)[..., None], extra.to(base.dtype), base)


def extend_vocabulary(vlm: nn.Module, heads: nn.ModuleDict, name: str) -> int:
    """Route the ids past `vlm`'s input embedding table to `heads[name].token_embeddings`; returns the
    first such id. One owner per backbone."""
    embedding = vlm.get_input_embeddings()
    if isinstance(embedding, ExtendedVocabularyEmbedding):
        raise ValueError("the backbone's vocabulary is already extended by a head: expected one token-emitting head, "
                         f"found a second ({name!r})")
    if type(embedding) is not nn.Embedding:
        raise TypeError(f"vocabulary extension: expected the backbone's input embedding to be nn.Embedding, found "
                        f"{type(embedding).__name__}")
    embedding.__class__ = ExtendedVocabularyEmbedding
    object.__setattr__(embedding, "vlact_rows_owner", (heads, name))
    return embedding.num_embeddings
