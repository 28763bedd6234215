"""Mixture build throughput on a DROID-shaped source, side by side in one run (docs/benchmarks.md).

The source is generated once under --out: DROID's shape (3 video cameras at 180x320, 15 fps,
7-dim delta actions, an 8-dim state), --episodes episodes of --steps frames, recorded with
LeRobot's writer (libsvtav1, its defaults); frames are a smooth moving scene with mild noise.
A copy of it with the cameras already at 224x224 is recorded the same way, and a small one
with the first --old-episodes episodes. Each run is its own process, timed end to end (start-up
included; the builder also prints its plan / shards / finish seconds), its CPU time and peak RSS
per process polled with psutil every 0.1 s:
- `vlact-build-mixture --workers 1` and `2`: (a) resizing 180x320 -> 224x224, (b) cameras
  already at 224x224 (streams copied); both with 1 worker pinned to one core (`taskset -c 0`:
  the rate per core, used for the projection to 27M frames on 64 cores); (a) on the small
  source (RSS against source size);
- the old per-frame builder (`dataset[index]`, PNG images) from git commit --old-commit, on the
  small source (at its few frames/s the full source would take most of the run);
- `lerobot-edit-dataset --operation.type merge` of the source (LeRobot's anchor) and `cp -r`.
Then the (a) mixture through stock `lerobot-train` (tiny backbone, --train-steps steps, batch 8)
with 0 and 2 dataloader workers: `data_s` against `updt_s` from its log.

With `--codecs h264,h264:ultrafast,libsvtav1` it runs only the codec sweep instead: per entry
(the mixture file's `video_codec`, and after a colon its `video_preset`), build (a) with
`--workers 1` and one episode per shard, or `--sweep-workers` and `--sweep-shard-episodes` (frames/s end to end and in the shard phase, CPU time, bytes per frame), then the training-time decode cost of that mixture: `LeRobotDataset`
`__getitem__` (LeRobot's video decoder, 3 cameras) over --decode-samples random frames in a fresh
process, after 5 warm-up reads.

With `--sizes 2400,7200` it runs only the start-up / steady-rate split instead: a source of each
size (frames, in episodes of --steps) recorded as above, built with the first --codecs entry
(default h264:ultrafast), `--sweep-workers` workers and the builder's default shard size (or
`--sweep-shard-episodes`), --repeats times, alternating with the builder of `--before` (a checkout
of this repository, e.g. `git worktree add /tmp/mix_before HEAD`) when given. Each run is a fresh
process timed end to end; the line through the two sizes' best times (of the repeats: the run the
machine's other jobs slowed least) gives the start-up (its intercept at 0 frames) and the steady
rate (1 / its slope, frames/s); the same line through the processes' CPU seconds gives the
start-up's CPU and the marginal CPU per frame; the bytes ratio is the mixture's folder against the
source's.

    .venv/bin/python bench/mixture_build.py
    .venv/bin/python bench/mixture_build.py --codecs libsvtav1,h264,h264:ultrafast --episodes 4 --steps 150
    .venv/bin/python bench/mixture_build.py --sizes 2400,7200 --codecs h264:ultrafast --sweep-workers 2 \
        --before /tmp/mix_before --repeats 2
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tarfile
import threading
import time
from pathlib import Path

import numpy as np

BIN = Path(sys.executable).parent
REPO = Path(__file__).resolve().parents[1]
CAMERAS = ["observation.images.exterior_image_1_left", "observation.images.exterior_image_2_left",
           "observation.images.wrist_image_left"]
TARGETS = [f"observation.images.cam{i}" for i in range(3)]
FPS, DROID_FRAMES, CORES = 15, 27_000_000, 64


def scene(step: int, camera: int, size: tuple[int, int], rng) -> np.ndarray:
    """A smooth scene (gradient, two moving discs) plus mild sensor noise, (H, W, 3) uint8."""
    height, width = size
    y, x = np.mgrid[0:height, 0:width] / max(height, width)
    image = np.stack([80 + 60 * x + 20 * camera, 90 + 50 * y, 120 - 40 * x * y], axis=-1)
    for k, colour in enumerate(([200, 40, 40], [40, 160, 220])):
        cy = 0.3 + 0.2 * np.sin(0.05 * step + k + camera)
        cx = 0.5 + 0.3 * np.cos(0.04 * step + 2 * k)
        image[(y - cy) ** 2 + (x - cx) ** 2 < 0.01 + 0.005 * k] = colour
    return (image + rng.normal(0, 3, image.shape)).clip(0, 255).astype(np.uint8)


def record_source(root: Path, episodes: int, steps: int, size: tuple[int, int]) -> Path:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    if (root / "meta" / "info.json").is_file():
        return root
    features = {c: {"dtype": "video", "shape": (*size, 3), "names": ["height", "width", "channels"]} for c in CAMERAS}
    features["observation.state"] = {"dtype": "float32", "shape": (8,), "names": None}
    features["action"] = {"dtype": "float32", "shape": (7,), "names": None}
    dataset = LeRobotDataset.create(repo_id=f"local/{root.name}", fps=FPS, features=features, root=root,
                                    robot_type="franka", streaming_encoding=True, encoder_queue_maxsize=steps + 1)
    rng = np.random.default_rng(0)
    for episode in range(episodes):
        actions = np.zeros((steps, 7), dtype=np.float32)
        actions[:, :3] = rng.normal(0, 0.1 / FPS, (steps, 3))  # ~0.1 m/s, ~0.3 rad/s: DROID's deltas per step
        actions[:, 3:6] = rng.normal(0, 0.3 / FPS, (steps, 3))
        actions[:, 6] = np.arange(steps) >= int(0.8 * steps)
        for step in range(steps):
            frame = {c: scene(episode * steps + step, i, size, rng) for i, c in enumerate(CAMERAS)}
            state = np.concatenate([actions[step], [0.0]]).astype(np.float32)
            dataset.add_frame({**frame, "task": "put the marker in the cup", "action": actions[step],
                               "observation.state": state})
        dataset.save_episode()
    dataset.finalize()
    return root


def timed_run(cmd: list[str], env: dict | None = None, cwd: Path | None = None) -> dict:
    """Wall seconds, CPU seconds of the process tree (polled), output, peak RSS (MB) of the process and its largest
    descendant."""
    import psutil

    start = time.perf_counter()
    process = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env, cwd=cwd)
    handle, peaks, cpu = psutil.Process(process.pid), {}, {}
    output = []
    reader = threading.Thread(target=lambda: output.extend(process.stdout), daemon=True)
    reader.start()
    while process.poll() is None:
        try:
            for proc in [handle, *handle.children(recursive=True)]:
                with proc.oneshot():
                    peaks[proc.pid] = max(peaks.get(proc.pid, 0), proc.memory_info().rss / 2**20)
                    times = proc.cpu_times()
                    cpu[proc.pid] = times.user + times.system
        except psutil.Error:
            pass
        time.sleep(0.1)
    seconds = time.perf_counter() - start
    reader.join()
    text = "".join(output)
    if process.returncode:
        raise SystemExit(f"{' '.join(cmd)} exited {process.returncode}:\n{text[-4000:]}")
    main = peaks.pop(process.pid, 0.0)
    return {"seconds": seconds, "cpu_s": sum(cpu.values()), "output": text, "rss_main_mb": main,
            "rss_child_mb": max(peaks.values(), default=0.0)}


def folder_bytes(root: Path) -> int:
    return sum(p.stat().st_size for p in root.rglob("*") if p.is_file())


def mixture_yaml(path: Path, source: Path, root: Path, old: bool = False, video_codec: str | None = None,
                 video_preset: str | None = None, shard_episodes: int | None = 1) -> Path:
    data = {"repo_id": "local/bench_mixture", "root": str(root), "image_size": [224, 224], "chunk_size": 50,
            "cameras": TARGETS, "sources": [{"root": str(source), "embodiment": "franka",
                                              "cameras": dict(zip(CAMERAS, TARGETS))}]}
    if not old and shard_episodes is not None:  # None: the builder's default
        data["shard_episodes"] = shard_episodes
    if video_codec:
        data["video_codec"] = video_codec
    if video_preset:
        data["video_preset"] = int(video_preset) if video_preset.isdigit() else video_preset
    path.write_text(json.dumps(data))  # JSON is YAML
    return path


def old_builder(commit: str, into: Path) -> Path:
    """The builder of `commit` (its lerobot_vlact package), unpacked from git."""
    if not (into / "lerobot_vlact").is_dir():
        into.mkdir(parents=True, exist_ok=True)
        archive = subprocess.run(["git", "-C", str(REPO), "archive", commit, "lerobot_vlact"], check=True,
                                 capture_output=True).stdout
        (into / "old.tar").write_bytes(archive)
        with tarfile.open(into / "old.tar") as tar:
            tar.extractall(into, filter="data")
    return into


def train_log(mixture: Path, backbone: Path, out: Path, workers: int, steps: int) -> dict:
    shutil.rmtree(out, ignore_errors=True)
    run = timed_run([str(BIN / "lerobot-train"), "--policy.type=vlact", f"--policy.vlm_name_or_path={backbone}",
                     "--policy.dtype=float32", "--policy.device=cpu", "--policy.push_to_hub=false",
                     "--policy.chunk_size=50", "--policy.n_action_steps=50", "--policy.heads=[oft]",
                     "--dataset.repo_id=local/bench_mixture", f"--dataset.root={mixture}", f"--output_dir={out}",
                     f"--steps={steps}", "--batch_size=8", f"--num_workers={workers}", "--log_freq=1",
                     f"--save_freq={steps}", "--wandb.enable=false"])
    rows = [(float(u), float(d)) for u, d in re.findall(r"updt_s:([\d.]+) data_s:([\d.]+)", run["output"])]
    rows = rows[2:]  # first steps: worker start-up and warm-up
    return {"updt_s": float(np.mean([u for u, _ in rows])), "data_s": float(np.mean([d for _, d in rows])),
            "steps_logged": len(rows)}


DECODE_SCRIPT = """
import json, sys, time
import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.utils.import_utils import get_safe_default_video_backend
dataset = LeRobotDataset("local/bench_mixture", root=sys.argv[1])
indices = np.random.default_rng(0).integers(0, len(dataset), int(sys.argv[2]) + 5)
for i in indices[:5]:
    dataset[int(i)]
start, cpu = time.perf_counter(), time.process_time()
for i in indices[5:]:
    dataset[int(i)]
n = len(indices) - 5
print(json.dumps({"ms_per_sample": (time.perf_counter() - start) / n * 1e3,
                  "cpu_ms_per_sample": (time.process_time() - cpu) / n * 1e3,
                  "backend": get_safe_default_video_backend()}))
"""


def codec_sweep(out: Path, source: Path, frames: int, codecs: list[str], samples: int, workers: int,
                shard_episodes: int) -> dict:
    """Per codec: the (a) build with `--workers` and its mixture's decode cost per sample (see the module)."""
    results = {}
    for name in codecs:
        codec, _, preset = name.partition(":")
        root = out / f"mix_codec_{codec}_{preset}"
        shutil.rmtree(root, ignore_errors=True)
        spec = mixture_yaml(out / f"codec_{codec}_{preset}.yaml", source, root, video_codec=codec, video_preset=preset,
                            shard_episodes=shard_episodes)
        run = timed_run([str(BIN / "vlact-build-mixture"), str(spec), "--workers", str(workers)])
        timings = run["output"].split("seconds: ")[-1]
        phases = {k: float(v) for k, v in re.findall(r"(plan|shards|finish) ([\d.]+)", timings)}
        decode = timed_run([sys.executable, "-c", DECODE_SCRIPT, str(root), str(samples)])
        results[name] = {"frames": frames, "workers": workers, "shard_episodes": shard_episodes, "seconds": run["seconds"], "frames_per_s": frames / run["seconds"],
                          "shard_frames_per_s": frames / phases["shards"], "phases_s": phases,
                          "cpu_ms_per_frame": run["cpu_s"] / frames * 1e3,
                          "bytes_per_frame": folder_bytes(root / "videos") / frames,
                          "decode": json.loads(decode["output"].strip().splitlines()[-1])}
    return results


BUILD = "import sys; from lerobot_vlact.data.mixture.cli import main; main(sys.argv[1:])"


def size_split(out: Path, sizes: list[int], steps: int, codec: str, workers: int, shard_episodes: int | None,
               repeats: int, before: Path | None) -> dict:
    """Start-up and steady rate of the builder (and of `before`'s), from end-to-end runs at two sizes (see the
    module); the runs alternate builder, size and repeat so that a change in the machine's load hits both."""
    name, _, preset = codec.partition(":")
    sources = {n: record_source(out / f"droid_{n // steps}x{steps}", n // steps, steps, (180, 320)) for n in sizes}
    builders = {"after": REPO, **({"before": before.absolute()} if before else {})}
    runs: dict = {b: {n: [] for n in sizes} for b in builders}
    for repeat in range(repeats):
        for n in sizes:
            for builder, code in builders.items():
                root = out / f"mix_split_{builder}_{n}"
                shutil.rmtree(root, ignore_errors=True)
                spec = mixture_yaml(out / f"split_{n}.yaml", sources[n], root, video_codec=name, video_preset=preset,
                                    shard_episodes=shard_episodes)
                run = timed_run([sys.executable, "-c", BUILD, str(spec), "--workers", str(workers)],
                                env={**os.environ, "PYTHONPATH": str(code)}, cwd=code)  # cwd: that checkout's package
                phases = {k: float(v) for k, v in re.findall(r"(plan|shards|finish) ([\d.]+)",
                                                              run["output"].split("seconds: ")[-1])}
                runs[builder][n].append({"seconds": run["seconds"], "cpu_s": run["cpu_s"], "phases_s": phases,
                                         "bytes_ratio": folder_bytes(root) / folder_bytes(sources[n])})
                print(f"{builder} {n} frames, run {repeat + 1}: {run['seconds']:.1f} s, phases {phases}", flush=True)
    results = {}
    small, large = sizes
    for builder, by_size in runs.items():
        best = {n: min(r["seconds"] for r in by_size[n]) for n in sizes}  # the run the other jobs slowed least
        cpu = {n: min(r["cpu_s"] for r in by_size[n]) for n in sizes}
        slope = (best[large] - best[small]) / (large - small)
        results[builder] = {
            "steady_frames_per_s": 1 / slope, "startup_s": best[small] - small * slope,
            "cpu_ms_per_frame_marginal": 1e3 * (cpu[large] - cpu[small]) / (large - small),
            "cpu_s_startup": cpu[small] - small * (cpu[large] - cpu[small]) / (large - small),
            **{f"{n}": {"seconds_best": best[n], "frames_per_s": n / best[n], "runs": by_size[n]} for n in sizes}}
    if before:
        results["after_over_before"] = {k: results["after"][k] / results["before"][k]
                                        for k in ("steady_frames_per_s", "startup_s")}
    return results


def print_split(results: dict, sizes: list[int]) -> None:
    print("| builder | " + " | ".join(f"{n:,} frames: s (frames/s)" for n in sizes)
          + " | start-up (s) | steady frames/s | start-up CPU (s) | marginal CPU ms / frame | bytes / source |")
    print("|---" * (len(sizes) + 6) + "|")
    for builder in ("before", "after"):
        if builder not in results:
            continue
        r = results[builder]
        cells = [f"{r[str(n)]['seconds_best']:.1f} ({r[str(n)]['frames_per_s']:.1f})" for n in sizes]
        ratio = max(x["bytes_ratio"] for n in sizes for x in r[str(n)]["runs"])
        print(f"| {builder} | " + " | ".join(cells) + f" | {r['startup_s']:.1f} | {r['steady_frames_per_s']:.1f} | "
              f"{r['cpu_s_startup']:.1f} | {r['cpu_ms_per_frame_marginal']:.2f} | {ratio:.2f}x |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("/tmp/vlact_mixture_bench"))
    parser.add_argument("--episodes", type=int, default=8)
    parser.add_argument("--steps", type=int, default=300, help="frames per episode (DROID: 27M frames / 92k episodes)")
    parser.add_argument("--old-episodes", type=int, default=1)
    parser.add_argument("--old-commit", default="3c2ab40")
    parser.add_argument("--train-steps", type=int, default=12)
    parser.add_argument("--codecs", help="comma-separated video_codec[:video_preset] values: run only the codec sweep")
    parser.add_argument("--decode-samples", type=int, default=200, help="codec sweep: frames read per mixture")
    parser.add_argument("--sweep-workers", type=int, default=1, help="codec sweep: vlact-build-mixture --workers")
    parser.add_argument("--sweep-shard-episodes", type=int,
                        help="the mixture file's shard_episodes (codec sweep: default 1; --sizes: the builder's, 64)")
    parser.add_argument("--sizes", help="two frame counts, e.g. 2400,7200: run only the start-up / steady-rate split")
    parser.add_argument("--repeats", type=int, default=1, help="--sizes: runs per builder and size")
    parser.add_argument("--before", type=Path, help="--sizes: a checkout whose builder runs alongside, alternating")
    args = parser.parse_args()
    out = args.out.absolute()
    out.mkdir(parents=True, exist_ok=True)
    if args.sizes:
        sizes = [int(n) for n in args.sizes.split(",")]
        if len(sizes) != 2 or any(n % args.steps for n in sizes):
            raise SystemExit(f"--sizes: expected two frame counts that are multiples of --steps {args.steps}, "
                             f"found {args.sizes!r}")
        load_start = os.getloadavg()
        results = size_split(out, sizes, args.steps, (args.codecs or "h264:ultrafast").split(",")[0],
                             args.sweep_workers, args.sweep_shard_episodes, args.repeats, args.before)
        results["load_average"] = {"start": load_start, "end": os.getloadavg()}
        print(json.dumps(results, indent=2))
        print_split(results, sizes)
        return
    if args.codecs:
        load_start = os.getloadavg()
        source = record_source(out / f"droid_{args.episodes}x{args.steps}", args.episodes, args.steps, (180, 320))
        results = codec_sweep(out, source, args.episodes * args.steps, args.codecs.split(","), args.decode_samples,
                              args.sweep_workers, args.sweep_shard_episodes or 1)
        results["load_average"] = {"start": load_start, "end": os.getloadavg()}
        print(json.dumps(results, indent=2))
        return
    sources = {"a": record_source(out / "droid", args.episodes, args.steps, (180, 320)),
               "b": record_source(out / "droid224", args.episodes, args.steps, (224, 224)),
               "small": record_source(out / "droid_small", args.old_episodes, args.steps, (180, 320))}
    frames = {"a": args.episodes * args.steps, "b": args.episodes * args.steps, "small": args.old_episodes * args.steps}
    results = {}
    load_start = os.getloadavg()

    def build(name: str, source: str, workers: int, pin: str | None = None) -> None:
        root = out / f"mix_{name}"
        shutil.rmtree(root, ignore_errors=True)
        cmd = [str(BIN / "vlact-build-mixture"), str(mixture_yaml(out / f"{name}.yaml", sources[source], root)),
               "--workers", str(workers)]
        run = timed_run(["taskset", "-c", pin, *cmd] if pin else cmd)
        phases = dict(re.findall(r"(plan|shards|finish) ([\d.]+)", run["output"].split("seconds: ")[-1]))
        results[name] = {"frames": frames[source], "seconds": run["seconds"],
                         "cpu_ms_per_frame": run["cpu_s"] / frames[source] * 1e3, "rss_main_mb": run["rss_main_mb"],
                         "rss_worker_mb": run["rss_child_mb"] if workers > 1 else run["rss_main_mb"],
                         "phases_s": {k: float(v) for k, v in phases.items()},
                         "bytes_per_frame": folder_bytes(root) / frames[source],
                         "source_bytes_per_frame": folder_bytes(sources[source]) / frames[source]}

    for name, source, workers, pin in (("a_w1", "a", 1, None), ("a_w2", "a", 2, None), ("a_w1_core0", "a", 1, "0"),
                                       ("b_w1", "b", 1, None), ("b_w2", "b", 2, None), ("b_w1_core0", "b", 1, "0"),
                                       ("small_w1", "small", 1, None)):
        build(name, source, workers, pin)
    old = old_builder(args.old_commit, out / "old_code")
    shutil.rmtree(out / "mix_old", ignore_errors=True)
    run = timed_run([sys.executable, "-c", "from lerobot_vlact.data.mixture.cli import main; main()",
                     str(mixture_yaml(out / "old.yaml", sources["small"], out / "mix_old", old=True))],
                    env={**os.environ, "PYTHONPATH": str(old)}, cwd=old)  # cwd: not this checkout's package
    results["old_small"] = {"frames": frames["small"], "seconds": run["seconds"],
                            "cpu_ms_per_frame": run["cpu_s"] / frames["small"] * 1e3, "rss_main_mb": run["rss_main_mb"],
                            "bytes_per_frame": folder_bytes(out / "mix_old") / frames["small"],
                            "source_bytes_per_frame": folder_bytes(sources["small"]) / frames["small"]}
    shutil.rmtree(out / "merged", ignore_errors=True)
    run = timed_run([str(BIN / "lerobot-edit-dataset"), "--new_repo_id=local/merged", f"--new_root={out / 'merged'}",
                     "--operation.type=merge", "--operation.repo_ids=[local/droid]",
                     f"--operation.roots=[{sources['a']}]"])
    results["lerobot_merge"] = {"frames": frames["a"], "seconds": run["seconds"], "rss_main_mb": run["rss_main_mb"],
                                "cpu_ms_per_frame": run["cpu_s"] / frames["a"] * 1e3}
    shutil.rmtree(out / "copied", ignore_errors=True)
    run = timed_run(["cp", "-r", str(sources["a"]), str(out / "copied")])
    results["cp_r"] = {"frames": frames["a"], "seconds": run["seconds"]}
    for result in results.values():
        result["frames_per_s"] = result["frames"] / result["seconds"]
        if "shards" in result.get("phases_s", {}):
            result["shard_frames_per_s"] = result["frames"] / result["phases_s"]["shards"]

    backbone = out / "tiny_qwen3_vl"
    if not backbone.is_dir():
        subprocess.run([str(BIN / "vlact-make-tiny-backbone"), str(backbone)], check=True, capture_output=True)
    results["train"] = {f"num_workers={w}": train_log(out / "mix_a_w2", backbone, out / f"train_{w}", w,
                                                      args.train_steps) for w in (0, 2)}
    results["projection"] = {  # 27M frames on 64 cores, each at the shard-phase rate of one worker pinned to one core
        "droid_frames": DROID_FRAMES, "cores": CORES,
        **{f"hours_{case}": DROID_FRAMES / (results[f"{case}_w1_core0"]["shard_frames_per_s"] * CORES) / 3600
           for case in ("a", "b")},
        "hours_old": DROID_FRAMES * results["old_small"]["cpu_ms_per_frame"] / 1e3 / CORES / 3600}  # its CPU time
    results["load_average"] = {"start": load_start, "end": os.getloadavg()}
    print(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
