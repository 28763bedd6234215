"""`LayoutTransform`: the one native <-> layout arithmetic of an embodiment, batched over any leading dims.

Built once per (embodiment, control rate): native dim i goes to layout slot `slots[i]` as
native * scale[i] + offset[i], joints then wrapped to [-pi, pi) (the per-kind rules are in `layout`);
the way back is `layout.layout_to_native`, each joint the equivalent angle nearest a reference.
The coefficients are non-persistent buffers: the transform moves with the module holding it (the
policy's `ActionLayout`) and adds nothing to a checkpoint. The mixture builder's cleaning builds
one in float64 per source.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from .embodiment import Embodiment
from .layout import LAYOUT_DIM, affine_coefficients, layout_to_native, wrap_angle


class LayoutTransform(nn.Module):
    """native (..., d) <-> layout (..., 20) of `embodiment` at `fps` (needed by delta end-effector
    dims: per-second velocities), coefficients in `dtype`."""

    def __init__(self, embodiment: Embodiment, fps: float | None = None, dtype: torch.dtype = torch.float32):
        super().__init__()
        self.name, self.action_dim = embodiment.name, embodiment.action_dim
        units = embodiment.units or (1.0,) * embodiment.action_dim
        scale, offset = affine_coefficients(embodiment.slots, embodiment.kinds, units, embodiment.gripper_range, fps)
        self.register_buffer("slots", torch.tensor(embodiment.slots), persistent=False)
        self.register_buffer("scale", scale.to(dtype), persistent=False)
        self.register_buffer("offset", offset.to(dtype), persistent=False)
        self.register_buffer("joints", torch.tensor([k == "joint" for k in embodiment.kinds]), persistent=False)

    def to_layout(self, native: Tensor) -> Tensor:
        """(..., d) native -> (..., 20) layout; the slots the embodiment does not use are 0."""
        if native.shape[-1] != self.action_dim:
            raise ValueError(f"embodiment '{self.name}': expected {self.action_dim}-dim actions, found {native.shape[-1]}")
        values = native * self.scale + self.offset
        values = torch.where(self.joints, wrap_angle(values), values)
        layout = values.new_zeros(*values.shape[:-1], LAYOUT_DIM)
        return layout.index_copy(-1, self.slots, values)

    def to_native(self, layout: Tensor, reference: Tensor | None = None) -> Tensor:
        """(..., 20) layout -> (..., d) native. Each joint is the equivalent angle nearest `reference`
        (native values broadcast to (..., d); None: 0, so [-pi, pi) radians)."""
        if reference is not None and tuple(reference.shape[-1:]) != (self.action_dim,):
            raise ValueError(f"embodiment '{self.name}': reference: expected {self.action_dim} native values per "
                             f"sample, found shape {tuple(reference.shape)}")
        return layout_to_native(layout.index_select(-1, self.slots), self.scale, self.offset, self.joints, reference)
