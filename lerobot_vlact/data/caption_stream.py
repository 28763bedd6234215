"""The caption stream the policy draws from inside `forward` (LeRobot trains on one dataset and
drops unknown batch keys, so the auxiliary VLM data has to come from the policy itself).

Each rank reads its own shard of a permutation shared by all ranks (seeded with the run seed and
the epoch), through a DataLoader with workers; the stream restarts at the end of the data.
Batches: input_ids / attention_mask / labels (B, L), right-padded, labels -100 except on
assistant tokens; images (N, 3, H, W) in [0, 1] in order of appearance.
"""

from __future__ import annotations

import io
from collections.abc import Iterator
from functools import partial

import numpy as np
import torch
from PIL import Image
from torch.utils.data import DataLoader, Dataset, Sampler

from .caption_records import read_caption_records

IGNORE = -100


def load_image(value, size: tuple[int, int]) -> torch.Tensor:
    """A path, PIL image or {"bytes"|"path"} dict -> (3, H, W) float in [0, 1] at `size`."""
    if isinstance(value, dict):
        value = io.BytesIO(value["bytes"]) if value.get("bytes") else value["path"]
    image = value if isinstance(value, Image.Image) else Image.open(value)
    image = image.convert("RGB").resize((size[1], size[0]), Image.BILINEAR)
    return torch.from_numpy(np.asarray(image, dtype=np.float32) / 255.0).permute(2, 0, 1)


class CaptionDataset(Dataset):
    """Records -> token ids with assistant-only labels, and their images."""

    def __init__(self, records: list[dict], tokenizer, n_image_tokens: int, image_size, max_length: int):
        self.records = records
        self.tokenizer = tokenizer
        self.image_block = "<|vision_start|>" + "<|image_pad|>" * n_image_tokens + "<|vision_end|>"
        self.image_size = tuple(image_size)
        self.max_length = max_length

    def __len__(self) -> int:
        return len(self.records)

    def _ids(self, text: str) -> list[int]:
        return self.tokenizer(text, add_special_tokens=False)["input_ids"]

    def __getitem__(self, index: int) -> dict:
        record = self.records[index]
        turns = list(record["turns"])
        n_marked = sum(text.count("<image>") for _, text in turns)
        if record["images"] and n_marked == 0:  # images go before the first user text
            turns[0] = (turns[0][0], "<image>" * len(record["images"]) + turns[0][1])
        elif n_marked != len(record["images"]):
            raise ValueError(f"caption sample {index}: {n_marked} <image> marks for {len(record['images'])} images")
        input_ids, labels = [], []
        for role, text in turns:
            opening = self._ids(f"<|im_start|>{role}\n")
            body = self._ids(text.replace("<image>\n", self.image_block).replace("<image>", self.image_block))
            closing = self._ids("<|im_end|>\n")
            input_ids += opening + body + closing
            supervised = role == "assistant"
            labels += [IGNORE] * len(opening) + (body + closing[:1] if supervised else [IGNORE] * (len(body) + 1))
            labels += [IGNORE] * (len(closing) - 1)
        if len(input_ids) > self.max_length:
            raise ValueError(
                f"caption sample {index}: {len(input_ids)} tokens, expected at most "
                f"--policy.caption_max_length={self.max_length}"
            )
        images = [load_image(image, self.image_size) for image in record["images"]]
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
    """Rank `rank` of `world_size` takes every world_size-th index of a permutation that all ranks share."""

    def __init__(self, size: int, seed: int, rank: int, world_size: int):
        self.size, self.seed, self.rank, self.world_size = size, seed, rank, world_size
        self.epoch = 0

    def __iter__(self) -> Iterator[int]:
        generator = torch.Generator().manual_seed(self.seed + self.epoch)
        return iter(torch.randperm(self.size, generator=generator)[self.rank :: self.world_size].tolist())

    def __len__(self) -> int:
        return len(range(self.rank, self.size, self.world_size))


class CaptionStream:
    """Endless batches on `device`; `next()` restarts the loader (next epoch) at the end of the data."""

    def __init__(self, dataset: CaptionDataset, batch_size: int, num_workers: int, seed: int,
                 rank: int, world_size: int, device: torch.device):
        if len(dataset) < world_size:
            raise ValueError(f"--policy.caption_data: {len(dataset)} samples cannot be shared by {world_size} ranks")
        self.sampler = ShardedShuffle(len(dataset), seed, rank, world_size)
        pad_id = dataset.tokenizer.pad_token_id or 0
        self.loader = DataLoader(
            dataset, batch_size=batch_size, sampler=self.sampler, num_workers=num_workers,
            collate_fn=partial(collate, pad_id=pad_id), drop_last=False,
            persistent_workers=num_workers > 0, pin_memory=device.type == "cuda",
        )
        self.device = device
        self._iterator = iter(self.loader)

    def next(self) -> dict:
        try:
            batch = next(self._iterator)
        except StopIteration:
            self.sampler.epoch += 1
            self._iterator = iter(self.loader)
            batch = next(self._iterator)
        return {k: v.to(self.device, non_blocking=True) for k, v in batch.items()}


def build_caption_stream(config, tokenizer, n_image_tokens: int, device: torch.device) -> CaptionStream:
    """The stream of `config.caption_*` for this rank, seeded with the run seed (torch's initial seed)."""
    records = read_caption_records(config.caption_data, config.caption_image_root, config.caption_prompt)
    dataset = CaptionDataset(records, tokenizer, n_image_tokens, config.image_size, config.caption_max_length)
    distributed = torch.distributed.is_available() and torch.distributed.is_initialized()
    rank = torch.distributed.get_rank() if distributed else 0
    world_size = torch.distributed.get_world_size() if distributed else 1
    return CaptionStream(dataset, config.caption_batch_size, config.caption_num_workers,
                         torch.initial_seed(), rank, world_size, device)
