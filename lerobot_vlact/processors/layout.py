"""Layout steps: native actions <-> the 20-dim layout, with the masks the losses need.

Both training-side steps write the same complementary data for `VLActPolicy.forward`:
  vlact_embodiment_id (B,) long, vlact_dim_mask (B, 20) bool (supervised slots),
  vlact_periodic_mask (B, 20) bool (absolute-joint slots), vlact_sample_weight (B,) float;
and leave a (B, T, 20) action with zeros where nothing is supervised.
Runs before the normalizer; in layout mode the normalizer leaves actions alone (IDENTITY) and
the embodiment's own scaling applies, so absolute joints reach the loss in radians.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import torch
from lerobot.configs.types import PipelineFeatureType, PolicyFeature
from lerobot.lerobot_types import TransitionKey
from lerobot.processor import ActionProcessorStep, ProcessorStep, ProcessorStepRegistry

from lerobot_vlact.embodiments import Embodiment

EMBODIMENT_KEY = "observation.vlact_embodiment"  # per-frame id in a mixture dataset
WEIGHT_KEY = "observation.vlact_sample_weight"  # per-frame sampling/loss weight in a mixture


def embodiment_spec(embodiment: Embodiment) -> dict:
    """JSON-able fields of an embodiment: saved with the step, so a checkpoint needs no file."""
    return {k: list(v) if isinstance(v, tuple) else v for k, v in embodiment.__dict__.items()}


def _build(spec: dict) -> Embodiment:
    return Embodiment(**{k: tuple(v) if isinstance(v, list) else v for k, v in spec.items()})


def _masks(specs: list[dict], ids: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    table = [_build(spec) for spec in specs]
    dims = torch.stack([e.dim_mask for e in table]).to(ids.device)
    periodic = torch.stack([e.periodic_mask for e in table]).to(ids.device)
    return dims[ids], periodic[ids]


class _LayoutStep(ProcessorStep):
    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        return features


@dataclass
@ProcessorStepRegistry.register(name="vlact_native_to_layout_processor")
class VLActNativeToLayoutStep(_LayoutStep):
    """A native dataset of one embodiment: (B, T, d) actions -> (B, T, 20), masks from the embodiment."""

    embodiment: dict
    embodiment_id: int = 0

    def __call__(self, transition):
        embodiment = _build(self.embodiment)
        transition = transition.copy()
        observation = transition.get(TransitionKey.OBSERVATION) or {}
        batch = next((v.shape[0] for v in observation.values() if isinstance(v, torch.Tensor) and v.ndim >= 2), 1)
        action = transition.get(TransitionKey.ACTION)
        if isinstance(action, torch.Tensor):
            transition[TransitionKey.ACTION] = embodiment.to_layout(action)
            batch = action.shape[0]
        ids = torch.full((batch,), self.embodiment_id, dtype=torch.long)
        data = dict(transition.get(TransitionKey.COMPLEMENTARY_DATA) or {})
        data.update(
            vlact_embodiment_id=ids,
            vlact_dim_mask=embodiment.dim_mask.expand(batch, -1).clone(),
            vlact_periodic_mask=embodiment.periodic_mask.expand(batch, -1).clone(),
            vlact_sample_weight=torch.ones(batch),
        )
        transition[TransitionKey.COMPLEMENTARY_DATA] = data
        return transition

    def get_config(self) -> dict[str, Any]:
        return {"embodiment": self.embodiment, "embodiment_id": self.embodiment_id}


@dataclass
@ProcessorStepRegistry.register(name="vlact_mixture_processor")
class VLActMixtureStep(_LayoutStep):
    """A mixture built by `vlact-build-mixture`: actions are already in the layout, NaN where a
    slot or a cleaned step is not supervised; per-frame embodiment ids and weights ride in
    observation keys, which this step consumes (so the normalizer never sees them)."""

    embodiments: list[dict] = field(default_factory=list)

    def __call__(self, transition):
        transition = transition.copy()
        observation = dict(transition.get(TransitionKey.OBSERVATION) or {})
        for key in (EMBODIMENT_KEY, WEIGHT_KEY):
            if key not in observation:
                raise KeyError(f"'{key}': expected in a VLAct mixture batch, found keys {sorted(observation)}")
        ids = observation.pop(EMBODIMENT_KEY).reshape(-1).long()
        weights = observation.pop(WEIGHT_KEY).reshape(-1).float()
        if ids.numel() and (ids.min() < 0 or ids.max() >= len(self.embodiments)):
            names = [e["name"] for e in self.embodiments]
            raise ValueError(f"'{EMBODIMENT_KEY}': ids must index {names}, found {ids.unique().tolist()}")
        dims, periodic = _masks(self.embodiments, ids)
        data = dict(transition.get(TransitionKey.COMPLEMENTARY_DATA) or {})
        action = transition.get(TransitionKey.ACTION)
        if isinstance(action, torch.Tensor):
            finite = torch.isfinite(action)
            data["vlact_step_mask"] = finite
            transition[TransitionKey.ACTION] = torch.where(finite, action, torch.zeros_like(action))
        data.update(vlact_embodiment_id=ids, vlact_dim_mask=dims, vlact_periodic_mask=periodic,
                    vlact_sample_weight=weights)
        transition[TransitionKey.OBSERVATION] = observation
        transition[TransitionKey.COMPLEMENTARY_DATA] = data
        return transition

    def get_config(self) -> dict[str, Any]:
        return {"embodiments": list(self.embodiments)}


@dataclass
@ProcessorStepRegistry.register(name="vlact_layout_to_native_processor")
class VLActLayoutToNativeStep(ActionProcessorStep):
    """Inference: (B, 20) or (B, T, 20) predictions -> the embodiment's native actions."""

    embodiment: dict

    def action(self, action):
        return _build(self.embodiment).from_layout(action)

    def get_config(self) -> dict[str, Any]:
        return {"embodiment": self.embodiment}

    def transform_features(
        self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]
    ) -> dict[PipelineFeatureType, dict[str, PolicyFeature]]:
        return features
