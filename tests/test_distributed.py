"""Two processes on CPU (gloo): the whole pre-training recipe under stock `accelerate launch`, with all
four heads (FAST's vocabulary rows included)."""

from __future__ import annotations

import os
import socket
import subprocess

import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp
from factories import make_config
from factories import BIN, ENV, SHORT_SCHEDULE, TINY_HEAD_FLAGS, fast_tokenizer_for, train_command
from test_pretraining import write_llava

HEADS = ["--policy.heads=[oft,pi,gr00t,fast]", *TINY_HEAD_FLAGS]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.subprocess
@pytest.mark.libero
def test_accelerate_launch_two_processes_with_freezing_captions_and_four_heads(tiny_vlm, libero_demo, tmp_path):
    captions = write_llava(tmp_path)
    out = tmp_path / "ddp"
    cmd = [str(BIN / "accelerate"), "launch", "--multi_gpu", "--num_processes", "2", "--num_machines", "1",
           "--mixed_precision", "no", "--dynamo_backend", "no", "--main_process_port", str(free_port()),
           *train_command(tiny_vlm, libero_demo, out, *SHORT_SCHEDULE, steps=3, image=64), *HEADS,
           f"--policy.fast_tokenizer_path={fast_tokenizer_for(4, 7)}",
           "--policy.freeze_vision_encoder=true", "--policy.freeze_llm_layers=0.5",
           f"--policy.caption_data={captions}", "--policy.caption_batch_size=2", "--policy.caption_num_workers=1"]
    result = subprocess.run(cmd, env=ENV, capture_output=True, text=True, timeout=600)
    log = result.stdout + result.stderr
    assert result.returncode == 0, log[-5000:]
    assert "smpl:12" in log  # 3 steps x batch 2 x 2 processes
    assert "loss_caption" in log and "loss_gr00t" in log and "loss_fast" in log
    assert (out / "checkpoints" / "last" / "pretrained_model" / "model.safetensors").is_file()


def draw_captions(rank: int, world_size: int, port: int, vlm: str, captions: str, log_dir: str, queue) -> None:
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port))
    dist.init_process_group("gloo", rank=rank, world_size=world_size)
    try:
        from lerobot_vlact import VLActPolicy
        from lerobot_vlact.data.captions import stream as caption_stream
        from lerobot_vlact.data.captions.stream import build_caption_stream

        load = caption_stream.CaptionDataset.__getitem__

        def logged(self, index):  # each worker notes the samples it reads (workers fork from here)
            worker = torch.utils.data.get_worker_info().id
            with open(os.path.join(log_dir, f"rank{rank}-worker{worker}"), "a") as log:
                log.write(f"{index}\n")
            return load(self, index)

        caption_stream.CaptionDataset.__getitem__ = logged
        mp.set_start_method("fork", force=True)  # as in a rank started by accelerate (spawn children inherit spawn)
        torch.manual_seed(1000)  # lerobot-train seeds every rank alike
        policy = VLActPolicy(make_config(vlm, caption_data=captions, caption_batch_size=2, caption_num_workers=2))
        stream = build_caption_stream(policy.config, policy.backbone.tokenizer, policy.backbone.n_image_tokens,
                                      torch.device("cpu"))
        queue.put((rank, [stream.next()["index"].tolist() for _ in range(4)]))
    finally:
        dist.destroy_process_group()


@pytest.mark.slow
def test_ranks_and_their_workers_draw_disjoint_caption_samples(tiny_vlm, tmp_path):
    captions = write_llava(tmp_path, n=40)  # 20 a rank: the 4 drawn batches and the workers' read-ahead stay in one epoch
    log_dir = tmp_path / "reads"
    log_dir.mkdir()
    context = mp.get_context("spawn")
    queue = context.Queue()
    port = free_port()
    procs = [context.Process(target=draw_captions, args=(r, 2, port, tiny_vlm, captions, str(log_dir), queue))
             for r in (0, 1)]
    for p in procs:
        p.start()
    drawn = dict(queue.get(timeout=300) for _ in procs)
    for p in procs:
        p.join(timeout=60)
        assert p.exitcode == 0
    rank0 = {i for batch in drawn[0] for i in batch}
    rank1 = {i for batch in drawn[1] for i in batch}
    assert len(rank0) == len(rank1) == 8 and not rank0 & rank1
    reads = {log.name: [int(i) for i in log.read_text().split()] for log in log_dir.iterdir()}
    assert sorted(reads) == ["rank0-worker0", "rank0-worker1", "rank1-worker0", "rank1-worker1"]
    every_read = [i for indices in reads.values() for i in indices]
    assert len(every_read) == len(set(every_read))  # no sample read twice, by any rank or worker
    assert rank0 | rank1 <= set(every_read)
