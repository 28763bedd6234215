"""An embodiment says where its native action dims sit in the 20-dim layout and what they mean.

`slots[i]` is the layout slot of native dim i and `kinds[i]` its kind, which must be the slot's
kind (see `layout`). `units[i]` converts native dim i to physical units: radians for joints,
metres or radians per step for delta end-effector dims (default 1: already physical). Grippers
map `gripper_range = (open, closed)` native values to 0 and 1. The arithmetic between native
actions and the layout is `transform.LayoutTransform`'s. A new robot is a YAML/JSON file with these
fields (see configs/embodiments/ and docs/layout.md).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import torch

from .layout import KINDS, LAYOUT_DIM, SLOT_KIND

FIELDS = ("name", "slots", "kinds", "gripper_range", "units", "aliases")


@dataclass(frozen=True)
class Embodiment:
    name: str
    slots: tuple[int, ...]
    kinds: tuple[str, ...]
    gripper_range: tuple[float, float] = (0.0, 1.0)
    units: tuple[float, ...] = ()
    aliases: tuple[str, ...] = field(default_factory=tuple)

    def __post_init__(self):
        where = f"embodiment '{self.name}'"
        if not isinstance(self.name, str) or not self.name.strip():
            raise ValueError(f"embodiment: expected a non-empty 'name', found {self.name!r}")
        if len(self.kinds) != len(self.slots):
            raise ValueError(f"{where}: expected one kind per slot ({len(self.slots)}), found {len(self.kinds)}")
        bad = [s for s in self.slots if not isinstance(s, int) or not 0 <= s < LAYOUT_DIM]
        if bad:
            raise ValueError(f"{where}: slots must be integers in [0, {LAYOUT_DIM}), found {bad}")
        repeated = sorted({s for s in self.slots if self.slots.count(s) > 1})
        if repeated:
            raise ValueError(f"{where}: slots overlap, {repeated} used more than once")
        unknown = sorted(set(self.kinds) - set(KINDS))
        if unknown:
            raise ValueError(f"{where}: kinds must be among {KINDS}, found {unknown}")
        wrong = [f"slot {s} is a {SLOT_KIND[s]} slot, found kind '{k}'" for s, k in zip(self.slots, self.kinds)
                 if SLOT_KIND[s] != k]
        if wrong:
            raise ValueError(f"{where}: " + "; ".join(wrong) + " (slots 0-11 joint, 12-17 eef, 18-19 gripper)")
        if self.units and len(self.units) != len(self.slots):
            raise ValueError(f"{where}: units: expected one per native dim ({len(self.slots)}), found {len(self.units)}")
        if any(not math.isfinite(u) or u == 0 for u in self.units):
            raise ValueError(f"{where}: units: expected finite non-zero numbers, found {list(self.units)}")
        if len(self.gripper_range) != 2:
            raise ValueError(f"{where}: gripper_range: expected (open, closed), found {list(self.gripper_range)}")
        open_value, closed_value = self.gripper_range
        if not (math.isfinite(open_value) and math.isfinite(closed_value)) or open_value == closed_value:
            raise ValueError(
                f"{where}: gripper_range: expected two different finite values (open, closed), "
                f"found {list(self.gripper_range)}"
            )

    # ---- what it supervises ------------------------------------------------------------------
    @property
    def action_dim(self) -> int:
        return len(self.slots)

    @property
    def names(self) -> tuple[str, ...]:
        return (self.name, *self.aliases)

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

    # ---- (de)serialisation -------------------------------------------------------------------
    def spec(self) -> dict:
        """JSON-able fields (stored in policy configs and mixture metadata)."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()}

    @classmethod
    def from_spec(cls, data: dict, where: str) -> Embodiment:
        """An embodiment from a dict (a file's content, a mixture entry); errors name `where`."""
        if not isinstance(data, dict):
            raise ValueError(f"{where}: expected a mapping with fields {list(FIELDS)}, found {type(data).__name__}")
        extra = sorted(set(data) - set(FIELDS))
        missing = [k for k in ("name", "slots", "kinds") if k not in data]
        if extra or missing:
            raise ValueError(f"{where}: expected fields name, slots, kinds (+ gripper_range, units, aliases); "
                             f"missing {missing}, unknown {extra}")
        values = {k: tuple(v) if isinstance(v, list) else v for k, v in data.items()}
        try:
            return cls(**values)
        except (TypeError, ValueError) as error:
            raise ValueError(f"{where}: {error}") from None

    def with_overrides(self, where: str, **overrides) -> Embodiment:
        """A copy with some fields replaced (a mixture source's own units or gripper range)."""
        return type(self).from_spec({**self.spec(), **{k: v for k, v in overrides.items() if v is not None}}, where)
