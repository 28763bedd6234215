"""The head registry: the single list of head names. A new head is one file plus one entry here
(built in) or one entry point (a third-party head: group `lerobot_vlact.heads`, the object a
`HeadSpec`); see docs/design.md, "Head contract".

Entry points are read once, when this module is first imported (before `VLActConfig` is
assembled from every head's field group), so a plugin head's fields are `--policy.*` flags too.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Mapping
from importlib.metadata import entry_points

from .fast import FASTFields, FASTHead, build_fast
from .flow import FlowFields
from .gr00t import GR00TFields, GR00THead, build_gr00t
from .oft import OFTFields, OFTHead, build_oft
from .pi import PIFields, PIHead, build_pi
from .spec import HeadFields, HeadSpec

ENTRY_POINT_GROUP = "lerobot_vlact.heads"
BUILT_IN = (
    HeadSpec("oft", OFTHead, build_oft, (OFTFields,)),
    HeadSpec("pi", PIHead, build_pi, (PIFields, FlowFields)),
    HeadSpec("gr00t", GR00THead, build_gr00t, (GR00TFields, FlowFields)),
    HeadSpec("fast", FASTHead, build_fast, (FASTFields,)),
)


def _plugin_specs() -> list[HeadSpec]:
    """The `HeadSpec` of every installed `lerobot_vlact.heads` entry point, by entry-point name."""
    specs = []
    for point in sorted(entry_points(group=ENTRY_POINT_GROUP), key=lambda p: p.name):
        where = f"entry point {point.name!r} = {point.value!r} of group {ENTRY_POINT_GROUP!r}"
        try:
            spec = point.load()
        except Exception as error:
            raise ImportError(f"{where}: cannot load it ({type(error).__name__}: {error})") from error
        if not isinstance(spec, HeadSpec):
            raise TypeError(f"{where}: expected a HeadSpec, found {type(spec).__name__}")
        if spec.name != point.name:
            raise ValueError(f"{where}: expected the spec's name to be the entry point's, found {spec.name!r}")
        specs.append(spec)
    return specs


def _collect(specs: list[HeadSpec]) -> dict[str, HeadSpec]:
    heads: dict[str, HeadSpec] = {}
    for spec in specs:
        if spec.name in heads:
            raise ValueError(f"head {spec.name!r}: registered twice ({heads[spec.name].head_class.__module__} "
                             f"and {spec.head_class.__module__})")
        heads[spec.name] = spec
    return heads


HEADS: dict[str, HeadSpec] = _collect([*BUILT_IN, *_plugin_specs()])
HEAD_NAMES = tuple(HEADS)
FLOW_HEADS = tuple(name for name, spec in HEADS.items() if spec.is_flow)  # real-time chunking applies
# The heads that predict continuous actions (all but FAST's tokens): the paper's pre-training set.
CONTINUOUS_HEADS = tuple(name for name, spec in HEADS.items() if not spec.head_class.emits_tokens)
# Every head's config field groups, each once, in registry order: VLActConfig derives from them.
FIELD_GROUPS: tuple[type[HeadFields], ...] = tuple(dict.fromkeys(g for spec in HEADS.values() for g in spec.fields))


def check_field_names(heads: Mapping[str, HeadSpec], taken: Iterable[str]) -> None:
    """Each head field is declared by one field group and is none of the policy's other fields
    (`taken`), which would silently take its place in `VLActConfig`."""
    taken, owners = set(taken), {}
    for spec in heads.values():
        for group in spec.fields:
            for name in (f.name for f in dataclasses.fields(group)):
                if name in taken:
                    raise TypeError(f"head {spec.name!r}: field {name!r} of {group.__name__} is already a field of "
                                    "VLActConfig; expected a new name (prefix it with the head's name)")
                if owners.setdefault(name, group) is not group:
                    raise TypeError(f"head {spec.name!r}: field {name!r} of {group.__name__} is already declared by "
                                    f"{owners[name].__name__}; expected one group per field")
