"""The head contract's registry entry: `HeadSpec`, and `HeadFields`, the base of a head's config fields.

A head is one file: its `ActionHead` subclass, its field group (a dataclass deriving from
`HeadFields`, whose fields become `--policy.<field>` flags of `VLActConfig`) and a builder. The
registry (`registry.py`) holds one `HeadSpec` per head; a third-party head registers its spec
under the entry-point group `lerobot_vlact.heads` (see docs/design.md, "Head contract").
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, is_dataclass

from .base import ActionHead


class HeadFields:
    """Base of a head's config field group. Subclasses are dataclasses; `VLActConfig` derives
    from every registered group, so their fields are the policy's own (flags, config.json)."""

    def check(self) -> None:
        """Raise ValueError naming the `--policy.<field>` that is out of range (called by the
        config's `__post_init__` as `Group.check(config)`, so only a group's own fields are read)."""

    def adopt_stored(self, stored: dict) -> None:
        """Restoring a checkpoint (called as `Group.adopt_stored(config, stored)`, `stored` its
        config.json as written): set a field left unset for this run to what the checkpoint was
        trained with, where its config.json predates the field and the field's default would
        build another architecture."""


# build(config, z_dim, state_dim, num_embodiments): the backbone width, the proprioceptive state
# width (0 without state) and the size of the embodiment table.
HeadBuilder = Callable[..., ActionHead]


@dataclass(frozen=True)
class HeadSpec:
    """One head: its `--policy.heads` name, its class (which declares `is_flow`, `compile_targets`
    and query ownership), its builder and the config field groups it reads (shared groups, such
    as the flow heads' `FlowFields`, may be named by several heads)."""

    name: str
    head_class: type[ActionHead]
    build: HeadBuilder
    fields: tuple[type[HeadFields], ...] = ()

    def __post_init__(self):
        if not self.name.isidentifier():
            raise ValueError(f"head name: expected a Python identifier (used in loss_<name> and "
                             f"heads.<name>.*), found {self.name!r}")
        if not (isinstance(self.head_class, type) and issubclass(self.head_class, ActionHead)):
            raise TypeError(f"head {self.name!r}: expected head_class to subclass ActionHead, found {self.head_class!r}")
        for group in self.fields:
            if not (is_dataclass(group) and issubclass(group, HeadFields)):
                raise TypeError(f"head {self.name!r}: expected each field group to be a dataclass "
                                f"deriving from HeadFields, found {group!r}")

    @property
    def is_flow(self) -> bool:
        return self.head_class.is_flow
