"""Caption stream on a generated parquet caption set: start-up time, RSS and samples/s per worker.

The set is written once under --data (default /tmp/vlact_caption_bench) as `datasets` writes a
Hub-style parquet set: shards of 100k rows (`datasets.Image` bytes, 64x64 JPEG, and a caption),
row groups as `datasets` sizes them. Each measurement runs in its own process: build the stream
(index only), draw the first batch, then --batches more (batch 8, images resized to 224x224, the
tiny backbone's tokenizer). Start-up and RSS are measured at 10k, 100k and 1M rows; samples/s at
1M rows with 1 and 2 DataLoader workers, and with 0 (in this process, on one torch thread as
in a worker). Also the index of a LLaVA-style JSON list of 100k and 1M rows (time and RSS).

    .venv/bin/python bench/caption_stream.py
"""

from __future__ import annotations

import argparse
import io
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

SHARD_ROWS = 100_000
SIZES = (10_000, 100_000, 1_000_000)
WORDS = "a robot arm picks up the black bowl next to the plate on a wooden table in the kitchen".split()


def rss_mb(pid: int | str = "self") -> float:
    """Resident set size; for forked workers it counts the pages they share with the parent."""
    return _proc_kb(f"/proc/{pid}/status", "VmRSS:") / 1024


def pss_mb(pid: int | str = "self") -> float:
    """Proportional set size: shared pages split among the processes sharing them (sums to the total)."""
    return _proc_kb(f"/proc/{pid}/smaps_rollup", "Pss:") / 1024


def _proc_kb(path: str, key: str) -> int:
    for line in Path(path).read_text().splitlines():
        if line.startswith(key):
            return int(line.split()[1])
    raise RuntimeError(f"no {key} in {path}")


def write_shard(path: Path, rows: int, seed: int) -> None:
    import datasets
    from PIL import Image

    rng = np.random.default_rng(seed)
    jpegs = []
    for _ in range(256):
        gradient = np.linspace(0, 255, 64)[None, :, None] * rng.random((64, 1, 3)) + rng.integers(0, 40, (64, 64, 3))
        buffer = io.BytesIO()
        Image.fromarray(gradient.clip(0, 255).astype(np.uint8)).save(buffer, format="JPEG", quality=85)
        jpegs.append(buffer.getvalue())
    features = datasets.Features({"image": datasets.Image(), "caption": datasets.Value("string")})
    table = datasets.Dataset.from_dict({
        "image": [{"bytes": jpegs[i % 256], "path": None} for i in rng.permutation(rows)],
        "caption": [" ".join(rng.choice(WORDS, 12)) for _ in range(rows)],
    }, features=features)
    table.to_parquet(str(path))


def prepare(data: Path) -> dict[int, Path]:
    """Folders of 10k, 100k and 1M rows (the larger ones share their shards through symlinks)."""
    shards = data / "shards"
    shards.mkdir(parents=True, exist_ok=True)
    n_shards = SIZES[-1] // SHARD_ROWS
    names = [shards / f"train-{i:05d}-of-{n_shards:05d}.parquet" for i in range(n_shards)]
    for seed, name in enumerate(names):
        if not name.is_file():
            write_shard(name.with_suffix(".tmp"), SHARD_ROWS, seed)
            name.with_suffix(".tmp").rename(name)
    small = data / "rows_10000"
    if not (small / "train-00000-of-00001.parquet").is_file():
        small.mkdir(exist_ok=True)
        write_shard(small / "train-00000-of-00001.parquet", SIZES[0], 99)
    views = {SIZES[0]: small}
    for size in SIZES[1:]:
        view = data / f"rows_{size}"
        view.mkdir(exist_ok=True)
        for name in names[: size // SHARD_ROWS]:
            if not (view / name.name).exists():
                (view / name.name).symlink_to(name)
        views[size] = view
    return views


def write_llava_json(path: Path, rows: int) -> None:
    """A LLaVA-ReCap-style JSON list (image paths only; the images themselves are not needed to index it)."""
    rng = np.random.default_rng(0)
    with open(path.with_suffix(".tmp"), "w") as file:
        file.write("[\n")
        for i in range(rows):
            row = {"id": str(i), "image": f"images/{i:08d}.jpg", "conversations": [
                {"from": "human", "value": "<image>\nDescribe the image in detail."},
                {"from": "gpt", "value": " ".join(rng.choice(WORDS, 40))}]}
            file.write(("," if i else "") + json.dumps(row) + "\n")
        file.write("]\n")
    path.with_suffix(".tmp").rename(path)


def measure_index(source: str) -> dict:
    """Only the index of a LLaVA JSON: its build time and the memory it adds."""
    from lerobot_vlact.data.captions.sources import open_caption_source

    rss_before = rss_mb()
    start = time.perf_counter()
    opened = open_caption_source(source, None, "")
    return {"rows": len(opened), "format": "llava json", "index_s": round(time.perf_counter() - start, 3),
            "rss_before_mb": round(rss_before), "rss_index_mb": round(rss_mb())}


def measure(source: str, workers: int, batches: int) -> dict:
    import torch

    if workers == 0:
        torch.set_num_threads(1)  # as in a DataLoader worker: one worker's work, in this process

    from lerobot_vlact.data.captions.stream import build_caption_stream
    from lerobot_vlact.policies.vlact.configuration_vlact import VLActConfig
    from lerobot_vlact.testing.tiny_backbone import make_tokenizer

    tokenizer = make_tokenizer()
    config = VLActConfig(caption_data=source, caption_batch_size=8, caption_num_workers=workers, device="cpu")
    torch.manual_seed(1000)
    rss_before = rss_mb()
    start = time.perf_counter()
    stream = build_caption_stream(config, tokenizer, 49, torch.device("cpu"))
    built = time.perf_counter()
    stream.next()
    first = time.perf_counter()
    rss_start = rss_mb()
    for _ in range(batches):
        stream.next()
    seconds = time.perf_counter() - first
    pids = ["self"] + [w.pid for w in getattr(stream._iterator, "_workers", [])]
    samples_s = batches * 8 / seconds
    return {
        "rows": stream.size, "workers": workers, "build_s": round(built - start, 3),
        "startup_s": round(first - start, 3), "rss_before_mb": round(rss_before), "rss_startup_mb": round(rss_start),
        "rss_mb": [round(rss_mb(p)) for p in pids], "pss_total_mb": round(sum(pss_mb(p) for p in pids)),
        "samples_s": round(samples_s, 1), "samples_s_per_worker": round(samples_s / max(workers, 1), 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=Path("/tmp/vlact_caption_bench"))
    parser.add_argument("--batches", type=int, default=300)
    parser.add_argument("--one", nargs=2, help=argparse.SUPPRESS)
    parser.add_argument("--index", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one:
        print(json.dumps(measure(args.one[0], int(args.one[1]), args.batches)))
        return
    if args.index:
        print(json.dumps(measure_index(args.index)))
        return
    start = time.perf_counter()
    views = prepare(args.data)
    print(f"data: {args.data} ({sum(f.stat().st_size for f in (args.data / 'shards').iterdir()) / 2**30:.2f} GiB for "
          f"{SIZES[-1]} rows; ready in {time.perf_counter() - start:.0f} s)")
    runs = [(size, 0) for size in SIZES] + [(SIZES[-1], 1), (SIZES[-1], 2)]
    for size, workers in runs:
        out = subprocess.run([sys.executable, __file__, "--one", str(views[size]), str(workers),
                              "--batches", str(args.batches)], check=True, capture_output=True, text=True).stdout
        print(out.strip().splitlines()[-1], flush=True)
    for size in SIZES[1:]:
        path = args.data / f"llava_{size}.json"
        if not path.is_file():
            write_llava_json(path, size)
        out = subprocess.run([sys.executable, __file__, "--index", str(path)], check=True, capture_output=True,
                             text=True).stdout
        print(out.strip().splitlines()[-1], flush=True)


if __name__ == "__main__":
    main()
