"""What a Hub push uploads carries no path of the machine that trained it.

LeRobot's push writes the policy's config.json, the run's train_config.json and the model card
from the live configs, so a dataset root, an output folder, a caption file or a local backbone
folder would be uploaded as this machine's paths. `without_local_paths` gives a copy of a config
in which each of them reads `<local>/<its last part>`; the run's own config is left as it is.
"""

from __future__ import annotations

import copy
import dataclasses
from pathlib import Path

LOCAL = "<local>"


def is_local_path(value: str | Path) -> bool:
    """A value that names something on this machine: absolute, relative to `.`/`..`/`~`, or existing here."""
    text = str(value)
    if not text or text.startswith(LOCAL):
        return False
    return Path(text).is_absolute() or text.startswith(("./", "../", "~")) or Path(text).exists()


def public_name(value: str | Path) -> str:
    return f"{LOCAL}/{Path(str(value)).expanduser().name}"


def _hide(value):
    if isinstance(value, (str, Path)) and is_local_path(value):
        return public_name(value)
    if isinstance(value, (list, tuple)):
        return type(value)(_hide(v) for v in value)
    if isinstance(value, dict):  # values only: keys name features, robots and settings
        return {key: _hide(v) for key, v in value.items()}
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        for field in dataclasses.fields(value):
            object.__setattr__(value, field.name, _hide(getattr(value, field.name)))
    return value


def without_local_paths(config):
    """A deep copy of a (nested) dataclass config whose local path values (in its fields, lists and
    dicts, e.g. a backbone config's `_name_or_path`) read `<local>/<name>`."""
    return _hide(copy.deepcopy(config))

