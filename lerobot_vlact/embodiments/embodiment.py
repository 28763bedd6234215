"""An embodiment says where its native action dims sit in the 20-dim layout and what they are.

Layout (paper appendix, 0-based): 0-5 left arm joints and 6-11 right arm joints of bimanual
robots (absolute angles, periodic), 12-17 single-arm delta end-effector pose, 18 the shared
gripper (single-arm gripper = bimanual left gripper), 19 the right gripper.

Native -> layout per dim kind: "joint" is wrapped to [-pi, pi) (radians, no scaling);
"gripper" is min-max scaled from `gripper_range` to [0, 1]; "eef" is divided by its `scale`.
Layout -> native inverts this exactly (joint angles come back wrapped).
A new robot is a YAML/JSON file with the same fields as `Embodiment` (see configs/embodiments/).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import torch

LAYOUT_DIM = 20
SLOT_NAMES = (
    [f"left_joint_{i}" for i in range(6)] + [f"right_joint_{i}" for i in range(6)]
    + ["eef_dx", "eef_dy", "eef_dz", "eef_droll", "eef_dpitch", "eef_dyaw", "gripper", "right_gripper"]
)
KINDS = ("joint", "eef", "gripper")


def wrap_angle(x):
    """Angles to [-pi, pi)."""
    return torch.remainder(x + math.pi, 2 * math.pi) - math.pi


@dataclass(frozen=True)
class Embodiment:
    """name; slots[i] = layout slot of native dim i; kinds[i] in KINDS; scales[i] for eef dims."""

    name: str
    slots: tuple[int, ...]
    kinds: tuple[str, ...]
    gripper_range: tuple[float, float] = (0.0, 1.0)
    scales: tuple[float, ...] = ()
    aliases: tuple[str, ...] = field(default_factory=tuple)

    def __post_init__(self):
        where = f"embodiment '{self.name}'"
        if len(self.kinds) != len(self.slots):
            raise ValueError(f"{where}: expected one kind per slot ({len(self.slots)}), found {len(self.kinds)}")
        bad = [s for s in self.slots if not 0 <= s < LAYOUT_DIM]
        if bad:
            raise ValueError(f"{where}: slots must lie in [0, {LAYOUT_DIM}), found {bad}")
        repeated = sorted({s for s in self.slots if self.slots.count(s) > 1})
        if repeated:
            raise ValueError(f"{where}: slots overlap, {repeated} used more than once")
        unknown = sorted(set(self.kinds) - set(KINDS))
        if unknown:
            raise ValueError(f"{where}: kinds must be among {KINDS}, found {unknown}")
        if self.scales and len(self.scales) != len(self.slots):
            raise ValueError(f"{where}: expected one scale per dim ({len(self.slots)}), found {len(self.scales)}")
        low, high = self.gripper_range
        if not high > low:
            raise ValueError(f"{where}: gripper_range must be (low, high) with high > low, found {self.gripper_range}")

    @property
    def action_dim(self) -> int:
        return len(self.slots)

    def _mask(self, kind: str | None = None) -> torch.Tensor:
        mask = torch.zeros(LAYOUT_DIM, dtype=torch.bool)
        for slot, k in zip(self.slots, self.kinds):
            mask[slot] = kind is None or k == kind
        return mask

    @property
    def dim_mask(self) -> torch.Tensor:
        """(20,) True on the slots this embodiment supervises."""
        return self._mask()

    @property
    def periodic_mask(self) -> torch.Tensor:
        """(20,) True on its absolute-joint (periodic) slots."""
        return self._mask("joint")

    def _scale(self) -> torch.Tensor:
        return torch.tensor(self.scales or [1.0] * self.action_dim)

    def to_layout(self, native: torch.Tensor) -> torch.Tensor:
        """(..., action_dim) native -> (..., 20) layout; inactive slots are 0."""
        if native.shape[-1] != self.action_dim:
            raise ValueError(
                f"embodiment '{self.name}': expected {self.action_dim}-dim actions, found {native.shape[-1]}"
            )
        low, high = self.gripper_range
        native = native.to(torch.promote_types(native.dtype, torch.float32))
        values = native / self._scale().to(native.device)
        kinds = self.kinds
        columns = [
            wrap_angle(native[..., i]) if k == "joint"
            else (native[..., i] - low) / (high - low) if k == "gripper"
            else values[..., i]
            for i, k in enumerate(kinds)
        ]
        layout = native.new_zeros(*native.shape[:-1], LAYOUT_DIM)
        layout[..., list(self.slots)] = torch.stack(columns, dim=-1)
        return layout

    def from_layout(self, layout: torch.Tensor) -> torch.Tensor:
        """(..., 20) layout -> (..., action_dim) native."""
        low, high = self.gripper_range
        picked = layout[..., list(self.slots)]
        scale = self._scale().to(layout.device)
        columns = [
            wrap_angle(picked[..., i]) if k == "joint"
            else picked[..., i] * (high - low) + low if k == "gripper"
            else picked[..., i] * scale[i]
            for i, k in enumerate(self.kinds)
        ]
        return torch.stack(columns, dim=-1)

    @classmethod
    def from_file(cls, path: str | Path) -> Embodiment:
        path = Path(path)
        text = path.read_text()
        if path.suffix in (".yaml", ".yml"):
            import yaml

            data = yaml.safe_load(text)
        else:
            data = json.loads(text)
        allowed = {"name", "slots", "kinds", "gripper_range", "scales", "aliases"}
        extra = sorted(set(data) - allowed)
        if extra or "name" not in data or "slots" not in data or "kinds" not in data:
            raise ValueError(f"{path}: expected fields name, slots, kinds (+ gripper_range, scales, aliases), found {sorted(data)}")
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in data.items()})


BUILTIN = (
    # The paper's single-arm Franka: delta xyz, delta rpy, gripper (LIBERO: gripper -1 open, +1 close).
    Embodiment("franka", slots=tuple(range(12, 19)), kinds=("eef",) * 6 + ("gripper",),
               gripper_range=(-1.0, 1.0), aliases=("panda", "franka_panda")),
    # The paper's bimanual AgileX: left 6 joints, left gripper, right 6 joints, right gripper.
    Embodiment("agilex", slots=(*range(0, 6), 18, *range(6, 12), 19),
               kinds=("joint",) * 6 + ("gripper",) + ("joint",) * 6 + ("gripper",), aliases=("aloha_agilex",)),
)


def list_embodiments() -> list[str]:
    return [e.name for e in BUILTIN]


def get_embodiment(name_or_file: str) -> Embodiment:
    """A built-in embodiment by name or alias, or one defined by a YAML/JSON file."""
    for embodiment in BUILTIN:
        if name_or_file == embodiment.name or name_or_file in embodiment.aliases:
            return embodiment
    if name_or_file.endswith((".yaml", ".yml", ".json")):
        if not Path(name_or_file).is_file():
            raise FileNotFoundError(f"--policy.embodiment: embodiment file {name_or_file} does not exist")
        return Embodiment.from_file(name_or_file)
    raise ValueError(
        f"--policy.embodiment: unknown embodiment {name_or_file!r}; expected one of {list_embodiments()} "
        "or a YAML/JSON file declaring slots and kinds"
    )
