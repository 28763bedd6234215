"""FAST head: the action chunk as discrete tokens that the backbone itself predicts, next token by next token.

Paper (appendix "Details of Action Heads"): FAST (Pertsch et al., 2025) compresses a chunk by a
per-dimension DCT, quantisation and BPE (`fast_tokenizer.py`); the VLM is trained with next-token
cross-entropy on the action tokens and decodes them autoregressively at inference.

- Vocabulary: the tokenizer's n tokens and an end-of-chunk token are n + 1 new token ids of the
  Qwen3-VL vocabulary, past its own table (`vocabulary_extension`); their rows
  (`token_embeddings`, (n + 1, D)) are this head's parameters, and the head's logits are the final
  hidden states times those rows (tied, as Qwen3-VL ties its own embeddings and `lm_head`).
- Training: the policy appends each sample's tokens after the prompt and the action queries in the
  same backbone pass (right-padded). Attention is causal, so no position before them reads them:
  the other heads read the same features with or without FAST. The loss is the cross-entropy of
  each token and of the end token, from the position before it; nothing else is supervised.
- Inference: greedy decoding through the backbone's KV cache (`inputs.decode`, one new token a
  step), at most chunk x dims + 1 tokens (every token is at least one coefficient), then
  `FastTokenizer.decode`. A sequence that is not a whole chunk is the logged event
  `fast_undecodable_chunk` and takes the tokenizer's fallback, never an exception.
- The tokenizer a head was trained with is saved in the checkpoint (`fast_tokenizer/`, JSON only)
  and restored with it.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .base import ActionHead, HeadInputs
from .fast_tokenizer import CONFIG_FILE, TOKENIZER_FOLDER, FastTokenizer
from .spec import HeadFields

logger = logging.getLogger(__name__)
CHECKPOINT_FOLDER = "fast_tokenizer"
TOKENIZER_FILES = (CONFIG_FILE, f"{TOKENIZER_FOLDER}/tokenizer.json", f"{TOKENIZER_FOLDER}/tokenizer_config.json")
IGNORED = -100


@dataclass
class FASTFields(HeadFields):
    """fast_tokenizer_path: the FAST tokenizer folder (`vlact-fit-fast-tokenizer`, or LeRobot's
    `lerobot-train-tokenizer`) of a fresh FAST head. A restored head uses the one saved in its
    checkpoint; a path given then must come with a fresh head (`--policy.reset_heads=true`)."""

    fast_tokenizer_path: str | None = None


class FASTHead(ActionHead):
    """Token states (B, S + 1, D) -> next-token logits over its n + 1 tokens; greedy decoding at inference."""

    emits_tokens = True

    def __init__(self, tokenizer: FastTokenizer, z_dim: int, chunk_size: int, action_dim: int):
        super().__init__()
        if (tokenizer.time_horizon, tokenizer.action_dim) != (chunk_size, action_dim):
            raise ValueError(f"--policy.fast_tokenizer_path: expected a tokenizer of ({chunk_size}, {action_dim}) "
                             f"chunks (--policy.chunk_size, the predicted action dims), found "
                             f"({tokenizer.time_horizon}, {tokenizer.action_dim}); fit one with vlact-fit-fast-tokenizer "
                             f"--chunk-size {chunk_size}")
        self.tokenizer = tokenizer
        self.end_token = len(tokenizer.bpe)  # local id; the tokenizer's own ids come first
        self.token_embeddings = nn.Parameter(torch.empty(self.end_token + 1, z_dim))
        nn.init.trunc_normal_(self.token_embeddings, std=0.02)
        self.first_token_id: int | None = None  # global id of local token 0, set by `extend_vocabulary`'s caller
        self.tokenizer_given = False  # from --policy.fast_tokenizer_path (not the checkpoint's): rows must be fresh

    @classmethod
    def shape_mismatch_hint(cls, key: str, saved: tuple, wanted: tuple) -> str | None:
        if key == "token_embeddings":
            return (f"the checkpoint's FAST head has {saved[0] - 1} action tokens, this run's tokenizer "
                    f"{wanted[0] - 1}: leave --policy.fast_tokenizer_path unset to keep the checkpoint's "
                    "tokenizer, or pass --policy.reset_heads=true for a fresh FAST head")
        return None

    def token_ids(self, targets) -> list[list[int]]:
        """Per sample, the global ids of its target chunk's tokens (one device-to-host copy of the targets)."""
        chunks = targets.actions.detach().float().cpu().numpy()
        return [[self.first_token_id + t for t in row] for row in self.tokenizer.encode(chunks)]

    def token_targets(self, token_ids: list[list[int]], device) -> Tensor:
        """(B, S + 1) local ids the states predict: each sample's tokens, its end token, then IGNORED."""
        length = max(len(row) for row in token_ids) + 1
        targets = torch.full((len(token_ids), length), IGNORED, dtype=torch.long)
        for i, row in enumerate(token_ids):
            targets[i, : len(row) + 1] = torch.tensor([t - self.first_token_id for t in row] + [self.end_token])
        return targets.to(device)

    def logits(self, states: Tensor) -> Tensor:
        return states.float() @ self.token_embeddings.float().T

    def loss(self, z: Tensor, z_mask: Tensor, targets, inputs: HeadInputs) -> Tensor:
        """Per-sample next-token cross-entropy over its tokens and end token (`targets.reduce`)."""
        if inputs.token_states is None or inputs.token_targets is None:
            raise KeyError("FAST head: expected the states of its token positions from the policy's backbone pass, "
                           "found none")
        labels = inputs.token_targets
        logits = self.logits(inputs.token_states)
        ce = F.cross_entropy(logits.transpose(1, 2), labels.clamp_min(0), reduction="none")
        return targets.reduce(ce, (labels != IGNORED).float())

    def sample(self, z: Tensor, z_mask: Tensor, inputs: HeadInputs, noise: Tensor | None = None) -> Tensor:
        """Greedy decoding from the last prompt position through `inputs.decode`; (B, T, A) decoded chunks."""
        if inputs.decode is None:
            raise KeyError("FAST head: expected the backbone's decoding step (inputs.decode) from the policy, found none")
        states = z[:, -1]
        rows: list[list[int]] = [[] for _ in range(z.shape[0])]
        done = np.zeros(z.shape[0], dtype=bool)
        steps = self.tokenizer.time_horizon * self.tokenizer.action_dim + 1
        for step in range(steps):
            local = self.logits(states).argmax(-1)
            for i, token in enumerate(local.tolist()):  # the stopping test reads each step's tokens
                done[i] |= token == self.end_token
                if not done[i]:
                    rows[i].append(token)
            if done.all() or step == steps - 1:
                break
            states = inputs.decode(local[:, None] + self.first_token_id)[:, -1]
        chunks, _ = self.tokenizer.decode(rows)
        return torch.as_tensor(chunks, dtype=torch.float32, device=z.device)

    def save_files(self, folder: Path) -> None:
        self.tokenizer.save(Path(folder) / CHECKPOINT_FOLDER)


def _checkpoint_tokenizer(pretrained_path, revision) -> Path | None:
    """The FAST tokenizer folder saved in a policy checkpoint (downloaded for a Hub id), or None."""
    if Path(pretrained_path).is_dir():
        folder = Path(pretrained_path) / CHECKPOINT_FOLDER
        return folder if (folder / CONFIG_FILE).is_file() else None
    import huggingface_hub
    from huggingface_hub.errors import EntryNotFoundError

    try:
        paths = [huggingface_hub.hf_hub_download(str(pretrained_path), f"{CHECKPOINT_FOLDER}/{name}", revision=revision)
                 for name in TOKENIZER_FILES]
    except EntryNotFoundError:
        return None
    return Path(paths[0]).parent


def build_fast(config, z_dim: int, state_dim: int, num_embodiments: int) -> FASTHead:
    """The tokenizer: `fast_tokenizer_path`, else the restored checkpoint's own. The field is then
    cleared: from here on the policy's checkpoints carry the tokenizer (`fast_tokenizer/`)."""
    folder = given = config.fast_tokenizer_path
    if folder is None and config.pretrained_path is not None:
        folder = _checkpoint_tokenizer(config.pretrained_path, config.pretrained_revision)
    if folder is None:
        raise ValueError("--policy.fast_tokenizer_path: expected a FAST tokenizer folder for the fresh FAST head, found "
                         "none; fit one on your training data with `vlact-fit-fast-tokenizer OUT "
                         f"--dataset.repo_id=... --chunk-size {config.chunk_size}`")
    # a folder that leaves the chunk shape open (the Hub's universal physical-intelligence/fast) takes the policy's
    tokenizer = FastTokenizer.load(folder, time_horizon=config.chunk_size, action_dim=config.action_dim)
    head = FASTHead(tokenizer, z_dim, config.chunk_size, config.action_dim)
    head.tokenizer_given = given is not None
    config.fast_tokenizer_path = None
    return head
