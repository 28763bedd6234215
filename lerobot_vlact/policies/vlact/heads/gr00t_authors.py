"""The authors' GR00T network (`--policy.gr00t_network=authors`), built from LeRobot's GR00T blocks.

Their `FlowmatchingActionHead` (starVLA's GR00T_ActionHeader.py), velocity for noisy actions x_t
at time t: the action encoder embeds x_t and a sinusoidal code of the bucketed time
int(1000 t) (concatenated, swish MLP); learned position rows are added; an optional state token,
the learned `future_tokens` and the action tokens form the DiT's sequence; the DiT (diffusers
blocks: AdaLayerNorm on the first norm of each block, cross-attention to z, self-attention in
odd blocks when interleaved, dropout, optionally diffusers' sinusoidal position code after each
first norm) is conditioned on the same bucketed time; a ReLU MLP
decodes the action tokens. Their flow time: t = (s_max - s) / s_max, s ~ Beta(alpha, beta)
clamped to s_max (`flow_time_scale`).

From LeRobot (`lerobot.policies.groot`, diffusers-backed): the DiT as is (`cross_attention_dit.DiT`,
the same module names as theirs, so its tensors map by name), `MultiEmbodimentActionEncoder` and
`CategorySpecificMLP` (their ActionEncoder and MLP with one category, or one per embodiment with
`gr00t_embodiment_conditioning=true`). Like theirs, the DiT cross-attends to every position of z
(neither DiT passes a key mask). z is reused across the Euler steps (one backbone pass); the
DiT's cross-attention projects it again at each step. `authors_state_dict_map` maps their head's
state dict onto this one.
"""

from __future__ import annotations

import importlib.util

import torch
from torch import Tensor, nn

from .base import HeadInputs
from .flow import FlowHead

TIME_BUCKETS = 1000  # their num_timestep_buckets
INSTALL_HINT = 'pip install "lerobot_policy_vlact[bench]" (or lerobot[groot])'


def groot_blocks():
    """LeRobot's GR00T modules (DiT, action encoder, MLP); a clear ImportError without diffusers."""
    if importlib.util.find_spec("diffusers") is None:
        raise ImportError(f"the GR00T head with --policy.gr00t_network=authors is built on LeRobot's GR00T blocks, "
                          f"which need diffusers; expected it installed, found none: {INSTALL_HINT}")
    from lerobot.policies.groot.action_head.cross_attention_dit import DiT
    from lerobot.policies.groot.groot_n1_7 import CategorySpecificMLP, MultiEmbodimentActionEncoder

    return DiT, MultiEmbodimentActionEncoder, CategorySpecificMLP


class GR00TAuthorsHead(FlowHead):
    """Velocity field of the authors' GR00T network; module names are theirs (`model`,
    `action_encoder`, `action_decoder`, `future_tokens`, `position_embedding`, `state_encoder`)."""

    def __init__(self, z_dim: int, width: int, depth: int, heads: int, hidden_size: int, output_dim: int,
                 future_tokens: int, positions: int, dropout: float, interleave: bool, block_positions: int,
                 state_dim: int, num_embodiments: int, conditioned: bool, **flow):
        super().__init__(**flow)
        if width % heads:
            raise ValueError(f"--policy.gr00t_width: expected a multiple of --policy.gr00t_heads ({heads}), found {width}")
        if positions < self.chunk_size:
            raise ValueError(f"--policy.gr00t_max_positions: expected >= chunk_size ({self.chunk_size}), found {positions}")
        DiT, ActionEncoder, MLP = groot_blocks()
        categories = num_embodiments if conditioned else 1
        self.conditioned = conditioned
        self.model = DiT(num_attention_heads=heads, attention_head_dim=width // heads, output_dim=output_dim,
                         num_layers=depth, dropout=dropout, interleave_self_attention=interleave,
                         positional_embeddings="sinusoidal" if block_positions else None,
                         max_num_positional_embeddings=block_positions or 512, cross_attention_dim=z_dim)
        self.action_encoder = ActionEncoder(self.action_dim, width, categories)
        self.action_decoder = MLP(categories, output_dim, hidden_size, self.action_dim)
        self.state_encoder = MLP(categories, state_dim, hidden_size, width) if state_dim > 0 else None
        self.future_tokens = nn.Embedding(future_tokens, width)
        self.position_embedding = nn.Embedding(positions, width)
        nn.init.normal_(self.future_tokens.weight, std=0.02)
        nn.init.normal_(self.position_embedding.weight, std=0.02)

    def sample_time(self, n: int, device) -> Tensor:
        """Their t = (s_max - s) / s_max, s ~ Beta(alpha, beta) clamped to s_max."""
        alpha = torch.full((n,), self.beta_alpha, device=device)
        s = torch.distributions.Beta(alpha, torch.full_like(alpha, self.beta_beta), validate_args=False).sample()
        s = s.clamp(max=self.time_scale)
        return (self.time_scale - s) / self.time_scale

    def context(self, z: Tensor, z_mask: Tensor, inputs: HeadInputs) -> dict:
        dtype = self.future_tokens.weight.dtype
        ids = inputs.embodiment_id
        ids = torch.zeros(z.shape[0], dtype=torch.long, device=z.device) if ids is None or not self.conditioned \
            else ids.long()
        prefix = self.future_tokens.weight.unsqueeze(0).expand(z.shape[0], -1, -1)
        if self.state_encoder is not None:
            if inputs.state is None:
                raise KeyError("GR00T head with --policy.gr00t_use_state=true: expected 'observation.state' in the "
                               "batch, found none")
            state = self.state_encoder(inputs.state.to(dtype)[:, None], ids)
            prefix = torch.cat([state, prefix], dim=1)
        return {"z": z.to(dtype), "prefix": prefix, "ids": ids}

    def velocity(self, x_t: Tensor, t: Tensor, context: dict) -> Tensor:
        buckets = (t * TIME_BUCKETS).long()
        ids = context["ids"]
        x = self.action_encoder(x_t.to(context["z"].dtype), buckets, ids)
        x = x + self.position_embedding.weight[None, : x.shape[1]]
        out = self.model(hidden_states=torch.cat([context["prefix"], x], dim=1),
                         encoder_hidden_states=context["z"], timestep=buckets)
        return self.action_decoder(out[:, -self.chunk_size :], ids)


def authors_state_dict_map(theirs: dict[str, Tensor], categories: int = 1) -> dict[str, Tensor]:
    """Their `FlowmatchingActionHead` state dict -> this head's: the DiT, future tokens and
    position rows by name; their `nn.Linear` (out, in) weights of the action encoder
    (layer1-3), decoder and state encoder (layer1-2) as LeRobot's category-specific (C, in, out)
    weights and (C, out) biases, copied to each of `categories`. A key of theirs outside that
    map raises KeyError naming it."""
    renames = {"action_encoder.layer1": "action_encoder.W1", "action_encoder.layer2": "action_encoder.W2",
               "action_encoder.layer3": "action_encoder.W3"}
    linear = ("action_encoder.", "action_decoder.", "state_encoder.")
    ours = {}
    for key, value in theirs.items():
        if key.startswith(("model.", "future_tokens.", "position_embedding.")):
            ours[key] = value
            continue
        module, _, kind = key.rpartition(".")
        if not key.startswith(linear) or kind not in ("weight", "bias"):
            raise KeyError(f"{key!r}: not a tensor of the authors' GR00T head (expected model.*, future_tokens, "
                           f"position_embedding, or the weight/bias of {', '.join(p + '*' for p in linear)})")
        module = renames.get(module, module)
        if kind == "weight":
            ours[f"{module}.W"] = value.t().unsqueeze(0).repeat(categories, 1, 1).contiguous()
        else:
            ours[f"{module}.b"] = value.unsqueeze(0).repeat(categories, 1).contiguous()
    return ours
