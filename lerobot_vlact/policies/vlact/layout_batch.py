"""The 20-dim layout on the policy side: targets and masks in, native actions out.

Done in the policy, from its current config, rather than in processor steps: LeRobot reuses a
checkpoint's saved pipelines when fine-tuning (`--policy.path`), and the pre-training mixture's
data path differs from a fine-tuning robot's. Processors only normalise (IDENTITY for actions in
layout mode, so absolute joints stay in radians).

Two sources of layout targets:
- a mixture dataset (`vlact-build-mixture`): actions are already 20-dim, NaN where a slot or a
  cleaned step is unsupervised; `observation.vlact_embodiment` indexes `mixture_embodiments`,
  `observation.vlact_sample_weight` carries the mixture weight;
- a native dataset with `action_layout`: the embodiment maps its actions into the layout.
"""

from __future__ import annotations

import torch
from torch import Tensor

from lerobot_vlact.embodiments import Embodiment, get_embodiment

EMBODIMENT_KEY = "observation.vlact_embodiment"
WEIGHT_KEY = "observation.vlact_sample_weight"


def embodiment_spec(embodiment: Embodiment) -> dict:
    """JSON-able fields of an embodiment (stored in configs and mixture metadata)."""
    return {k: list(v) if isinstance(v, tuple) else v for k, v in embodiment.__dict__.items()}


def from_spec(spec: dict) -> Embodiment:
    return Embodiment(**{k: tuple(v) if isinstance(v, list) else v for k, v in spec.items()})


def embodiment_table(config) -> list[Embodiment]:
    """Index -> embodiment: the mixture's table, else the one fine-tuning embodiment."""
    if config.mixture_embodiments:
        return [from_spec(spec) for spec in config.mixture_embodiments]
    return [get_embodiment(config.embodiment)]


def acting_embodiment(config) -> tuple[int, Embodiment] | None:
    """The embodiment whose native actions the policy emits (None: emit the 20 layout slots)."""
    table = embodiment_table(config) if (config.mixture_embodiments or config.action_layout) else []
    native_dim = config.output_features["action"].shape[0]
    for index, embodiment in enumerate(table):
        names = (embodiment.name, *embodiment.aliases)
        if (config.embodiment in names or len(table) == 1) and embodiment.action_dim == native_dim:
            return index, embodiment
    return None


def layout_batch(config, batch: dict) -> dict:
    """Adds the layout action (B, T, 20) and vlact_* masks, ids and weights to a training batch."""
    table = embodiment_table(config)
    actions = batch["action"]
    batch = dict(batch)
    if config.mixture_embodiments:
        for key in (EMBODIMENT_KEY, WEIGHT_KEY):
            if key not in batch:
                raise KeyError(f"'{key}': expected in a VLAct mixture batch, found keys {sorted(batch)}")
        ids = batch[EMBODIMENT_KEY].reshape(-1).long()
        if ids.numel() and (ids.min() < 0 or ids.max() >= len(table)):
            raise ValueError(f"'{EMBODIMENT_KEY}': ids must index {[e.name for e in table]}, found {ids.unique().tolist()}")
        batch["vlact_sample_weight"] = batch[WEIGHT_KEY].reshape(-1).float()
        finite = torch.isfinite(actions)
        batch["vlact_step_mask"] = finite
        batch["action"] = torch.where(finite, actions, torch.zeros_like(actions))
    else:
        index, embodiment = 0, table[0]
        batch["action"] = embodiment.to_layout(actions)
        ids = torch.full((actions.shape[0],), index, dtype=torch.long, device=actions.device)
    batch["vlact_embodiment_id"] = ids
    batch["vlact_dim_mask"] = torch.stack([e.dim_mask for e in table]).to(actions.device)[ids]
    batch["vlact_periodic_mask"] = torch.stack([e.periodic_mask for e in table]).to(actions.device)[ids]
    return batch


def native_actions(config, layout: Tensor) -> Tensor:
    """(B, T, 20) predictions -> (B, T, native dims) of the acting embodiment (or unchanged)."""
    acting = acting_embodiment(config)
    return layout if acting is None else acting[1].from_layout(layout)
