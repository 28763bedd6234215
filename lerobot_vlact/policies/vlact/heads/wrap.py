"""Wrap-aware loss for absolute joint angles (paper appendix "Unified Joint Space and Wrap-Aware Loss").

Paper: L_total = L_action + L_wrap with L_wrap = |((a_hat - a) + pi) mod 2pi - pi| on absolute
joint dims only: 179 deg and -179 deg are 2 deg apart. The authors' released code blends it with
the raw residual, blend * |wrapped| + (1 - blend) * |raw|; on OFT the blend replaces the L1 of
the joint elements, the flow heads add 0.5 x the blended term (`--policy.wrap_form`). `WrapLoss`
carries the numbers: form "added", weight 1, blend 1 is the paper's equation. The term is reduced
like the head's own loss (`ActionTargets.reduce`, see docs/claims.md).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from torch import Tensor

from lerobot_vlact.embodiments import wrap_angle


@dataclass(frozen=True)
class WrapLoss:
    weight: float = 0.5
    blend: float = 0.5
    min_t: float = 0.2  # flow heads: only where the one-step clean estimate is meaningful
    replaces_oft_l1: bool = True  # wrap_form "authors"; False: every head adds the term ("added")


def wrap_loss_from(config) -> WrapLoss | None:
    """The wrap-aware term a head adds, from the policy's shared `wrap_*` fields (None: off)."""
    if not config.wrap_loss:
        return None
    return WrapLoss(config.setting("wrap_loss_weight"), config.setting("wrap_blend"), config.wrap_min_t,
                    config.setting("wrap_form") == "authors")


def blended_error(wrap: WrapLoss, prediction: Tensor, target: Tensor) -> Tensor:
    """Element-wise blend * |wrapped residual| + (1 - blend) * |raw residual|."""
    raw = (prediction - target).abs()
    return wrap.blend * wrap_angle(prediction - target).abs() + (1 - wrap.blend) * raw


def wrap_term(wrap: WrapLoss, prediction: Tensor, target: Tensor, on_joints: Tensor,
              reduce: Callable[[Tensor, Tensor], Tensor]) -> Tensor:
    """(N,) weight * `reduce` (the head's reduction) of the blended residual over `on_joints`
    (valid periodic elements)."""
    return wrap.weight * reduce(blended_error(wrap, prediction, target), on_joints)
