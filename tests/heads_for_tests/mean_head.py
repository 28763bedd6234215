"""A test-only action head: a linear map from the masked mean of z to the chunk.

It reaches VLAct only through the head contract: its `HeadSpec` is registered under the
`lerobot_vlact.heads` entry-point group by tests/test_head_contract.py (a `.dist-info` folder on
PYTHONPATH); no file of the package names it. Its one config field is `--policy.mean_scale`.
"""

from __future__ import annotations

from dataclasses import dataclass

from torch import Tensor, nn

from lerobot_vlact.policies.vlact.heads import ActionHead, HeadFields, HeadInputs, HeadSpec
from lerobot_vlact.policies.vlact.heads.base import per_sample_mean


@dataclass
class MeanHeadFields(HeadFields):
    """mean_scale: factor on the predicted chunk (> 0)."""

    mean_scale: float = 1.0

    def check(self) -> None:
        if self.mean_scale <= 0:
            raise ValueError(f"--policy.mean_scale: expected > 0, found {self.mean_scale}")


class MeanHead(ActionHead):
    """(B, L, D) z -> masked mean over L -> Linear -> (B, chunk_size, action_dim) * scale."""

    def __init__(self, z_dim: int, chunk_size: int, action_dim: int, scale: float):
        super().__init__()
        self.chunk_size, self.action_dim, self.scale = chunk_size, action_dim, scale
        self.linear = nn.Linear(z_dim, chunk_size * action_dim)

    def forward(self, z: Tensor, z_mask: Tensor) -> Tensor:
        mask = z_mask[..., None].float()
        mean = (z.float() * mask).sum(1) / mask.sum(1).clamp_min(1.0)
        return self.scale * self.linear(mean).view(-1, self.chunk_size, self.action_dim)

    def loss(self, z: Tensor, z_mask: Tensor, targets, inputs: HeadInputs) -> Tensor:
        return per_sample_mean((self(z, z_mask) - targets.actions).abs(), targets.valid)

    def sample(self, z: Tensor, z_mask: Tensor, inputs: HeadInputs, noise: Tensor | None = None) -> Tensor:
        return self(z, z_mask)


def build(config, z_dim: int, state_dim: int, num_embodiments: int) -> MeanHead:
    return MeanHead(z_dim, config.chunk_size, config.action_dim, config.mean_scale)


SPEC = HeadSpec("mean", MeanHead, build, (MeanHeadFields,))
