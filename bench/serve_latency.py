"""Latency per action chunk through vlact-policy-server (LeRobot's async PolicyServer over gRPC on localhost)
against the policy alone on the same observation, per inference head.

A tiny random backbone on CPU (lerobot_vlact/testing/tiny_backbone.py), LIBERO-shaped inputs (two
cameras, 8-dim state, 7-dim actions, chunk 50) and small heads: the figure is the serving path's
cost (pickling, gRPC, LeRobot's observation helpers, the per-action postprocessing) beside a small
model's inference, not a real backbone's latency. "served" is one client round trip: SendObservations
then GetActions, as LeRobot's robot_client makes them; "policy" is preprocessor -> predict_action_chunk
-> postprocessor in this process, on the observation the server receives. The server's own split comes
from the times LeRobot's PolicyServer logs per chunk: "server predict" (raw observation -> postprocessed
chunk, `_predict_action_chunk`) and "+ pickle" (that and pickling the TimedAction list, in GetActions).

    .venv/bin/python bench/serve_latency.py            # table
    .venv/bin/python bench/serve_latency.py --json     # and docs/results/serve_latency.json
"""

from __future__ import annotations

import argparse
import json
import os
import pickle  # nosec: the size of LeRobot's pickled messages
import platform
import re
import shutil
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch
from lerobot.configs.types import FeatureType, PolicyFeature
from lerobot.policies.factory import make_pre_post_processors

from lerobot_vlact import VLActConfig, VLActPolicy, make_vlact_pre_post_processors
from lerobot_vlact.serving.recorded_client import RecordedClient, policy_batch, raw_observation, robot_features
from lerobot_vlact.testing.tiny_backbone import make_tiny_backbone

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "docs" / "results" / "serve_latency.json"
CAMS = ("observation.images.image", "observation.images.image2")
STATE_NAMES = [f"state_{i}" for i in range(8)]
HEAD_DIMS = dict(oft_hidden_dim=64, pi_width=32, pi_depth=2, pi_heads=4, pi_mlp_dim=64, pi_kv_heads=2,
                 pi_head_dim=8, gr00t_width=32, gr00t_depth=2, gr00t_heads=4)


def save_checkpoint(vlm: str, head: str, size: int, chunk: int, folder: Path) -> Path:
    """A random VLAct with one head, saved with its processors (identity-like stats)."""
    torch.manual_seed(0)
    config = VLActConfig(
        vlm_name_or_path=vlm, device="cpu", dtype="float32", heads=[head], embodiment="franka",
        chunk_size=chunk, n_action_steps=chunk, image_size=(size, size), **HEAD_DIMS,
        input_features={**{c: PolicyFeature(FeatureType.VISUAL, (3, size, size)) for c in CAMS},
                        "observation.state": PolicyFeature(FeatureType.STATE, (8,))},
        output_features={"action": PolicyFeature(FeatureType.ACTION, (7,))},
    )
    stats = {"observation.state": {"mean": torch.zeros(8), "std": torch.ones(8)},
             "action": {"mean": torch.zeros(7), "std": torch.ones(7)}}
    for part in (VLActPolicy(config), *make_vlact_pre_post_processors(config, stats)):
        part.save_pretrained(folder)
    return folder


def observations(features: dict, size: int, count: int) -> list[dict]:
    """`count` robot observations with random cameras and state (each differs, so none is skipped)."""
    g = torch.Generator().manual_seed(0)
    frames = [{**{c: torch.rand(3, size, size, generator=g) for c in CAMS},
               "observation.state": torch.randn(8, generator=g)} for _ in range(count)]
    return [raw_observation(f, features, "put the bowl on the plate") for f in frames]


def policy_alone(checkpoint: Path, raws: list[dict], features: dict) -> list[float]:
    """Seconds of pre -> predict_action_chunk -> post per observation, in this process."""
    policy = VLActPolicy.from_pretrained(checkpoint)
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(checkpoint))
    seconds = []
    for raw in raws:
        start = time.perf_counter()
        post(policy.predict_action_chunk(pre(policy_batch(raw, features))))
        seconds.append(time.perf_counter() - start)
    return seconds


def served(client: RecordedClient, raws: list[dict], timesteps: list[int]) -> tuple[list[float], int]:
    """Seconds of one SendObservations + GetActions round trip per observation; actions per chunk."""
    seconds, length = [], 0
    for timestep, raw in zip(timesteps, raws):
        start = time.perf_counter()
        _, actions = client.chunk(raw, timestep)
        seconds.append(time.perf_counter() - start)
        length = len(actions)
    return seconds, length


def server_times(log: str) -> tuple[dict[int, float], dict[int, float]]:
    """Per observation timestep, the seconds LeRobot's server logged: `_predict_action_chunk`'s
    "Observation N | Total time" and GetActions' "Action chunk #N generated | Total time"."""
    def read(pattern: str) -> dict[int, float]:
        return {int(t): float(v) / 1000 for t, v in re.findall(pattern, log)}

    return (read(r"Observation (\d+) \| Total time: ([\d.]+)ms"),
            read(r"Action chunk #(\d+) generated \| Total time: ([\d.]+)ms"))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def provenance() -> dict:
    def git(*args):
        return subprocess.run(["git", "-C", str(REPO), *args], capture_output=True, text=True).stdout.rstrip("\n")

    return {"machine": {"host": platform.node(), "platform": platform.platform(), "processor": platform.processor(),
                        "cpus": os.cpu_count(), "torch_threads": torch.get_num_threads(), "python": platform.python_version(),
                        "torch": torch.__version__},
            "command": " ".join([Path(sys.executable).name, *sys.argv]),
            "commit": git("rev-parse", "HEAD"),
            "dirty_files": git("status", "--porcelain", "--", "bench", "lerobot_vlact").splitlines()}


def median_ms(seconds: list[float]) -> float:
    return 1000 * statistics.median(seconds)


def p90_ms(seconds: list[float]) -> float:
    return 1000 * statistics.quantiles(seconds, n=10)[8]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--heads", nargs="+", default=["oft", "pi", "gr00t"])
    parser.add_argument("--chunks", type=int, default=20, help="timed chunks per head (after 2 warm-up ones)")
    parser.add_argument("--chunk-size", type=int, default=50)
    parser.add_argument("--image", type=int, default=224, help="camera height and width")
    parser.add_argument("--json", action="store_true", help=f"also write {RESULTS.relative_to(REPO)}")
    args = parser.parse_args()

    work = Path(tempfile.mkdtemp(prefix="vlact_serve_"))
    vlm = str(make_tiny_backbone(work / "vlm"))
    features = robot_features({"observation.state": {"names": STATE_NAMES},
                               **{c: {"dtype": "image", "shape": (args.image, args.image, 3)} for c in CAMS}})
    raws = observations(features, args.image, args.chunks + 2)
    port = free_port()
    server = subprocess.Popen([sys.executable, "-m", "lerobot_vlact.serving.policy_server", "--host=127.0.0.1",
                               f"--port={port}", "--inference_latency=0"], cwd=work,
                              stdout=(work / "server.log").open("w"), stderr=subprocess.STDOUT)
    rows, timed_steps = [], {}
    try:
        client = RecordedClient(f"127.0.0.1:{port}", timeout=300)
        for index, head in enumerate(args.heads):
            checkpoint = save_checkpoint(vlm, head, args.image, args.chunk_size, work / head)
            client.start(str(checkpoint), features, actions_per_chunk=args.chunk_size)
            timesteps = [10_000 * index + 100 * i for i in range(len(raws))]  # unique per head: the log's keys
            trips, length = served(client, raws, timesteps)
            alone = policy_alone(checkpoint, raws, features)
            trips, alone, timed_steps[head] = trips[2:], alone[2:], timesteps[2:]  # after the warm-up
            rows.append({"head": head, "actions_per_chunk": length, "policy_ms": median_ms(alone),
                         "served_ms": median_ms(trips), "served_p90_ms": p90_ms(trips),
                         "overhead_ms": median_ms(trips) - median_ms(alone)})
        client.close()
    finally:
        server.terminate()
        server.wait(timeout=60)
    predicted, answered = server_times((work / "server.log").read_text())
    for row in rows:
        steps = timed_steps[row["head"]]
        row["server_predict_ms"] = median_ms([predicted[t] for t in steps])
        row["server_predict_pickle_ms"] = median_ms([answered[t] for t in steps])
    shutil.rmtree(work)
    observation_kb = len(pickle.dumps(raws[0])) / 1024
    print(f"tiny backbone on CPU, {len(CAMS)} cameras {args.image}x{args.image}, chunk {args.chunk_size}, "
          f"{args.chunks} chunks per head, observation {observation_kb:.0f} KiB pickled, torch threads "
          f"{torch.get_num_threads()}")
    print("| head | actions per chunk | policy alone | server predict | + pickle | served round trip | "
          "served p90 | round trip - policy |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['head']} | {r['actions_per_chunk']} | {r['policy_ms']:.1f} | {r['server_predict_ms']:.1f} | "
              f"{r['server_predict_pickle_ms']:.1f} | {r['served_ms']:.1f} | {r['served_p90_ms']:.1f} | "
              f"{r['overhead_ms']:.1f} |")
    print("(milliseconds per chunk, medians unless p90; load average at the end "
          f"{', '.join(f'{x:.1f}' for x in os.getloadavg())})")
    if args.json:
        RESULTS.parent.mkdir(parents=True, exist_ok=True)
        record = {**provenance(), "load_average": os.getloadavg(), "image": args.image, "chunk_size": args.chunk_size, "chunks": args.chunks,
                  "observation_kib": observation_kb, "rows": rows}
        RESULTS.write_text(json.dumps(record, indent=2) + "\n")
        print(f"wrote {RESULTS.relative_to(REPO)}")


if __name__ == "__main__":
    main()
