"""A VLActPolicy on a random Qwen3-VL of a named size, built offline in place on a device.

Nothing is downloaded and no weights are written: only the tokenizer, processor and HF config go
to a temporary folder; the backbone is built from its config (the path a restored checkpoint takes)
directly on `device` and then initialised randomly there. Sizes: `lerobot_vlact.tools.
tiny_backbone.SIZES` ("tiny", "mid", "4b" = Qwen3-VL-4B's dimensions).
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import torch

from lerobot_vlact import VLActConfig, VLActPolicy
from lerobot_vlact.testing.tiny_backbone import make_config, make_processor, make_tokenizer


def random_policy(size: str, device: str, **fields) -> VLActPolicy:
    """`fields` are VLActConfig fields (features, heads, dtype...). The config's `pretrained_path`
    names the temporary folder (as for a restored policy; PEFT's wrap also wants one)."""
    tokenizer = make_tokenizer()
    with tempfile.TemporaryDirectory() as tmp:
        make_processor(tokenizer).save_pretrained(tmp)
        hf_config = make_config(tokenizer, size)
        hf_config.save_pretrained(tmp)
        config = VLActConfig(
            vlm_name_or_path=tmp, pretrained_path=Path(tmp), vlm_config=hf_config.to_dict(),
            vlm_image_mean=[0.5] * 3, vlm_image_std=[0.5] * 3, device="cpu" if device == "meta" else device,
            **fields,
        )
        with torch.device(device):
            policy = VLActPolicy(config)
            policy.backbone.vlm.init_weights()
    return policy
