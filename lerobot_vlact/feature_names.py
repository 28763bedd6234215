"""Per-dimension names of a LeRobot dataset feature (`meta/info.json` `features[key]["names"]`)."""

from __future__ import annotations


def feature_names(spec: dict) -> list[str] | None:
    """The names of a feature's dims: its `names` list, or the lists of LeRobot's older grouped form
    ({"motors": [...]}) joined in order; None where it names none."""
    names = (spec or {}).get("names")
    if isinstance(names, dict):
        names = [name for group in names.values() for name in (group or [])]
    return [str(name) for name in names] if names else None
