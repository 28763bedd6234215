"""The caption stream streams: an index at start-up, samples checked when drawn, disjoint shards, a resumable position."""

from __future__ import annotations

import io
import json
import tracemalloc
from itertools import islice

import datasets
import numpy as np
import PIL.Image
import pytest
import torch
from factories import BIN, SHORT_SCHEDULE, make_config, run, train_command
from PIL import Image
from test_pretraining import write_llava
from transformers import AutoTokenizer

from lerobot_vlact.data.captions import offsets as json_offsets, sources as caption_sources
from lerobot_vlact.data.captions.checkpoint import STATE_FILE, restore_caption_state, save_caption_state
from lerobot_vlact.data.captions.sources import open_caption_source
from lerobot_vlact.data.captions.stream import ShardedShuffle, build_caption_stream

FEATURES = datasets.Features({"image": datasets.Image(), "caption": datasets.Value("string")})


def png(seed: int) -> bytes:
    pixels = np.random.default_rng(seed).integers(0, 255, (8, 8, 3), dtype=np.uint8)
    buffer = io.BytesIO()
    Image.fromarray(pixels).save(buffer, format="PNG")
    return buffer.getvalue()


def caption_table(n: int, bad_rows=()) -> datasets.Dataset:
    """A caption set as `datasets` holds one (Image feature: struct of bytes and path)."""
    pngs = [png(seed) for seed in range(16)]
    images = [{"bytes": b"not an image" if i in bad_rows else pngs[i % 16], "path": None} for i in range(n)]
    return datasets.Dataset.from_dict({"image": images, "caption": [f"caption number {i}" for i in range(n)]},
                                      features=FEATURES)


def write_parquet(path, n: int, rows_per_group: int | None = None, bad_rows=()) -> str:
    caption_table(n, bad_rows).to_parquet(str(path), batch_size=rows_per_group)
    return str(path)


@pytest.fixture(scope="module")
def tokenizer(tiny_vlm):
    return AutoTokenizer.from_pretrained(tiny_vlm)


def stream_for(tiny_vlm, tokenizer, data: str, seed: int = 5, batch_size: int = 2, workers: int = 0):
    config = make_config(tiny_vlm, caption_data=data, caption_batch_size=batch_size, caption_num_workers=workers)
    torch.manual_seed(seed)  # the stream's seed is the run seed
    return build_caption_stream(config, tokenizer, 4, torch.device("cpu"))


@pytest.mark.parametrize("form", ["parquet", "save_to_disk"])
def test_start_up_on_a_100k_row_set_decodes_no_image(tiny_vlm, tokenizer, tmp_path, monkeypatch, form):
    if form == "parquet":
        data = write_parquet(tmp_path / "captions.parquet", 100_000)
    else:
        data = str(tmp_path / "captions")
        caption_table(100_000).save_to_disk(data)
    opened, decoded = [], []
    real_open, real_decode = PIL.Image.open, datasets.Image.decode_example
    monkeypatch.setattr(PIL.Image, "open", lambda *a, **k: opened.append(1) or real_open(*a, **k))
    monkeypatch.setattr(datasets.Image, "decode_example", lambda *a, **k: decoded.append(1) or real_decode(*a, **k))
    tracemalloc.start()
    stream = stream_for(tiny_vlm, tokenizer, data, batch_size=4)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert opened == [] and decoded == []
    assert stream.size == 100_000
    assert peak < 4 * 2**20, peak  # Python objects only: 100k records would take tens of MB
    batch = stream.next()
    assert len(opened) == 4 and decoded == []  # drawing decodes exactly the drawn images
    assert batch["images"].shape == (4, 3, 64, 64)


def test_json_list_offsets_match_the_parsed_list_across_chunk_boundaries(tmp_path, monkeypatch):
    rng = np.random.default_rng(0)
    rows = [{"image": f"{i}.jpg", "conversations": [{"from": "human", "value": "x" * int(rng.integers(0, 40)) + 'é"\\'},
                                                    {"from": "gpt", "value": "ü, [] {}" * int(rng.integers(1, 5))}]}
            for i in range(60)]
    monkeypatch.setattr(json_offsets, "MAX_SAMPLE_BYTES", 10**6)
    for indent in (None, 2):
        path = tmp_path / "captions.json"
        path.write_text(json.dumps(rows, indent=indent, ensure_ascii=False))
        raw = path.read_bytes()
        for chunk in (7, 100, 2**20):
            monkeypatch.setattr(json_offsets, "CHUNK", chunk)
            starts, ends = json_offsets.list_offsets(path)
            assert [json.loads(raw[a:b]) for a, b in zip(starts, ends)] == rows, (indent, chunk)
    path = tmp_path / "captions.jsonl"
    path.write_text("\n".join(json.dumps(r, ensure_ascii=False) for r in rows) + "\n\n   \n")
    monkeypatch.setattr(json_offsets, "CHUNK", 50)
    starts, ends = json_offsets.jsonl_offsets(path)
    assert [json.loads(path.read_bytes()[a:b]) for a, b in zip(starts, ends)] == rows


def test_broken_caption_json_names_the_file(tmp_path):
    path = write_llava(tmp_path, n=4)
    text = (tmp_path / "captions.json").read_text()
    (tmp_path / "captions.json").write_text(text[: text.index("robot arm") + 4])
    with pytest.raises(ValueError, match=r"captions.json: expected a JSON list of LLaVA-style samples; at byte \d+ \(sample 1\)"):
        open_caption_source(path, None, "")
    (tmp_path / "captions.json").write_text('{"conversations": []}')
    with pytest.raises(ValueError, match=r"captions.json: expected a JSON list .* expected '\[', found '\{"):
        open_caption_source(path, None, "")
    rows = json.loads(text)
    lines = [json.dumps(r) for r in rows]
    lines[2] = lines[2][:-5]
    (tmp_path / "captions.jsonl").write_text("\n".join(lines) + "\n")
    source = open_caption_source(str(tmp_path / "captions.jsonl"), None, "")
    assert len(source) == 4 and source.record(1)["turns"][1][1] == "a robot arm opens the drawer"
    with pytest.raises(ValueError, match=r"captions.jsonl sample 2 \(byte \d+\): expected a JSON object, found invalid JSON"):
        source.record(2)
    (tmp_path / "broken.parquet").write_bytes(b"PAR1 not really")
    with pytest.raises(ValueError, match=r"broken.parquet: expected a parquet file, found one pyarrow cannot read"):
        open_caption_source(str(tmp_path / "broken.parquet"), None, "")


def test_an_invalid_image_names_its_file_and_sample_when_drawn(tiny_vlm, tokenizer, tmp_path):
    path = write_llava(tmp_path, n=4)
    (tmp_path / "img2.png").write_bytes(b"not an image")
    stream = stream_for(tiny_vlm, tokenizer, path, batch_size=4, workers=1)  # start-up opens no image
    with pytest.raises(ValueError, match=r"captions.json sample 2 \(byte \d+\): image .*img2.png is not a readable image") as error:
        stream.next()  # raised in the worker, re-raised here with the worker's message
    assert "UnidentifiedImageError" not in type(error.value).__name__
    data = write_parquet(tmp_path / "captions.parquet", 30, rows_per_group=10, bad_rows={17})
    stream = stream_for(tiny_vlm, tokenizer, data, batch_size=30)
    with pytest.raises(ValueError, match=r"captions.parquet row group 1 row 7 \(sample 17\): image embedded image bytes "
                                         r"is not a readable image"):
        stream.next()


def test_parquet_blocks_are_dealt_to_ranks_without_overlap_and_any_position_resumes():
    samplers = [ShardedShuffle(100, seed=2, rank=r, world_size=2, block_sizes=np.array([30, 70]), window=2) for r in (0, 1)]
    assert len(samplers[0].block_sizes) == 8 and samplers[0].block_sizes.sum() == 100  # split so each rank gets several
    for epoch in range(3):
        orders = [s.epoch_order(epoch) for s in samplers]
        assert not set(orders[0]) & set(orders[1]) and sorted(np.concatenate(orders).tolist()) == list(range(100))
    assert samplers[0].epoch_order(1).tolist() != samplers[0].epoch_order(0).tolist()
    endless = list(islice(iter(samplers[0]), 400))
    for start in (0, 37, len(samplers[0].epoch_order(0)), 250):
        samplers[0].start = start
        assert list(islice(iter(samplers[0]), 60)) == endless[start : start + 60], start


def test_a_restored_stream_draws_the_batch_the_uninterrupted_stream_draws(tiny_vlm, tokenizer, tmp_path, monkeypatch):
    monkeypatch.setattr(caption_sources, "PARQUET_CACHE_BYTES", 1)  # windows of two row groups
    data = write_parquet(tmp_path / "captions.parquet", 40, rows_per_group=5)
    draw = lambda stream, n: [stream.next()["index"].tolist() for _ in range(n)]  # noqa: E731
    uninterrupted = draw(stream_for(tiny_vlm, tokenizer, data, batch_size=3, workers=2), 20)
    assert sorted(sum(uninterrupted, [])[:40]) == list(range(40))  # one epoch: every sample once
    interrupted = stream_for(tiny_vlm, tokenizer, data, batch_size=3, workers=2)
    assert draw(interrupted, 15) == uninterrupted[:15]
    save_caption_state(interrupted, tmp_path)
    assert json.loads((tmp_path / STATE_FILE).read_text())["last_samples"] == uninterrupted[14]
    resumed = stream_for(tiny_vlm, tokenizer, data, batch_size=3, workers=2)
    assert restore_caption_state(resumed, tmp_path)
    assert draw(resumed, 5) == uninterrupted[15:20]  # past the end of the first epoch, too
    other_seed = stream_for(tiny_vlm, tokenizer, data, seed=6, batch_size=3)
    assert not restore_caption_state(other_seed, tmp_path) and other_seed.samples_drawn == 0
    other_source = stream_for(tiny_vlm, tokenizer, write_parquet(tmp_path / "other.parquet", 40), batch_size=3)
    assert not restore_caption_state(other_source, tmp_path)
    (tmp_path / STATE_FILE).write_text("{")
    with pytest.raises(ValueError, match=rf"{STATE_FILE}: expected the caption stream's saved position, found unreadable JSON"):
        restore_caption_state(resumed, tmp_path)


@pytest.mark.subprocess
@pytest.mark.libero
def test_resume_through_lerobot_train_draws_the_uninterrupted_batch(tiny_vlm, libero_demo, tmp_path):
    captions = write_llava(tmp_path, n=8)
    out = tmp_path / "run"
    run(train_command(tiny_vlm, libero_demo, out, *SHORT_SCHEDULE, f"--policy.caption_data={captions}",
                      "--policy.caption_batch_size=2", "--policy.caption_num_workers=1", steps=3, save_freq=2, image=64))
    checkpoints = out / "checkpoints"
    saved = {step: json.loads((checkpoints / step / "pretrained_model" / STATE_FILE).read_text())
             for step in ("000002", "000003")}
    assert saved["000002"]["samples_drawn"] == 4 and saved["000003"]["samples_drawn"] == 6
    config = checkpoints / "000002" / "pretrained_model" / "train_config.json"
    log = run([str(BIN / "lerobot-train"), "--resume=true", f"--config_path={config}", "--steps=3"])
    assert "caption stream: resumed after 4 samples per rank" in log
    resumed = json.loads((checkpoints / "000003" / "pretrained_model" / STATE_FILE).read_text())
    assert resumed["last_samples"] == saved["000003"]["last_samples"]  # step 3's caption batch
    assert resumed == saved["000003"]
