"""A checkpoint's config.json as it was written (before draccus fills in today's defaults).

Restoring reads it where a field's absence means something: a recipe file naming
`pretrained_path` takes the backbone's stored `vlm_config` from it (`backbone`), and a head field
its config.json predates is set to what the checkpoint was trained with (`HeadFields.adopt_stored`).
"""

from __future__ import annotations

import json
from pathlib import Path

from .heads.registry import FIELD_GROUPS


def stored_config_json(pretrained_path, revision: str | None = None, **hub) -> dict:
    """The config.json of the checkpoint at `pretrained_path` (a folder, or a hub id downloaded
    with `hub`: token, cache_dir, ...); {} if it has none."""
    path = Path(str(pretrained_path))
    if path.is_dir():
        stored = path / "config.json"
    else:
        from huggingface_hub import hf_hub_download

        stored = Path(hf_hub_download(str(pretrained_path), "config.json", revision=revision, **hub))
    return json.loads(stored.read_text()) if stored.is_file() else {}


def adopt_stored_head_fields(config, pretrained_path, revision: str | None = None, **hub) -> None:
    """Each head field group's `adopt_stored` on the checkpoint's config.json (see `HeadFields`)."""
    stored = stored_config_json(pretrained_path, revision, **hub)
    for group in FIELD_GROUPS:
        group.adopt_stored(config, stored)
