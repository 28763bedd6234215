"""OFT head: K action-query tokens in the prompt; an MLP maps each query's hidden state to an action.

Paper (appendix "Details of Action Heads"): a_hat_{t+k} = g(h_k), trained with L1, one pass.
The prompt ends with K `<|action_query|>` placeholders, which pass through every LLM layer as
the paper's appended query tokens and the authors' repeated placeholder token do, so by the first
trainable layer each query has attended to the images and the instruction. There the head's K
learned vectors (`query_embeddings`, zero at init: the start is the authors' placeholders) are
added to the query states (`oft_query_mode="observed"`). They train whatever is frozen below and
are re-initialised with the head. `"injected"` (checkpoints written before the field) replaces
the query states with them instead, so the queries see the observation only from that layer up.
With `oft_use_state` (off by default: the paper's OFT reads no state) the normalised
proprioceptive state, projected per embodiment, is added to every query's hidden state before
the MLP, as OpenVLA-OFT's proprio input does for LIBERO. With `oft_image_readout` = r > 0 (off by
default: the paper's OFT reads the queries alone) a readout of the image tokens is added there
too: each image token's last hidden state is projected to r features, and their concatenation over
every camera's tokens, position by position, is projected to the backbone width. It reads where in
the image something is without going through the queries' attention, which a randomly initialised
backbone spreads evenly over the prompt (docs/benchmarks.md, "ALOHA: an image-token readout").
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from ..pixels import tokens_per_image
from .base import ActionHead, HeadInputs, init_linear
from .embodiment_linear import EmbodimentLinear
from .spec import HeadFields
from .wrap import WrapLoss, blended_error, wrap_loss_from, wrap_term

logger = logging.getLogger(__name__)
OFT_QUERY_MODES = ("observed", "injected")


@dataclass
class OFTFields(HeadFields):
    """oft_hidden_dim: width of the OFT MLP (the paper: 5120 for the 2560-wide 4B backbone).
    oft_num_blocks: residual blocks in the OFT MLP (the paper: 2).
    oft_use_state: add the projected `observation.state` to the query states (off: the paper).
    oft_query_mode: "observed" (the placeholders' states at the first trainable layer plus the
    learned vectors) or "injected" (the learned vectors replace them). Unset (None) is
    "observed", except when restoring a checkpoint whose config.json predates this field: it was
    trained "injected" and is rebuilt so (`adopt_stored`). A policy records the mode it was built
    with.
    oft_image_readout: rank r of the readout of the image tokens added to every query state (0:
    none, the paper's OFT); it adds D x r + cameras x image tokens x r x D weights."""

    oft_hidden_dim: int = 5120
    oft_num_blocks: int = 2
    oft_use_state: bool = False
    oft_query_mode: str | None = None
    oft_image_readout: int = 0

    def check(self) -> None:
        if self.oft_image_readout < 0:
            raise ValueError(f"--policy.oft_image_readout: expected a rank >= 0 (0: no readout), found "
                             f"{self.oft_image_readout}")
        if self.oft_query_mode not in (None, *OFT_QUERY_MODES):
            raise ValueError(f"--policy.oft_query_mode: expected one of {list(OFT_QUERY_MODES)}, "
                             f"found {self.oft_query_mode!r}")

    def adopt_stored(self, stored: dict) -> None:
        """A checkpoint written before `oft_query_mode` existed injected its queries; a value set
        for this run is kept."""
        predates_field = "oft" in stored.get("heads", []) and "oft_query_mode" not in stored
        if self.oft_query_mode is None and predates_field and "oft" in self.heads:
            logger.info("OFT head: the checkpoint's config.json predates oft_query_mode; rebuilding the "
                        "injected queries it was trained with")
            self.oft_query_mode = "injected"


class ResidualBlock(nn.Module):
    """x + Linear(GELU(Linear(LayerNorm(x))))."""

    def __init__(self, dim: int):
        super().__init__()
        self.net = nn.Sequential(nn.LayerNorm(dim), nn.Linear(dim, dim), nn.GELU(), nn.Linear(dim, dim))

    def forward(self, x: Tensor) -> Tensor:
        return x + self.net(x)


class OFTHead(ActionHead):
    """(B, K, D) query states -> (B, K, action_dim) actions, K = chunk_size; with an image readout
    of rank r > 0 also (B, C, T, D) image-token states (`HeadInputs.image_states`), C x T = `image_tokens`."""

    compile_targets = ("forward",)

    def __init__(self, input_dim: int, hidden_dim: int, num_blocks: int, chunk_size: int, action_dim: int,
                 wrap: WrapLoss | None = None, state_dim: int = 0, num_embodiments: int = 1,
                 query_mode: str = "observed", image_tokens: int = 0, image_rank: int = 0):
        super().__init__()
        self.n_queries = chunk_size
        self.query_mode = query_mode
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
        if query_mode == "observed":
            nn.init.zeros_(self.query_embeddings)
        else:
            nn.init.trunc_normal_(self.query_embeddings, std=0.02)
        self.state_in = EmbodimentLinear(num_embodiments, state_dim, input_dim) if state_dim else None
        self.reads_image_tokens = image_rank > 0
        if self.reads_image_tokens:
            self.image_in = nn.Linear(input_dim, image_rank)
            self.image_out = nn.Linear(image_tokens * image_rank, input_dim)
            init_linear(self.image_in)
            init_linear(self.image_out)

    def forward(self, z: Tensor, inputs: HeadInputs | None = None) -> Tensor:
        queries = z[:, self.query_positions].float()
        if self.state_in is not None:
            if inputs is None or inputs.state is None:
                raise KeyError("OFT head with --policy.oft_use_state=true: expected 'observation.state' in the batch, "
                               "found none")
            ids = inputs.embodiment_id
            ids = torch.zeros(z.shape[0], dtype=torch.long, device=z.device) if ids is None else ids.long()
            queries = queries + self.state_in(inputs.state.float(), ids)[:, None]
        if self.reads_image_tokens:
            if inputs is None or inputs.image_states is None:
                raise KeyError("OFT head with --policy.oft_image_readout: expected the image-token states "
                               "(HeadInputs.image_states), found none")
            features = self.image_in(inputs.image_states.float()).flatten(1)
            queries = queries + self.image_out(features)[:, None]
        return self.mlp(queries)

    def loss(self, z: Tensor, z_mask: Tensor, targets, inputs: HeadInputs) -> Tensor:
        """L1 over the supervised elements; on joint elements the wrap term replaces it (the
        authors' form) or is added to it (L_total = L_action + L_wrap)."""
        prediction = self(z, inputs)
        error = (prediction - targets.actions).abs()
        self.last_wrap = None
        if self.wrap is None or targets.periodic is None:
            return targets.reduce(error, targets.valid)
        on_joints = targets.valid * targets.periodic[:, None, :]
        if self.wrap.replaces_oft_l1:  # logged: the joint elements' share of the loss
            error = torch.where(on_joints.bool(), blended_error(self.wrap, prediction, targets.actions), error)
            self.last_wrap = targets.reduce(error * on_joints, targets.valid).detach()
            return targets.reduce(error, targets.valid)
        term = wrap_term(self.wrap, prediction, targets.actions, on_joints, targets.reduce)
        self.last_wrap = term.detach()
        return targets.reduce(error, targets.valid) + term

    def sample(self, z: Tensor, z_mask: Tensor, inputs: HeadInputs, noise: Tensor | None = None) -> Tensor:
        return self(z, inputs)


def image_token_count(config) -> int:
    """Image tokens of every camera of the policy: cameras x the backbone's tokens per image."""
    vision = config.vlm_config["vision_config"]
    per_image = tokens_per_image(tuple(config.image_size), vision["patch_size"], vision["spatial_merge_size"])
    return len(config.camera_keys) * per_image


def build_oft(config, z_dim: int, state_dim: int, num_embodiments: int) -> OFTHead:
    if config.oft_query_mode is None:  # unset: the placeholders through every layer, recorded
        config.oft_query_mode = "observed"
    image_tokens = image_token_count(config) if config.oft_image_readout else 0
    return OFTHead(z_dim, config.oft_hidden_dim, config.oft_num_blocks, config.chunk_size, config.action_dim,
                   wrap_loss_from(config), state_dim if config.oft_use_state else 0, num_embodiments,
                   config.oft_query_mode, image_tokens, config.oft_image_readout)
