"""`VLActPolicy`: cameras + prompt -> Qwen3-VL once -> z -> action head -> loss or action chunk."""

from __future__ import annotations

import builtins
from collections import deque
from pathlib import Path
from typing import TypeVar

import torch
from lerobot.configs.policies import PreTrainedConfig
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.constants import ACTION
from lerobot.utils.device_utils import resolve_safetensors_device
from safetensors.torch import load_model
from torch import Tensor

from lerobot_vlact.processors.prompt import PROMPT_KEY

from .backbone import QwenVLBackbone
from .configuration_vlact import VLActConfig
from .heads import ActionHead, OFTHead

T = TypeVar("T", bound="VLActPolicy")


class VLActPolicy(PreTrainedPolicy):
    config_class = VLActConfig
    name = "vlact"

    def __init__(self, config: VLActConfig, dataset_stats=None, dataset_meta=None, **kwargs):
        super().__init__(config)
        config.validate_features()
        config.fill_embodiment(dataset_meta)
        self.backbone = QwenVLBackbone(config)
        self.head: ActionHead = OFTHead(
            input_dim=self.backbone.hidden_size,
            hidden_dim=config.oft_hidden_dim,
            num_blocks=config.oft_num_blocks,
            chunk_size=config.chunk_size,
            action_dim=config.action_dim,
        )
        self.reset()

    # ---- loading -------------------------------------------------------------------------
    @classmethod
    def from_pretrained(cls: builtins.type[T], pretrained_name_or_path: str | Path, *, config=None, **kwargs) -> T:
        """Marks the config as restored, so the backbone is built from the stored HF config."""
        if config is None:
            hub_keys = ("force_download", "proxies", "token", "cache_dir", "local_files_only", "revision")
            hub_kwargs = {k: kwargs[k] for k in hub_keys if k in kwargs}
            config = PreTrainedConfig.from_pretrained(pretrained_name_or_path, **hub_kwargs)
        if config.pretrained_path is None:
            config.pretrained_path = Path(pretrained_name_or_path)
        return super().from_pretrained(pretrained_name_or_path, config=config, **kwargs)

    @classmethod
    def _load_as_safetensor(cls, model: T, model_file: str, map_location: str, strict: bool) -> T:
        """Every checkpoint tensor must fill a parameter and vice versa (no silent partial load)."""
        missing, unexpected = load_model(
            model, model_file, strict=False, device=resolve_safetensors_device(map_location)
        )
        # Tied weights (Qwen3-VL ties embeddings and lm_head) are saved once: loading one fills both.
        state = model.state_dict()
        loaded = {state[k].data_ptr() for k in state.keys() - set(missing)}
        missing = sorted(k for k in missing if state[k].data_ptr() not in loaded)
        unexpected = sorted(unexpected)
        if missing or unexpected:
            raise RuntimeError(
                f"{model_file}: checkpoint does not match the policy; "
                f"missing {len(missing)} keys {missing[:10]}, unexpected {len(unexpected)} keys {unexpected[:10]}"
            )
        return model

    # ---- training ------------------------------------------------------------------------
    def get_optim_params(self) -> list[torch.nn.Parameter]:
        return [p for p in self.parameters() if p.requires_grad]

    def reset(self) -> None:
        self._action_queue: deque[Tensor] = deque(maxlen=self.config.n_action_steps)

    def _encode(self, batch: dict) -> tuple[Tensor, Tensor]:
        """The single backbone pass of a batch: z (B, L, D) and its mask (B, L)."""
        if PROMPT_KEY not in batch:
            raise KeyError(f"'{PROMPT_KEY}': expected from VLAct's preprocessor, found keys {sorted(batch)}")
        images = [batch[key] for key in self.config.camera_keys]
        return self.backbone(images, list(batch[PROMPT_KEY]), self.head.n_queries)

    def forward(self, batch: dict) -> tuple[Tensor, dict]:
        actions = batch[ACTION]
        expected = (self.config.chunk_size, self.config.action_dim)
        if actions.ndim != 3 or tuple(actions.shape[1:]) != expected:
            raise ValueError(f"'{ACTION}': expected (B, {expected[0]}, {expected[1]}), found {tuple(actions.shape)}")
        valid = torch.ones_like(actions, dtype=torch.bool)
        if f"{ACTION}_is_pad" in batch:
            valid = valid & ~batch[f"{ACTION}_is_pad"].unsqueeze(-1)
        z, z_mask = self._encode(batch)
        loss = self.head.loss(z, z_mask, actions.float(), valid)
        return loss, {"loss_oft": loss.item()}

    # ---- inference -----------------------------------------------------------------------
    def _autocast(self, device: torch.device):
        dtype = getattr(torch, self.config.dtype)
        return torch.autocast(device_type=device.type, dtype=dtype, enabled=dtype != torch.float32)

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict, **kwargs) -> Tensor:
        """(B, chunk_size, action_dim) normalised actions; one backbone pass."""
        device = batch[self.config.camera_keys[0]].device
        with self._autocast(device):
            z, z_mask = self._encode(batch)
            return self.head.sample(z, z_mask).float()

    @torch.no_grad()
    def select_action(self, batch: dict, **kwargs) -> Tensor:
        """One action (B, action_dim); a new chunk is predicted when the queue is empty."""
        if not self._action_queue:
            chunk = self.predict_action_chunk(batch)[:, : self.config.n_action_steps]
            self._action_queue.extend(chunk.transpose(0, 1))
        return self._action_queue.popleft()
