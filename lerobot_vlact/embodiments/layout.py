"""The paper's partially unified 20-dim action layout (appendix, 0-based here) and its dim kinds.

Slots: 0-5 left arm joints and 6-11 right arm joints of bimanual robots (absolute angles,
periodic), 12-14 single-arm delta end-effector translation, 15-17 its rotation, 18 the shared
gripper (single-arm gripper = bimanual left gripper), 19 the right gripper.

Each kind of native dim has one forward transform into the layout and an inverse:
- joint: radians = native * unit, wrapped to [-pi, pi) (no further scaling: paper "Absolute
  Joint-Angle Action Alignment"). Wrapping forgets the turn, so the inverse picks the
  equivalent angle (+ k * 2pi) nearest a reference (`nearest_equivalent`, `layout_to_native`);
- eef: per-second velocity = native * unit * fps, then divided by 0.5 (translation slots) or 1.0
  (rotation slots) (paper "Delta End-Effector Action Alignment"); `unit` converts the dataset's
  delta to metres / radians per step;
- gripper: (native - open) / (closed - open), 0 = open and 1 = closed for every robot (paper
  "Gripper Action Normalization": min-max to [0, 1]).
All three are affine (joints then wrapped), so a transform is a per-dim scale and offset; the
inverse is exact for eef and gripper dims, and for joints up to the turn the reference settles.
"""

from __future__ import annotations

import math

import torch

LAYOUT_DIM = 20
KINDS = ("joint", "eef", "gripper")
SLOT_NAMES = (
    [f"left_joint_{i}" for i in range(6)] + [f"right_joint_{i}" for i in range(6)]
    + ["eef_dx", "eef_dy", "eef_dz", "eef_droll", "eef_dpitch", "eef_dyaw", "gripper", "right_gripper"]
)
SLOT_KIND = ("joint",) * 12 + ("eef",) * 6 + ("gripper",) * 2
MAX_TRANSLATION, MAX_ROTATION = 0.5, 1.0  # m/s and rad/s: the paper's validity limits and divisors
EEF_LIMIT = {slot: MAX_TRANSLATION if slot < 15 else MAX_ROTATION for slot in range(12, 18)}


def wrap_angle(x):
    """Angles (tensor or array) to [-pi, pi): ((x + pi) mod 2pi) - pi."""
    return (x + math.pi) % (2 * math.pi) - math.pi


def nearest_equivalent(angle, reference):
    """The angle + k * 2pi (k integer) nearest `reference` (radians, broadcast): in [reference - pi,
    reference + pi); exactly halfway resolves to reference - pi."""
    return reference + wrap_angle(angle - reference)


def layout_to_native(picked: torch.Tensor, scale: torch.Tensor, offset: torch.Tensor, joints: torch.Tensor,
                     reference: torch.Tensor | None) -> torch.Tensor:
    """(..., d) layout values of an embodiment's slots -> (..., d) native: the inverse affine map, with
    each joint (`joints`, (d,) bool) turned to its equivalent nearest `reference` (native units,
    broadcast to (..., d); None: 0, i.e. [-pi, pi) radians)."""
    if reference is None:
        turned = wrap_angle(picked)
    else:
        turned = nearest_equivalent(picked, reference * scale + offset)
    return (torch.where(joints, turned, picked) - offset) / scale


def affine_coefficients(slots, kinds, units, gripper_range, fps: float | None) -> tuple[torch.Tensor, torch.Tensor]:
    """Per native dim (scale, offset) with layout = native * scale + offset (before wrapping joints)."""
    open_value, closed_value = gripper_range
    scale, offset = [], []
    for slot, kind, unit in zip(slots, kinds, units):
        if kind == "joint":
            scale.append(unit)
            offset.append(0.0)
        elif kind == "eef":
            if fps is None or fps <= 0:
                raise ValueError(f"delta end-effector slot {slot}: the dataset's fps is needed (per-second velocity), found {fps}")
            scale.append(unit * fps / EEF_LIMIT[slot])
            offset.append(0.0)
        else:
            scale.append(1.0 / (closed_value - open_value))
            offset.append(-open_value / (closed_value - open_value))
    return torch.tensor(scale, dtype=torch.float64), torch.tensor(offset, dtype=torch.float64)
