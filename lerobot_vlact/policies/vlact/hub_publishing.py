"""What a VLAct policy publishes to the Hub: LeRobot's push, of configs without local paths, and VLAct's card."""

from __future__ import annotations

from .local_paths import without_local_paths
from .model_card import vlact_model_card


class HubPublishing:
    """A `PreTrainedPolicy` mixin: `push_model_to_hub` and `generate_model_card` as VLAct publishes them."""

    def push_model_to_hub(self, cfg, *args, **kwargs):
        """LeRobot's push, with config.json, train_config.json and the card written from a copy of the
        configs whose local paths read `<local>/<name>` (see `local_paths`); the run's configs stay as they are."""
        public = without_local_paths(cfg)
        config, self.config = self.config, public.policy
        try:
            return super().push_model_to_hub(public, *args, **kwargs)
        finally:
            self.config = config

    def generate_model_card(self, dataset_repo_id, model_type, license, tags, cfg=None, dataset_meta=None):
        """VLAct's own card (backbone, heads, embodiments, slots and weights, recipe, a LoRA adapter's
        settings); see `model_card`."""
        return vlact_model_card(self.config, self.layout, cfg, dataset_repo_id, self._adapter_config())

    def _adapter_config(self):
        """PEFT's config of the active adapter once `wrap_with_peft` injected one (PEFT sets
        `peft_config` on the wrapped model), else None."""
        adapters = getattr(self, "peft_config", None) or {}
        return adapters.get("default") or next(iter(adapters.values()), None)
