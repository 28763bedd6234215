"""Wrap-aware loss for absolute joint angles (paper appendix "Unified Joint Space and Wrap-Aware Loss").

179 deg and -179 deg are 2 deg apart: the residual is wrapped, ((a_hat - a) + pi) mod 2pi - pi,
and blended with the raw one, blend * |wrapped| + (1 - blend) * |raw| (authors: 0.5 / 0.5),
on periodic dims only. Heads add `weight` times its masked mean to their loss.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from .base import masked_mean


@dataclass(frozen=True)
class WrapLoss:
    weight: float = 0.5
    blend: float = 0.5
    min_t: float = 0.2  # flow heads: only where the one-step clean estimate is meaningful


def wrapped_residual(prediction: Tensor, target: Tensor) -> Tensor:
    return torch.remainder(prediction - target + math.pi, 2 * math.pi) - math.pi


def wrap_term(prediction: Tensor, target: Tensor, valid: Tensor, blend: float) -> Tensor:
    """Masked mean over `valid` (already restricted to periodic dims) of the blended residual."""
    raw = (prediction - target).abs()
    return masked_mean(blend * wrapped_residual(prediction, target).abs() + (1 - blend) * raw, valid)


def split_periodic(valid: Tensor, periodic: Tensor | None) -> tuple[Tensor, Tensor | None]:
    """valid (B, T, D) -> (valid on non-periodic dims, valid on periodic dims or None)."""
    if periodic is None or not bool(periodic.any()):
        return valid, None
    periodic = periodic[:, None, :].to(valid.dtype)
    return valid * (1 - periodic), valid * periodic
