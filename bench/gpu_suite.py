"""The one prepared GPU run (`bash bench/gpu.sh`): VLAct at Qwen3-VL-4B dimensions, random
weights built offline, bf16 autocast, the attention kernel the machine has; prints one table.

Rows (batch 8 for training, 1 for chunks; 2 cameras at 224x224, chunk 50, 8-dim state):
- pre-training recipe (vision tower + 18 of 36 LLM layers frozen), three heads: train step
  without and with gradient checkpointing (peak memory), and OFT alone;
- chunk latency: the backbone pass alone, OFT, PI and GR00T at 4 Euler steps, PI and GR00T with
  real-time chunking (delay 4, horizon 10);
- host syncs: one training step of the three heads, one chunk per head (after the backbone);
- LoRA r=16 fine-tuning with a fresh OFT head (the whole backbone trainable before PEFT
  freezes it): step and peak memory, without and with gradient checkpointing;
- compile (regional, mode default): PI chunk eager against compiled, and the compile time.
Sections that would not finish inside `--budget-s` are printed as skipped; an out-of-memory
section prints OOM and the run goes on.

    bash bench/gpu.sh                        # on a GPU (H100: about 5 minutes)
    bash bench/gpu.sh --size tiny            # the same rows on CPU at the tiny size (a check)
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import time
import warnings
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).parent))
from common import timed, training_step  # noqa: E402
from finetune_memory import CAMS, features  # noqa: E402
from heads import PAPER_HEADS, PROXY_HEADS  # noqa: E402
from random_backbone import random_policy  # noqa: E402

from lerobot.policies.rtc.configuration_rtc import RTCConfig  # noqa: E402
from lerobot_vlact import make_vlact_pre_post_processors  # noqa: E402
from lerobot_vlact.policies.vlact.compile import compile_policy  # noqa: E402
from lerobot_vlact.policies.vlact.heads import CONTINUOUS_HEADS  # noqa: E402
from lerobot_vlact.policies.vlact.heads.checkpointing import enable_head_checkpointing  # noqa: E402
from lerobot_vlact.testing.host_syncs import HostSyncs  # noqa: E402

HEADS = list(CONTINUOUS_HEADS)  # FAST needs a fitted tokenizer: not benchmarked here


class Suite:
    def __init__(self, args):
        self.args = args
        self.device = "cuda" if torch.cuda.is_available() else "cpu"
        self.dtype = "bfloat16" if self.device == "cuda" else "float32"
        self.start = time.perf_counter()
        self.rows: list[tuple[str, str]] = []

    # ---- plumbing -------------------------------------------------------------------------
    def left_s(self) -> float:
        return self.args.budget_s - (time.perf_counter() - self.start)

    def section(self, name: str, needs_s: float, fn) -> None:
        if self.left_s() < needs_s:
            self.rows.append((name, f"skipped: time budget ({self.left_s():.0f} s left)"))
            return
        try:
            fn()
        except torch.cuda.OutOfMemoryError:
            self.rows.append((name, "OOM"))
        finally:
            if self.device == "cuda":
                torch.cuda.empty_cache()
        print(f"[{time.perf_counter() - self.start:6.1f} s] {name}: done", flush=True)

    def policy(self, heads: list[str], **fields):
        torch.manual_seed(0)
        attn = "flash_attention_2" if self.device == "cuda" and importlib.util.find_spec("flash_attn") else "sdpa"
        dims = PAPER_HEADS if self.args.size == "4b" else PROXY_HEADS
        policy = random_policy(self.args.size, self.device, dtype=self.dtype, embodiment="franka", chunk_size=50,
                               n_action_steps=50, flow_steps=4, attn_implementation=attn, heads=heads, **dims,
                               **features(), **fields)
        stats = {k: {"mean": torch.zeros(d), "std": torch.ones(d)}
                 for k, d in (("action", 7), ("observation.state", 8))}
        pre, _ = make_vlact_pre_post_processors(policy.config, stats)
        return policy, pre

    def batch(self, pre, size: int, actions: bool = True) -> dict:
        g = torch.Generator().manual_seed(0)
        batch = {c: torch.rand(size, 3, 224, 224, generator=g) for c in CAMS}
        batch.update(task=["pick up the black bowl"] * size, **{"observation.state": torch.randn(size, 8, generator=g)})
        if actions:
            batch.update(action=torch.randn(size, 50, 7, generator=g),
                         action_is_pad=torch.zeros(size, 50, dtype=torch.bool))
        return pre(batch)

    def autocast(self):
        return torch.autocast(self.device, dtype=getattr(torch, self.dtype), enabled=self.dtype != "float32")

    def peak_gb(self) -> str:
        """Peak allocated since `timed`'s warm-up (weights and optimizer state included)."""
        return f"{torch.cuda.max_memory_allocated() / 2**30:.1f} GB" if self.device == "cuda" else "n/a (CPU)"

    def train_row(self, name: str, model, inputs) -> None:
        optimizer = torch.optim.AdamW([p for g in model.get_optim_params() for p in g["params"]], lr=1e-5)
        model.train()
        try:
            seconds = timed(training_step(model, inputs, optimizer, self.autocast()), self.args.repeats, self.device)
            self.rows.append((name, f"{seconds:.3f} s/step, peak {self.peak_gb()}"))
        finally:
            optimizer.zero_grad(set_to_none=True)
            del optimizer

    def syncs(self, fn, policy=None) -> str:
        """Host syncs of fn (after the backbone pass when `policy` is given): the HostSyncs count,
        and on CUDA also torch.cuda.set_sync_debug_mode's."""
        marks = {}
        with HostSyncs() as counted, warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            if policy is not None:
                forward = policy.backbone.forward

                def marked(*a, **kw):
                    out = forward(*a, **kw)
                    marks.update(counted=counted.mark(), cuda=len(caught))
                    return out

                policy.backbone.forward = marked
            if self.device == "cuda":
                torch.cuda.set_sync_debug_mode("warn")
            try:
                fn()
            finally:
                if self.device == "cuda":
                    torch.cuda.set_sync_debug_mode("default")
                if policy is not None:
                    del policy.backbone.forward
        cuda = [w for w in caught[marks.get("cuda", 0):] if "synchroniz" in str(w.message)]
        calls = counted.calls[marks.get("counted", 0):]
        outside = [f"{m} {'/'.join(Path(where).parts[-2:])}" for m, where in calls if "/transformers/" not in where]
        text = f"{len(calls)} item/tolist/cpu/bool, {len(outside)} outside transformers"
        outside = sorted(set(outside))
        text += f" ({', '.join(outside)})" if outside else ""
        return text + (f"; {len(cuda)} by cuda sync debug mode" if self.device == "cuda" else "")

    # ---- sections ----------------------------------------------------------------------------
    def pretraining(self) -> None:
        policy, pre = self.policy(HEADS, freeze_vision_encoder=True, freeze_llm_layers=0.5, gradient_checkpointing=True)
        inputs = self.batch(pre, self.args.train_batch)
        name = "pre-train recipe, 3 heads, grad. checkpointing"
        self.section(name, 30, lambda: self.train_row(name, policy, inputs))
        policy.backbone.vlm.gradient_checkpointing_disable()
        enable_head_checkpointing(policy.heads, False)
        name = "pre-train recipe, 3 heads, no checkpointing"
        self.section(name, 30, lambda: self.train_row(name, policy, inputs))

        def forward_backward():
            with self.autocast():
                loss, _ = policy.forward(inputs)
            loss.backward()

        policy.train()
        self.rows.append(("host syncs, one forward + backward (3 heads)", self.syncs(forward_backward)))
        policy.zero_grad(set_to_none=True)
        self.section("chunks", 30, lambda: self.chunks(policy, pre))
        self.section("compile", 180, lambda: self.compiled(policy, pre))

    def chunks(self, policy, pre) -> None:
        policy.eval()
        obs = self.batch(pre, 1, actions=False)
        with torch.no_grad(), self.autocast():
            seconds = timed(lambda: policy._encode(obs), self.args.repeats, self.device)
        self.rows.append(("chunk: backbone pass alone", f"{seconds * 1e3:.1f} ms"))
        with torch.no_grad(), self.autocast():
            self.rows.append(("host syncs, backbone pass alone", self.syncs(lambda: policy._encode(obs))))
        rtc = RTCConfig(execution_horizon=10)
        for head in HEADS:
            policy.config.inference_head = head
            seconds = timed(lambda: policy.predict_action_chunk(obs), self.args.repeats, self.device)
            self.rows.append((f"chunk: {head}" + ("@4" if head != "oft" else ""), f"{seconds * 1e3:.1f} ms"))
            self.rows.append((f"host syncs after the backbone, {head} chunk",
                              self.syncs(lambda: policy.predict_action_chunk(obs), policy)))
            if head == "oft":
                continue
            policy.config.rtc_config = rtc
            policy.init_rtc_processor()
            prev = policy.predict_action_chunk(obs)[0, 4:]
            guided = timed(lambda: policy.predict_action_chunk(obs, inference_delay=4, prev_chunk_left_over=prev),
                           self.args.repeats, self.device)
            self.rows.append((f"chunk: {head}@4 with RTC", f"{guided * 1e3:.1f} ms (x{guided / seconds:.2f} of plain)"))
            self.rows.append((f"host syncs after the backbone, {head} chunk with RTC", self.syncs(
                lambda: policy.predict_action_chunk(obs, inference_delay=4, prev_chunk_left_over=prev), policy)))
            policy.config.rtc_config = None
            policy.init_rtc_processor()

    def compiled(self, policy, pre) -> None:
        obs = self.batch(pre, 1, actions=False)
        policy.config.inference_head = "pi"
        eager = timed(lambda: policy.predict_action_chunk(obs), self.args.repeats, self.device)
        compile_policy(policy, "default")
        start = time.perf_counter()
        policy.predict_action_chunk(obs)
        compile_s = time.perf_counter() - start
        fast = timed(lambda: policy.predict_action_chunk(obs), self.args.repeats, self.device)
        result = f"{eager * 1e3:.1f} -> {fast * 1e3:.1f} ms (x{fast / eager:.2f}; first call {compile_s:.0f} s)"
        self.rows.append(("compile: pi@4 chunk, eager -> compiled", result))

    def oft_alone(self) -> None:
        policy, pre = self.policy(["oft"], freeze_vision_encoder=True, freeze_llm_layers=0.5)
        self.train_row("pre-train recipe, OFT alone, no checkpointing", policy, self.batch(pre, self.args.train_batch))

    def lora(self) -> None:
        policy, pre = self.policy(["oft"], gradient_checkpointing=True)
        model = policy.wrap_with_peft(peft_cli_overrides={"method_type": "LORA", "r": 16})
        inputs = self.batch(pre, self.args.train_batch)
        self.train_row("LoRA r=16 + OFT, grad. checkpointing", model, inputs)
        policy.backbone.vlm.gradient_checkpointing_disable()
        self.section("LoRA r=16 + OFT, no checkpointing", 20,
                     lambda: self.train_row("LoRA r=16 + OFT, no checkpointing", model, inputs))

    def run(self) -> None:
        self.section("pre-training recipe, chunks, syncs, compile", 90, self.pretraining)
        self.section("OFT alone", 40, self.oft_alone)
        self.section("LoRA", 40, self.lora)
        name = torch.cuda.get_device_name() if self.device == "cuda" else "CPU"
        print(f"\n{name}, torch {torch.__version__}, size {self.args.size}, {self.dtype}, train batch "
              f"{self.args.train_batch}, chunk batch 1, {time.perf_counter() - self.start:.0f} s in all\n")
        print("| row | result |\n|---|---|")
        for row, value in self.rows:
            print(f"| {row} | {value} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", default="4b", choices=["tiny", "mid", "4b"])
    parser.add_argument("--train-batch", type=int, default=8)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--budget-s", type=float, default=420.0, help="stop starting sections after this")
    args = parser.parse_args()
    if args.size == "4b" and not torch.cuda.is_available():
        raise SystemExit("bench/gpu_suite.py --size 4b needs a CUDA GPU; use --size tiny to check it on CPU")
    Suite(args).run()


if __name__ == "__main__":
    main()
