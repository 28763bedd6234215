"""One caption sample -> the record shape {"images": [...], "turns": [(role, text), ...]}, and its pixels.

Accepted sources (`--policy.caption_data`; indexed by `sources.py`):
- LLaVA-style conversation JSON (a list) or JSONL (one object per line): {"image": "rel/path.jpg"
  or [paths] (optional: text-only samples have none), "conversations": [{"from": "human"|"user",
  "value": "<image>\\n..."}, {"from": "gpt"|"assistant", "value": "..."}, ...]}; image paths are
  relative to `caption_image_root` (default: the file's folder). LLaVA-ReCap-CC3M, ShareGPT4V,
  RefCOCO-style box QA, point QA and spatial QA come this way.
- Hugging Face `datasets`: a folder written by `save_to_disk`, or a parquet file / folder of
  parquet files; with a "conversations" column (as above) or a text column ("caption" or "text",
  answered to `caption_prompt`), and optionally an "image" column (`datasets.Image`: bytes and/or
  path; a path string; or a list of them).

Start-up reads only an index (byte offsets of the JSON samples, parquet footers, the memory-mapped
Arrow table); nothing of a sample is read, and no image is opened, before the sample is drawn.
Bad samples are errors, never skipped: a sample that is not valid JSON, has no assistant turn,
whose image is missing or not a readable image, or is longer than `caption_max_length` raises
when it is drawn, naming the file and the sample index. A file that is not valid JSON as a
whole (the .json list) or not a known format raises at start-up, naming the file.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import numpy as np
import torch
from PIL import Image

USER_ROLES = {"human", "user"}
ASSISTANT_ROLES = {"gpt", "assistant"}
TEXT_COLUMNS = ("caption", "text")


def turns_of(conversations: Any, where: str) -> list[tuple[str, str]]:
    """LLaVA turns -> [(user|assistant, text)], with at least one non-empty assistant turn."""
    if not isinstance(conversations, list) or not conversations:
        raise ValueError(f"{where}: expected a non-empty 'conversations' list, found {conversations!r:.80}")
    turns = []
    for turn in conversations:
        if not isinstance(turn, dict):
            raise ValueError(f"{where}: expected each turn to be an object with 'from' and 'value', found {turn!r:.80}")
        role = str(turn.get("from", turn.get("role", ""))).lower()
        if role not in USER_ROLES | ASSISTANT_ROLES:
            raise ValueError(f"{where}: expected turns from human/gpt (or user/assistant), found role {role!r}")
        turns.append(("assistant" if role in ASSISTANT_ROLES else "user", str(turn.get("value", turn.get("content", "")))))
    if not any(role == "assistant" and text.strip() for role, text in turns):
        raise ValueError(f"{where}: expected at least one non-empty assistant turn to supervise, found none")
    return turns


def image_list(value: Any) -> list:
    if value is None:
        return []
    return list(value) if isinstance(value, (list, tuple)) else [value]


def llava_record(row: Any, where: str, image_root: Path) -> dict:
    """A LLaVA row (parsed JSON) -> record; image paths joined to `image_root`, not opened."""
    if not isinstance(row, dict):
        raise ValueError(f"{where}: expected a JSON object with 'conversations', found {type(row).__name__}")
    images = [image_root / p for p in image_list(row.get("image", row.get("images")))]
    return {"images": images, "turns": turns_of(row.get("conversations"), where)}


def table_record(row: dict, where: str, text_column: str | None, prompt: str) -> dict:
    """A `datasets`/parquet row -> record; the image cells are kept as stored (bytes/path), not decoded."""
    if text_column is None:
        turns = turns_of(row["conversations"], where)
    else:
        turns = turns_of([{"from": "human", "value": prompt}, {"from": "gpt", "value": row[text_column]}], where)
    return {"images": image_list(row.get("image")), "turns": turns}


def load_image(value: Any, size: tuple[int, int], where: str) -> torch.Tensor:
    """A path, PIL image or {"bytes"|"path"} cell -> (3, H, W) float in [0, 1] at `size` (H, W)."""
    if isinstance(value, dict):
        name = value.get("path") or "embedded image bytes"
        value = io.BytesIO(value["bytes"]) if value.get("bytes") else value.get("path")
    else:
        name = str(value)
    if value is None:
        raise ValueError(f"{where}: expected an image (bytes or path), found an empty image cell")
    if isinstance(value, (str, Path)) and not Path(value).is_file():
        raise FileNotFoundError(f"{where}: image {value} does not exist")
    try:
        image = value if isinstance(value, Image.Image) else Image.open(value)
        image = image.convert("RGB").resize((size[1], size[0]), Image.BILINEAR)
    except (OSError, Image.DecompressionBombError, SyntaxError) as error:  # UnidentifiedImageError is an OSError
        raise ValueError(f"{where}: image {name} is not a readable image ({error})") from None
    # channels first while still uint8, scaled by numpy: a permuted float view makes every later
    # copy slow, and torch's thread pool is slow for these small tensors on a busy CPU
    channels_first = np.ascontiguousarray(np.asarray(image).transpose(2, 0, 1))
    return torch.from_numpy(np.divide(channels_first, np.float32(255.0), dtype=np.float32))
