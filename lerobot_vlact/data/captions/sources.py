"""Caption sources behind an index: `len(source)`, `source.record(i)` reads and checks sample i.

What each holds in memory: LLaVA JSON/JSONL 16 bytes per sample (start and end byte offsets);
`datasets` folders the memory-mapped Arrow table (pages are read from disk on access); parquet
one entry per row group plus, per process, the last row groups read (about
`PARQUET_CACHE_BYTES`, at least two row groups). `block_sizes` tells the sampler which rows are read together (parquet row
groups; None: every row is read alone). Sources are opened lazily per process, so they survive
the fork into DataLoader workers. Formats and the bad-sample rule: `records.py`.
"""

from __future__ import annotations

import bisect
import json
import os
from collections import OrderedDict
from pathlib import Path

import numpy as np

from .records import TEXT_COLUMNS, llava_record, table_record
from .offsets import jsonl_offsets, list_offsets

PARQUET_CACHE_BYTES = 128 * 2**20


class LlavaSource:
    """A LLaVA-style .json list or .jsonl file, indexed by byte offsets; rows parsed when drawn."""

    block_sizes = None

    def __init__(self, path: Path, image_root: Path):
        self.path, self.image_root = path, image_root
        self.starts, self.ends = (jsonl_offsets if path.suffix == ".jsonl" else list_offsets)(path)
        self._file, self._pid = None, None

    def __len__(self) -> int:
        return len(self.starts)

    def __getstate__(self) -> dict:  # the open file stays in its process
        return {**self.__dict__, "_file": None, "_pid": None}

    def where(self, index: int) -> str:
        return f"{self.path} sample {index} (byte {int(self.starts[index])})"

    def record(self, index: int) -> dict:
        if self._pid != os.getpid():
            self._file, self._pid = open(self.path, "rb"), os.getpid()
        self._file.seek(int(self.starts[index]))
        raw = self._file.read(int(self.ends[index] - self.starts[index]))
        where = self.where(index)
        try:
            row = json.loads(raw)
        except ValueError as error:  # JSONDecodeError and UnicodeDecodeError
            raise ValueError(f"{where}: expected a JSON object, found invalid JSON ({error})") from None
        return llava_record(row, where, self.image_root)


def _text_column(path: Path, columns: list[str]) -> str | None:
    """None for a "conversations" table, else its text column; an error names the file and columns."""
    if "conversations" in columns:
        return None
    text_column = next((c for c in TEXT_COLUMNS if c in columns), None)
    if text_column is None:
        raise ValueError(
            f"{path}: expected a 'conversations' column or a text column {list(TEXT_COLUMNS)}, "
            f"found columns {sorted(columns)}"
        )
    return text_column


class ArrowSource:
    """A `datasets.save_to_disk` folder, memory-mapped; image cells are read raw (never decoded by `datasets`)."""

    block_sizes = None

    def __init__(self, path: Path, prompt: str):
        import datasets

        table = datasets.load_from_disk(str(path))
        if isinstance(table, datasets.DatasetDict):
            table = table["train"] if "train" in table else next(iter(table.values()))
        self.path, self.prompt = path, prompt
        self.text_column = _text_column(path, table.column_names)
        wanted = [c for c in ("conversations", self.text_column, "image") if c in table.column_names]
        self.table = table.select_columns(wanted).with_format("arrow")

    def __len__(self) -> int:
        return len(self.table)

    def where(self, index: int) -> str:
        return f"{self.path} row {index}"

    def record(self, index: int) -> dict:
        return table_record(self.table[index].to_pylist()[0], self.where(index), self.text_column, self.prompt)


class ParquetSource:
    """A parquet file or folder of parquet files, indexed by their footers; row groups read when drawn."""

    def __init__(self, path: Path, prompt: str):
        import pyarrow.parquet as pq

        self.path, self.prompt = path, prompt
        self.files = [path] if path.is_file() else sorted(path.rglob("*.parquet"))
        if not self.files:
            raise ValueError(f"--policy.caption_data: {path}: expected parquet files, found none")
        groups, sizes, nbytes = [], [], []
        self.text_column, self.columns = None, None
        for number, file in enumerate(self.files):
            try:
                meta = pq.read_metadata(file)
                columns = pq.read_schema(file).names
            except Exception as error:  # pyarrow raises ArrowInvalid / OSError for a broken footer
                raise ValueError(f"{file}: expected a parquet file, found one pyarrow cannot read ({error})") from None
            if self.columns is None:
                self.text_column = _text_column(file, columns)
                self.columns = [c for c in ("conversations", self.text_column, "image") if c in columns]
            elif missing := [c for c in self.columns if c not in columns]:
                raise ValueError(f"{file}: expected the columns {self.columns} of {self.files[0]}, missing {missing}")
            for group in range(meta.num_row_groups):
                info = meta.row_group(group)
                if info.num_rows:
                    groups.append((number, group))
                    sizes.append(info.num_rows)
                    nbytes.append(info.total_byte_size)
        self.groups = np.array(groups, dtype=np.int64).reshape(-1, 2)
        self.block_sizes = np.array(sizes, dtype=np.int64)
        self.block_starts = np.concatenate([[0], np.cumsum(self.block_sizes)])
        self._starts = self.block_starts.tolist()  # one int per row group, for bisect
        self.max_block_bytes = max(nbytes, default=1)
        self.cache_blocks = max(2, PARQUET_CACHE_BYTES // max(self.max_block_bytes, 1))
        self._files, self._cache, self._pid = {}, OrderedDict(), None

    def __len__(self) -> int:
        return int(self.block_starts[-1])

    def __getstate__(self) -> dict:  # open files and read row groups stay in their process
        return {**self.__dict__, "_files": {}, "_cache": OrderedDict(), "_pid": None}

    def _locate(self, index: int) -> tuple[int, int]:
        block = bisect.bisect_right(self._starts, index) - 1
        return block, index - self._starts[block]

    def where(self, index: int) -> str:
        block, row = self._locate(index)
        file, group = self.groups[block]
        return f"{self.files[file]} row group {group} row {row} (sample {index})"

    def _block(self, block: int):
        import pyarrow.parquet as pq

        if self._pid != os.getpid():
            self._files, self._cache, self._pid = {}, OrderedDict(), os.getpid()
        if block in self._cache:
            self._cache.move_to_end(block)
            return self._cache[block]
        file, group = (int(v) for v in self.groups[block])
        if file not in self._files:
            self._files[file] = pq.ParquetFile(self.files[file])
        table = self._files[file].read_row_group(group, columns=self.columns)
        self._cache[block] = table
        while len(self._cache) > self.cache_blocks:
            self._cache.popitem(last=False)
        return table

    def record(self, index: int) -> dict:
        block, row = self._locate(index)
        values = self._block(block).slice(row, 1).to_pylist()[0]
        return table_record(values, self.where(index), self.text_column, self.prompt)


def open_caption_source(source: str, image_root: str | None, prompt: str):
    """The indexed source of `--policy.caption_data` (see `records.py` for the formats)."""
    path = Path(source).expanduser().resolve()
    if not path.exists():
        raise FileNotFoundError(f"--policy.caption_data: {path} does not exist")
    if path.suffix in (".json", ".jsonl"):
        opened = LlavaSource(path, Path(image_root).expanduser().resolve() if image_root else path.parent)
    elif path.is_dir() and ((path / "dataset_info.json").is_file() or (path / "state.json").is_file()
                            or (path / "dataset_dict.json").is_file()):
        opened = ArrowSource(path, prompt)
    elif path.suffix == ".parquet" or path.is_dir():
        opened = ParquetSource(path, prompt)
    else:
        raise ValueError(
            f"--policy.caption_data: {path}: unknown format; expected LLaVA-style .json/.jsonl, a "
            "datasets folder (save_to_disk) or parquet"
        )
    if len(opened) == 0:
        raise ValueError(f"--policy.caption_data: {path} holds no samples")
    return opened
