"""What every action head provides; the policy only talks to heads through this contract."""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from torch import Tensor, nn


@dataclass(frozen=True)
class HeadInputs:
    """Per-sample inputs a head may read besides z: `state` (B, state_dim) normalised
    proprioception (None without `observation.state`), `embodiment_id` (B,) long (None: row 0).
    A token-emitting head (`emits_tokens`) also gets, in training, `token_states` (B, S + 1, D), the
    states from the last prompt position through its S appended tokens, and `token_targets`
    (B, S + 1) what each predicts; at inference `decode`, (B, 1) token ids -> (B, 1, D) states of
    the backbone continuing its cached pass. A head that `reads_image_tokens` also gets
    `image_states` (B, C, T, D): the last hidden states at each camera's T image tokens, in the
    order of the policy's cameras (`config.camera_keys`), zero for a camera the sample's prompt lacks."""

    state: Tensor | None = None
    embodiment_id: Tensor | None = None
    token_states: Tensor | None = None
    token_targets: Tensor | None = None
    decode: Callable[[Tensor], Tensor] | None = None
    image_states: Tensor | None = None


class ActionHead(nn.Module, ABC):
    """Reads the backbone latent z and predicts an action chunk (B, chunk_size, action_dim).

    z: (B, L, D) last hidden states, left-padded; z_mask: (B, L), 1 on real tokens.
    Query ownership: a head with `n_queries` > 0 owns that many action-query tokens and their
    embeddings (`query_embeddings`, (n_queries, D)). The policy appends every owner's queries to
    the prompt, one block per head in `--policy.heads` order, and tells each head its slice of z
    (`query_positions`, counted from the end; see `queries.py`): z[:, head.query_positions].
    `query_mode`: "observed", the embeddings are added to the placeholders' states at the first
    trainable LLM layer, or "injected", they replace them there.
    `compile_targets`: the methods `--policy.compile_model` compiles (none by default).
    """

    n_queries: int = 0
    query_positions: slice = slice(0, 0)
    query_mode: str = "observed"
    compile_targets: tuple[str, ...] = ()
    is_flow: bool = False  # integrates a velocity field at inference (PI, GR00T): RTC applies
    emits_tokens: bool = False  # owns new vocabulary ids (`token_embeddings`) the backbone predicts (FAST)
    reads_image_tokens: bool = False  # reads `HeadInputs.image_states` (OFT with `oft_image_readout`)
    last_wrap: Tensor | None = None  # (N,) detached wrap-aware part of the last `loss` (None: none), logged

    @classmethod
    def shape_mismatch_hint(cls, key: str, saved: tuple, wanted: tuple) -> str | None:
        """What to pass when the checkpoint's tensor `key` (relative to the head) has shape `saved`
        and this head's has `wanted`; None: the generic advice (a fresh head) applies."""
        return None

    @abstractmethod
    def loss(self, z: Tensor, z_mask: Tensor, targets, inputs: HeadInputs) -> Tensor:
        """Per-sample training loss (B,): its element losses reduced over the supervised elements
        (`targets.valid`) by `targets.reduce` (`--policy.loss_normalization`), with the wrap-aware
        term on absolute-joint elements. The mean of the (B,) values is the head's batch loss.
        Unweighted: the policy applies `targets.weight` and takes the mean over the batch."""

    @abstractmethod
    def sample(self, z: Tensor, z_mask: Tensor, inputs: HeadInputs, noise: Tensor | None = None) -> Tensor:
        """Predicted chunk (B, chunk_size, action_dim) for inference (`noise`: flow heads' start)."""

    def save_files(self, folder: Path) -> None:
        """Write what the head needs besides its weights into the checkpoint folder (FAST: its tokenizer)."""

    def init_from_pretrained(self) -> dict | None:
        """Fill the parts a fresh head takes from a pretrained model (PI: a Qwen3 language model's
        layers) and return the report of what was loaded; None when the head has no such parts.
        The policy calls it on every head it builds fresh: in a new run, and after loading a
        checkpoint whose weights did not include the head (never on a restored head)."""
        return None


def per_sample_mean(values: Tensor, valid: Tensor) -> Tensor:
    """(N, ...) values and 0/1 weights -> (N,) mean over each row's valid elements (0 if none)."""
    valid = valid.to(values.dtype)
    dims = tuple(range(1, values.ndim))
    return (values * valid).sum(dims) / valid.sum(dims).clamp_min(1.0)


def batch_element_shares(values: Tensor, valid: Tensor) -> Tensor:
    """(N, ...) values and 0/1 weights -> (N,) shares whose mean is the sum of all valid elements
    over the count of valid elements in the whole batch (0 if none): row n's sum x N / count. A
    weight applied to each share afterwards sits in the numerator only (the authors' masked mean)."""
    valid = valid.to(values.dtype)
    dims = tuple(range(1, values.ndim))
    return (values * valid).sum(dims) * values.shape[0] / valid.sum().clamp_min(1.0)


REDUCTIONS = {"batch_elements": batch_element_shares, "per_sample": per_sample_mean}


def init_linear(module: nn.Module) -> None:
    """Truncated-normal weights and zero biases for every Linear in `module`."""
    for layer in module.modules():
        if isinstance(layer, nn.Linear):
            nn.init.trunc_normal_(layer.weight, std=0.02)
            if layer.bias is not None:
                nn.init.zeros_(layer.bias)
