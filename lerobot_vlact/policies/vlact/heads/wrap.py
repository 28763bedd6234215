"""Wrap-aware loss for absolute joint angles (paper appendix "Unified Joint Space and Wrap-Aware Loss").

Paper: L_total = L_action + L_wrap with L_wrap = |((a_hat - a) + pi) mod 2pi - pi| on absolute
joint dims only: 179 deg and -179 deg are 2 deg apart. The authors' released code blends it with
the raw residual, blend * |wrapped| + (1 - blend) * |raw|, and weighs it 0.5; `WrapLoss` carries
both numbers (weight=1, blend=1 is the paper's equation). Each sample's term is the mean over
its own supervised joint elements, added to its base loss (see docs/claims.md).
"""

from __future__ import annotations

from dataclasses import dataclass

from torch import Tensor

from lerobot_vlact.embodiments import wrap_angle

from .base import per_sample_mean


@dataclass(frozen=True)
class WrapLoss:
    weight: float = 0.5
    blend: float = 0.5
    min_t: float = 0.2  # flow heads: only where the one-step clean estimate is meaningful


def wrap_loss_from(config) -> WrapLoss | None:
    """The wrap-aware term a head adds, from the policy's shared `wrap_*` fields (None: off)."""
    return WrapLoss(config.wrap_loss_weight, config.wrap_blend, config.wrap_min_t) if config.wrap_loss else None


def wrap_term(wrap: WrapLoss, prediction: Tensor, target: Tensor, on_joints: Tensor) -> Tensor:
    """(N,) weight * per-sample mean over `on_joints` (valid periodic elements) of the blended residual."""
    raw = (prediction - target).abs()
    blended = wrap.blend * wrap_angle(prediction - target).abs() + (1 - wrap.blend) * raw
    return wrap.weight * per_sample_mean(blended, on_joints)
