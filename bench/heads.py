"""Cost of multi-head co-supervision: training step per head set, inference latency per head,
real-time chunking on against off, and torch.compile on against off.

Side by side in one process on one backbone size, reported as ratios to the OFT-only figure
(RTC: to its own head's plain chunk; compile: to the eager figure).
CPU proxy: the "mid" backbone (27M) with heads sized so that each head's parameter count
relative to the backbone matches the paper's 4B configuration (printed for both, the 4B one
counted on the meta device). `--size 4b` (GPU only) uses Qwen3-VL-4B's dimensions and the
paper's head sizes.

    .venv/bin/python bench/heads.py                  # CPU proxy
    .venv/bin/python bench/heads.py --size 4b        # on a GPU
    .venv/bin/python bench/heads.py --no-compile     # skip the compile row (minutes of compiling)
    .venv/bin/python bench/heads.py --only-rtc-compile   # only the RTC and compile rows
    .venv/bin/python bench/heads.py --fast --no-compile  # and the FAST rows: [fast], all four heads

FAST's tokenizer is fitted on smooth random chunks (a sum of low-frequency cosines per dim). Its
inference time grows with the tokens greedy decoding emits before the end token (at most chunk x
dims + 1); an untrained head stops wherever its random weights first pick that token, so the
tokens decoded per chunk are printed beside the latency.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import torch
from lerobot.configs.types import FeatureType, PolicyFeature
from lerobot.policies.rtc.configuration_rtc import RTCConfig

from lerobot_vlact import VLActConfig, VLActPolicy, make_vlact_pre_post_processors
from lerobot_vlact.policies.vlact.heads import CONTINUOUS_HEADS, FLOW_HEADS, HEADS
from lerobot_vlact.policies.vlact.heads.fast_tokenizer import FastTokenizer
from lerobot_vlact.testing.tiny_backbone import make_config, make_tiny_backbone, make_tokenizer

sys.path.insert(0, str(Path(__file__).parent))
from common import interleaved, timed, training_step  # noqa: E402

CAMS = ("observation.images.image", "observation.images.image2")
PAPER_HEADS = dict(oft_hidden_dim=5120, pi_width=1024, pi_depth=28, pi_heads=16, pi_mlp_dim=3072,
                   gr00t_width=768, gr00t_depth=16, gr00t_heads=12)
PROXY_HEADS = dict(oft_hidden_dim=384, pi_width=256, pi_depth=3, pi_heads=4, pi_mlp_dim=768, pi_kv_heads=2, pi_head_dim=64,
                   gr00t_width=128, gr00t_depth=4, gr00t_heads=4)
HEAD_SETS = (*([name] for name in CONTINUOUS_HEADS), list(CONTINUOUS_HEADS))
FAST_HEAD_SETS = (["fast"], [*CONTINUOUS_HEADS, "fast"])  # with --fast


def policy_config(vlm: str, heads: list[str], head_dims: dict, device: str, dtype: str, **extra) -> VLActConfig:
    return VLActConfig(
        vlm_name_or_path=vlm, device=device, dtype=dtype, heads=heads, embodiment="franka",
        chunk_size=50, n_action_steps=50, **head_dims, **extra,
        input_features={**{c: PolicyFeature(FeatureType.VISUAL, (3, 224, 224)) for c in CAMS},
                        "observation.state": PolicyFeature(FeatureType.STATE, (8,))},
        output_features={"action": PolicyFeature(FeatureType.ACTION, (7,))},
    )


def param_ratios(size: str, head_dims: dict) -> dict[str, float]:
    """Parameters of each head / parameters of the backbone, built on the meta device."""
    with torch.device("meta"):
        from transformers import Qwen3VLForConditionalGeneration

        vlm = Qwen3VLForConditionalGeneration._from_config(make_config(make_tokenizer(), size))
        backbone = sum(p.numel() for p in vlm.parameters())
        hidden = vlm.config.text_config.hidden_size
        config = policy_config("unused", ["oft"], head_dims, "cpu", "float32")
        return {name: sum(p.numel() for p in spec.build(config, hidden, 8, 1).parameters()) / backbone
                for name, spec in HEADS.items() if name in CONTINUOUS_HEADS}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", default="mid", choices=["tiny", "mid", "4b"])
    parser.add_argument("--batch-size", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--dtype", default=None, help="default: bfloat16 on GPU, float32 on CPU")
    parser.add_argument("--rtc-delay", type=int, default=4, help="inference_delay of the RTC row")
    parser.add_argument("--no-compile", action="store_true", help="skip the compile on/off row")
    parser.add_argument("--only-rtc-compile", action="store_true", help="skip the head-set rows")
    parser.add_argument("--fast", action="store_true", help="add the FAST rows (a tokenizer fitted here)")
    args = parser.parse_args()
    device = "cuda" if torch.cuda.is_available() else "cpu"
    dtype = args.dtype or ("bfloat16" if device == "cuda" else "float32")
    head_dims = PAPER_HEADS if args.size == "4b" else PROXY_HEADS
    print(f"device={device} dtype={dtype} size={args.size} batch={args.batch_size} chunk=50 "
          f"threads={torch.get_num_threads()}")
    print("head/backbone params, paper 4B:", {k: round(v, 4) for k, v in param_ratios("4b", PAPER_HEADS).items()})
    print(f"head/backbone params, {args.size}:", {k: round(v, 4) for k, v in param_ratios(args.size, head_dims).items()})

    with tempfile.TemporaryDirectory() as tmp:
        vlm = str(make_tiny_backbone(tmp, size=args.size))
        # smooth actions, as robots' are: FAST's token count (its cost) depends on it; the other heads' does not
        batch = {c: torch.rand(args.batch_size, 3, 224, 224) for c in CAMS}
        batch.update(action=smooth_chunks(args.batch_size, seed=1), task=["pick up the black bowl"] * args.batch_size,
                     action_is_pad=torch.zeros(args.batch_size, 50, dtype=torch.bool))
        batch["observation.state"] = torch.randn(args.batch_size, 8)
        stats = {k: {"mean": torch.zeros(d), "std": torch.ones(d)} for k, d in (("action", 7), ("observation.state", 8))}
        autocast = torch.autocast(device, dtype=getattr(torch, dtype), enabled=dtype != "float32")
        fast = {"fast_tokenizer_path": str(fit_fast_tokenizer(Path(tmp) / "fast"))} if args.fast else {}
        if args.fast:  # the batch's actions are normalised with mean 0, std 1: FAST encodes them as they are
            tokens = FastTokenizer.load(fast["fast_tokenizer_path"]).encode(batch["action"].numpy())
            print(f"fast: {sum(map(len, tokens)) / len(tokens):.1f} tokens a training chunk (50 x 7 actions)")
        train, infer, rtc = {}, {}, {}
        head_sets = (*HEAD_SETS, *(FAST_HEAD_SETS if args.fast else ()))
        for heads in [*([name] for name in FLOW_HEADS), HEAD_SETS[-1]] if args.only_rtc_compile else head_sets:
            torch.manual_seed(0)
            config = policy_config(vlm, heads, head_dims, device, dtype, **(fast if "fast" in heads else {}))
            policy = VLActPolicy(config).to(device)
            pre, _ = make_vlact_pre_post_processors(config, stats)
            inputs = pre(dict(batch))
            optimizer = torch.optim.AdamW(policy.get_optim_params(), lr=1e-5)

            if not args.only_rtc_compile:
                train["+".join(heads)] = timed(training_step(policy, inputs, optimizer, autocast), args.repeats, device)
            if len(heads) == 1 and not args.only_rtc_compile:
                policy.eval()
                for steps in (4, 10) if heads[0] in FLOW_HEADS else (None,):
                    if steps:
                        policy.heads[heads[0]].steps = steps
                    key = heads[0] + (f"@{steps}" if steps else "")
                    lengths = decoded_lengths(policy.heads["fast"]) if heads[0] == "fast" else None
                    infer[key] = timed(lambda: policy.predict_action_chunk(inputs), args.repeats, device)
                    if lengths is not None:
                        fast_tokens = sum(lengths) / len(lengths)
            if len(heads) == 1 and heads[0] in FLOW_HEADS:
                policy.eval()
                rtc[heads[0]] = rtc_latency(policy, inputs, args.rtc_delay, args.repeats, device)
            del policy, optimizer
        compiled = None if args.no_compile else compile_on_off(vlm, head_dims, device, dtype, inputs, autocast, args)
    if train:
        print("training step (s, ratio to oft):")
        for key, value in train.items():
            print(f"  {key:16s} {value:8.4f}  x{value / train['oft']:.3f}")
        print("predict_action_chunk (s, ratio to oft):")
        for key, value in infer.items():
            print(f"  {key:16s} {value:8.4f}  x{value / infer['oft']:.3f}")
        if "fast" in infer:
            print(f"  (fast: {fast_tokens:.1f} tokens decoded a chunk, at most 50 x 7 + the end token)")
    print(f"RTC chunk at 4 steps, delay {args.rtc_delay} (s, plain -> rtc, ratio to its own plain chunk):")
    for key, (plain, guided) in rtc.items():
        print(f"  {key:16s} {plain:8.4f} -> {guided:8.4f}  x{guided / plain:.3f}")
    if compiled:
        print(f"compile (oft+pi+gr00t; compile_mode=default; first call {compiled.pop('compile_s'):.1f} s) "
              "(s, eager -> compiled, ratio):")
        for key, (eager, fast) in compiled.items():
            print(f"  {key:16s} {eager:8.4f} -> {fast:8.4f}  x{fast / eager:.3f}")


def smooth_chunks(n: int, seed: int) -> torch.Tensor:
    """(n, 50, 7) smooth random action chunks: per dim a sum of three low-frequency cosines."""
    generator = torch.Generator().manual_seed(seed)
    steps = torch.linspace(0, torch.pi, 50)[None, :, None, None]
    amplitude = torch.randn(n, 1, 7, 3, generator=generator) / torch.arange(1, 4)
    return (amplitude * torch.cos(steps * torch.arange(3))).sum(-1)


def fit_fast_tokenizer(folder: Path) -> Path:
    """A FAST tokenizer of (50, 7) chunks fitted on 256 smooth random chunks."""
    return FastTokenizer.fit(smooth_chunks(256, seed=0).numpy(), vocab_size=1024).save(folder)


def decoded_lengths(head) -> list[int]:
    """The lengths of the token sequences that `head` decodes from now on (its tokenizer's decode, wrapped)."""
    lengths, decode = [], head.tokenizer.decode

    def counting(tokens):
        lengths.extend(len(ids) for ids in tokens)
        return decode(tokens)

    head.tokenizer.decode = counting
    return lengths


def rtc_latency(policy, inputs: dict, delay: int, repeats: int, device: str) -> tuple[float, float]:
    """(plain, RTC) chunk latency at 4 Euler steps, timed in alternation; the previous chunk is
    the plain one, shifted by the delay."""
    policy.heads[policy.config.active_inference_head].steps = 4
    policy.config.rtc_config = RTCConfig(execution_horizon=10)
    policy.init_rtc_processor()
    prev = policy.predict_action_chunk(inputs)[0, delay:]
    times = interleaved({
        "plain": lambda: policy.predict_action_chunk(inputs),
        "rtc": lambda: policy.predict_action_chunk(inputs, inference_delay=delay, prev_chunk_left_over=prev),
    }, repeats, device)
    policy.config.rtc_config = None
    policy.init_rtc_processor()
    return times["plain"], times["rtc"]


def compile_on_off(vlm, head_dims, device, dtype, inputs, autocast, args) -> dict:
    """Training step of the three heads and the PI chunk at 4 steps, eager against compiled (same
    weights), timed in alternation after compiling."""
    policies, steps = {}, {}
    for name in ("eager", "compiled"):
        torch.manual_seed(0)
        config = policy_config(vlm, list(HEAD_NAMES), head_dims, device, dtype, inference_head="pi",
                               flow_steps=4, compile_model=name == "compiled")
        policies[name] = VLActPolicy(config).to(device)
        optimizer = torch.optim.AdamW(policies[name].get_optim_params(), lr=0.0)  # weights stay equal
        steps[name] = training_step(policies[name], inputs, optimizer, autocast)
    start = time.perf_counter()
    steps["compiled"]()
    policies["compiled"].eval().predict_action_chunk(inputs)
    out = {"compile_s": time.perf_counter() - start}
    for policy in policies.values():
        policy.train()
    step_s = interleaved(steps, args.repeats, device)
    for policy in policies.values():
        policy.eval()
    chunk_s = interleaved({k: (lambda p=p: p.predict_action_chunk(inputs)) for k, p in policies.items()},
                          args.repeats, device)
    out["step oft+pi+gr00t"] = (step_s["eager"], step_s["compiled"])
    out["chunk pi@4"] = (chunk_s["eager"], chunk_s["compiled"])
    return out

if __name__ == "__main__":
    main()
