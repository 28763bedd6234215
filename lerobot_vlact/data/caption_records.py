"""Reading caption / VLM data into one record shape: {"images": [...], "turns": [(role, text), ...]}.

Accepted sources (`--policy.caption_data`):
- LLaVA-style conversation JSON (a list) or JSONL (one object per line): {"image": "rel/path.jpg"
  or [paths] (optional: text-only samples have none), "conversations": [{"from": "human"|"user",
  "value": "<image>\\n..."}, {"from": "gpt"|"assistant", "value": "..."}, ...]}; image paths are
  relative to `caption_image_root` (default: the file's folder). LLaVA-ReCap-CC3M, ShareGPT4V,
  RefCOCO-style box QA, point QA and spatial QA come this way.
- Hugging Face `datasets`: a folder written by `save_to_disk`, or a parquet file / folder of
  parquet files; with a "conversations" column (as above) or a text column ("caption" or "text",
  answered to `caption_prompt`), and optionally an "image" column (PIL image, bytes or path).

Every record is checked when the stream is built: an unknown format, a missing file or image,
a sample without an assistant turn each raise an error naming the file and the sample.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

USER_ROLES = {"human", "user"}
ASSISTANT_ROLES = {"gpt", "assistant"}
TEXT_COLUMNS = ("caption", "text")


def _turns(conversations: Any, where: str) -> list[tuple[str, str]]:
    if not isinstance(conversations, list) or not conversations:
        raise ValueError(f"{where}: expected a non-empty 'conversations' list, found {conversations!r:.80}")
    turns = []
    for turn in conversations:
        role = str(turn.get("from", turn.get("role", ""))).lower()
        if role not in USER_ROLES | ASSISTANT_ROLES:
            raise ValueError(f"{where}: expected turns from human/gpt (or user/assistant), found role {role!r}")
        turns.append(("assistant" if role in ASSISTANT_ROLES else "user", str(turn.get("value", turn.get("content", "")))))
    if not any(role == "assistant" and text.strip() for role, text in turns):
        raise ValueError(f"{where}: expected at least one non-empty assistant turn to supervise, found none")
    return turns


def _image_list(value: Any) -> list:
    if value is None:
        return []
    return list(value) if isinstance(value, (list, tuple)) else [value]


def _read_llava(path: Path, image_root: Path) -> list[dict]:
    text = path.read_text()
    if path.suffix == ".jsonl":
        rows = [json.loads(line) for line in text.splitlines() if line.strip()]
    else:
        rows = json.loads(text)
        if not isinstance(rows, list):
            raise ValueError(f"{path}: expected a JSON list of LLaVA-style samples, found {type(rows).__name__}")
    records = []
    for index, row in enumerate(rows):
        where = f"{path} sample {index}"
        images = [image_root / p for p in _image_list(row.get("image", row.get("images")))]
        for image in images:
            if not image.is_file():
                raise FileNotFoundError(f"{where}: image {image} does not exist (image root {image_root})")
        records.append({"images": images, "turns": _turns(row.get("conversations"), where)})
    return records


def _read_hf(path: Path, prompt: str) -> list[dict]:
    import datasets

    if path.is_dir() and ((path / "dataset_info.json").is_file() or (path / "state.json").is_file()):
        table = datasets.load_from_disk(str(path))
    else:
        files = [str(path)] if path.is_file() else sorted(str(p) for p in path.rglob("*.parquet"))
        table = datasets.load_dataset("parquet", data_files=files, split="train")
    if isinstance(table, datasets.DatasetDict):
        table = table["train"] if "train" in table else next(iter(table.values()))
    columns = set(table.column_names)
    text_column = next((c for c in TEXT_COLUMNS if c in columns), None)
    if "conversations" not in columns and text_column is None:
        raise ValueError(
            f"{path}: expected a 'conversations' column or a text column {list(TEXT_COLUMNS)}, "
            f"found columns {sorted(columns)}"
        )
    records = []
    for index, row in enumerate(table):
        where = f"{path} row {index}"
        if "conversations" in columns:
            turns = _turns(row["conversations"], where)
        else:
            turns = _turns([{"from": "human", "value": prompt}, {"from": "gpt", "value": row[text_column]}], where)
        images = _image_list(row.get("image"))
        records.append({"images": images, "turns": turns})
    return records


def read_caption_records(source: str, image_root: str | None, prompt: str) -> list[dict]:
    """All records of `source` (see the module docstring), checked."""
    path = Path(source).expanduser()
    if not path.exists():
        raise FileNotFoundError(f"--policy.caption_data: {path} does not exist")
    if path.suffix in (".json", ".jsonl"):
        records = _read_llava(path, Path(image_root).expanduser() if image_root else path.parent)
    elif path.suffix == ".parquet" or path.is_dir():
        records = _read_hf(path, prompt)
    else:
        raise ValueError(
            f"--policy.caption_data: {path}: unknown format; expected LLaVA-style .json/.jsonl, a "
            "datasets folder (save_to_disk) or parquet"
        )
    if not records:
        raise ValueError(f"--policy.caption_data: {path} holds no samples")
    return records
