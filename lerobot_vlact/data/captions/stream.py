"""The caption stream the policy draws from inside `forward` (LeRobot trains on one dataset and
drops unknown batch keys, so the auxiliary VLM data has to come from the policy itself).

An endless, seeded order (`ShardedShuffle`; 8 bytes per sample of the rank's current epoch)
deals each epoch's samples to the ranks without overlap; the rank's DataLoader hands every
sample to exactly one of its workers, which reads it from the indexed source
(`sources.py`) only then. Parquet sets are shuffled by row group, then row by row within
windows of row groups that fit the reader's cache, so each row group is read once per window.
A bad sample raises when drawn, naming its file and index (`records.py`). The position
is `samples_drawn`, the same on every rank; `state_dict()` / `load_state_dict()` carry it over a
checkpoint (`checkpoint.py`), and the next batch after a restore is the one the
uninterrupted stream would have drawn.
Batches: input_ids / attention_mask / labels (B, L), right-padded, labels -100 except on
assistant tokens; images (N, 3, H, W) in [0, 1] in order of appearance; index (B,) sample indices.
"""

from __future__ import annotations

from collections.abc import Iterator
from functools import partial
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, Sampler

from lerobot_vlact.prompt_text import TURN_END, image_block, turn_opening

from .records import load_image
from .sources import open_caption_source

IGNORE = -100
MIN_BLOCKS_PER_RANK = 4


class CaptionDataset(Dataset):
    """Sample i of `source` -> token ids with assistant-only labels, and its images."""

    def __init__(self, source, tokenizer, n_image_tokens: int, image_size, max_length: int):
        self.source = source
        self.tokenizer = tokenizer
        self.image_block = image_block(n_image_tokens)
        self.image_size = tuple(image_size)
        self.max_length = max_length

    def __len__(self) -> int:
        return len(self.source)

    def _ids(self, text: str) -> list[int]:
        return self.tokenizer(text, add_special_tokens=False)["input_ids"]

    def __getitem__(self, index: int) -> dict:
        record = self.source.record(index)
        where = self.source.where(index)
        turns = list(record["turns"])
        n_marked = sum(text.count("<image>") for _, text in turns)
        if record["images"] and n_marked == 0:  # images go before the first user text
            turns[0] = (turns[0][0], "<image>" * len(record["images"]) + turns[0][1])
        elif n_marked != len(record["images"]):
            raise ValueError(f"{where}: expected one <image> mark per image, found {n_marked} marks for "
                             f"{len(record['images'])} images")
        input_ids, labels = [], []
        for role, text in turns:
            opening = self._ids(turn_opening(role))
            body = self._ids(text.replace("<image>\n", self.image_block).replace("<image>", self.image_block))
            closing = self._ids(TURN_END)
            input_ids += opening + body + closing
            supervised = role == "assistant"
            labels += [IGNORE] * len(opening) + (body + closing[:1] if supervised else [IGNORE] * (len(body) + 1))
            labels += [IGNORE] * (len(closing) - 1)
        if len(input_ids) > self.max_length:
            raise ValueError(
                f"{where}: {len(input_ids)} tokens, expected at most "
                f"--policy.caption_max_length={self.max_length}"
            )
        images = [load_image(image, self.image_size, where) for image in record["images"]]
        return {
            "input_ids": torch.tensor(input_ids),
            "labels": torch.tensor(labels),
            "images": torch.stack(images) if images else torch.zeros(0, 3, *self.image_size),
            "index": index,
        }


def collate(samples: list[dict], pad_id: int) -> dict:
    length = max(len(s["input_ids"]) for s in samples)
    batch = {
        "input_ids": torch.full((len(samples), length), pad_id, dtype=torch.long),
        "attention_mask": torch.zeros((len(samples), length), dtype=torch.long),
        "labels": torch.full((len(samples), length), IGNORE, dtype=torch.long),
    }
    for row, sample in enumerate(samples):
        n = len(sample["input_ids"])
        batch["input_ids"][row, :n] = sample["input_ids"]
        batch["attention_mask"][row, :n] = 1
        batch["labels"][row, :n] = sample["labels"]
    batch["images"] = torch.cat([s["images"] for s in samples])
    batch["index"] = torch.tensor([s["index"] for s in samples])
    return batch


class ShardedShuffle(Sampler[int]):
    """Endless sample indices of rank `rank` of `world_size`, from the rank's sample `start` on.

    Epoch e (seeded with (seed, e), alike on every rank): a permutation of the blocks is dealt to
    the ranks in turn, so no two ranks share a sample in an epoch. Blocks are the rows a source
    reads together (parquet row groups, split so that each rank gets several); without blocks every
    row is one. A rank takes its blocks `window` at a time and shuffles the rows among them.
    """

    def __init__(self, size: int, seed: int, rank: int, world_size: int,
                 block_sizes: np.ndarray | None = None, window: int = 1):
        if size < world_size:
            raise ValueError(f"--policy.caption_data: {size} samples cannot be shared by {world_size} ranks")
        self.size, self.seed, self.rank, self.world_size, self.window = size, seed, rank, world_size, window
        self.block_sizes = None
        if block_sizes is not None:
            self.block_sizes = _split(np.asarray(block_sizes), MIN_BLOCKS_PER_RANK * world_size)
            self.block_starts = np.concatenate([[0], np.cumsum(self.block_sizes)[:-1]])
        self.start = 0

    def _my_blocks(self, rng: np.random.Generator) -> np.ndarray:
        return rng.permutation(len(self.block_sizes))[self.rank :: self.world_size]

    def epoch_length(self, epoch: int) -> int:
        if self.block_sizes is None:
            return len(range(self.rank, self.size, self.world_size))
        return int(self.block_sizes[self._my_blocks(np.random.default_rng([self.seed, epoch]))].sum())

    def epoch_order(self, epoch: int) -> np.ndarray:
        """This rank's sample indices of `epoch`, in drawing order."""
        rng = np.random.default_rng([self.seed, epoch])
        if self.block_sizes is None:
            return rng.permutation(self.size)[self.rank :: self.world_size]
        mine = self._my_blocks(rng)
        windows = []
        for at in range(0, len(mine), self.window):
            blocks = mine[at : at + self.window]
            rows = [np.arange(start, start + n) for start, n in zip(self.block_starts[blocks], self.block_sizes[blocks])]
            windows.append(rng.permutation(np.concatenate(rows)))
        return np.concatenate(windows)

    def locate(self, drawn: int) -> tuple[int, int]:
        """(epoch, offset in it) of the rank's sample number `drawn`."""
        epoch = 0
        while drawn >= (length := self.epoch_length(epoch)):
            drawn, epoch = drawn - length, epoch + 1
        return epoch, drawn

    def __iter__(self) -> Iterator[int]:
        epoch, offset = self.locate(self.start)
        while True:
            order = self.epoch_order(epoch)
            for at in range(offset, len(order), 4096):
                yield from order[at : at + 4096].tolist()
            epoch, offset = epoch + 1, 0


def _split(block_sizes: np.ndarray, at_least: int) -> np.ndarray:
    """Blocks cut into near-equal parts until there are `at_least` of them (or one row each)."""
    if len(block_sizes) >= at_least:
        return block_sizes
    parts = -(-at_least // len(block_sizes))
    return np.concatenate([np.diff(np.linspace(0, n, min(parts, n) + 1).round().astype(np.int64)) for n in block_sizes])


def source_fingerprint(path: Path) -> tuple[str, int]:
    """A caption source's file or folder name and its bytes on disk (a folder's files summed)."""
    files = [path] if path.is_file() else sorted(p for p in path.rglob("*") if p.is_file())
    return path.name, sum(f.stat().st_size for f in files)


class CaptionStream:
    """Endless batches on `device`; its position (`samples_drawn`) saves and restores with `state_dict`."""

    def __init__(self, dataset: CaptionDataset, batch_size: int, num_workers: int, seed: int,
                 rank: int, world_size: int, device: torch.device):
        source = dataset.source
        window = max(1, getattr(source, "cache_blocks", 2) - 1)  # a batch may straddle two windows
        self.sampler = ShardedShuffle(len(dataset), seed, rank, world_size, source.block_sizes, window)
        pad_id = dataset.tokenizer.pad_token_id or 0
        self.loader = DataLoader(
            dataset, batch_size=batch_size, sampler=self.sampler, num_workers=num_workers,
            collate_fn=partial(collate, pad_id=pad_id), pin_memory=device.type == "cuda",
        )
        self.source_name, self.source_bytes = source_fingerprint(Path(source.path))
        self.size, self.seed, self.world_size = len(dataset), seed, world_size
        self.device = device
        self.samples_drawn, self.last_samples = 0, []
        self._iterator = None

    def next(self) -> dict:
        if self._iterator is None:
            self.sampler.start = self.samples_drawn
            self._iterator = iter(self.loader)
        batch = next(self._iterator)
        self.samples_drawn += len(batch["index"])
        self.last_samples = batch["index"].tolist()
        return {k: v.to(self.device, non_blocking=True) for k, v in batch.items()}

    def identity(self) -> dict:
        """What a saved position belongs to: the source (its name and bytes on disk, never its local path, so a
        pushed checkpoint carries none), its size in samples and the run seed."""
        return {"source": self.source_name, "source_bytes": self.source_bytes, "size": self.size, "seed": self.seed}

    def state_dict(self) -> dict:
        return {**self.identity(), "world_size": self.world_size, "samples_drawn": self.samples_drawn,
                "last_samples": self.last_samples}

    def load_state_dict(self, state: dict) -> None:
        """Continue after `state`'s position; sample-exact with the saved world size (else the
        position is scaled to this one). The loader restarts at the next `next()`."""
        theirs = {k: state.get(k) for k in self.identity()}
        if theirs != self.identity():
            raise ValueError(f"caption stream state: expected {self.identity()}, found {theirs}")
        if missing := sorted({"samples_drawn", "world_size"} - state.keys()):
            raise ValueError(f"caption stream state: expected the keys samples_drawn and world_size, missing {missing}")
        drawn = int(state["samples_drawn"])
        if int(state["world_size"]) != self.world_size:
            drawn = drawn * int(state["world_size"]) // self.world_size
        self.samples_drawn, self.last_samples = drawn, list(state.get("last_samples", []))
        self._iterator = None


def build_caption_stream(config, tokenizer, n_image_tokens: int, device: torch.device) -> CaptionStream:
    """The stream of `config.caption_*` for this rank, seeded with the run seed (torch's initial seed)."""
    source = open_caption_source(config.caption_data, config.caption_image_root, config.caption_prompt)
    dataset = CaptionDataset(source, tokenizer, n_image_tokens, config.image_size, config.caption_max_length)
    distributed = torch.distributed.is_available() and torch.distributed.is_initialized()
    rank = torch.distributed.get_rank() if distributed else 0
    world_size = torch.distributed.get_world_size() if distributed else 1
    return CaptionStream(dataset, config.caption_batch_size, config.caption_num_workers,
                         torch.initial_seed(), rank, world_size, device)
