"""One shard of a mixture build: a group of one source's episodes written as a LeRobot v3 dataset.

A datatrove task (`WriteShard`, rank = shard index in the plan) writes `shards/shard-NNNNN.partial`
and renames it to `shards/shard-NNNNN` once LeRobot has finalised it; datatrove then marks the
rank complete. A task that starts again removes whatever an earlier attempt left, so a
half-written shard is never used.

Per episode: its parquet rows are read once (pyarrow, only that episode's row group); the action
is cleaned and put in the layout, the state padded, the embodiment id, weight and camera-present flag filled, all as
whole-episode numpy arrays; each camera is decoded sequentially, scaled into the encoder's pixel format
and encoded with LeRobot's recording settings and the plan's `video_codec` and `video_preset`, the
cameras in parallel threads, or its stream copied (`mixture_frames`), and a mixture camera the source lacks is encoded
from a constant placeholder frame (`format`); LeRobot's writer saves the episode (`mixture_encoder`).
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np
from datatrove.pipeline.base import PipelineStep

from lerobot_vlact.embodiments import Embodiment

from .cleaning import GripperFit, clean_episode
from .format import CAMERAS_PRESENT_COLUMN, EMBODIMENT_COLUMN, PLACEHOLDER_VALUE, WEIGHT_COLUMN
from .frames import FrameError, copy_stream, image_frames, video_frames
from .plan import read_plan
from .sources import TargetStream, fetch_files, flat_column, mixture_encoder

SHARD_REPORT = "vlact_shard.json"
PAUSE_HOOK = "VLACT_TEST_PAUSE_SHARD"  # a test hook: see `_pause_for_tests`
STAT_NAMES = ("min", "max", "mean", "std", "count", "q01", "q10", "q50", "q90", "q99")


def shard_path(folder: Path, rank: int) -> Path:
    return Path(folder) / "shards" / f"shard-{rank:05d}"


def plan_features(plan: dict) -> dict:
    """The plan's features with tuple shapes, as LeRobot's writer compares them."""
    return {k: {**v, "shape": tuple(v["shape"])} for k, v in plan["features"].items()}


def set_progress(folder: Path, rank: int, frames: int) -> None:
    path = Path(folder) / "progress" / f"{rank:05d}"
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(str(frames))
    os.replace(tmp, path)


class WriteShard(PipelineStep):
    """datatrove step: rank r writes shard r of the plan in `folder`."""

    name = "vlact mixture shard"
    type = "LeRobot writer"

    def __init__(self, folder: str):
        super().__init__()
        self.folder = str(folder)

    def run(self, data=None, rank: int = 0, world_size: int = 1):
        from datasets.utils import disable_progress_bars

        disable_progress_bars()  # one per episode otherwise
        os.environ.setdefault("SVT_LOG", "1")  # SVT-AV1: errors only, not its banner per encoded episode
        report = write_shard(Path(self.folder), rank)
        self.stat_update("frames", value=report["frames"], unit="shard")
        self.stat_update("episodes", value=report["episodes"], unit="shard")
        return data


class _Source:
    """What a shard needs of its source: its info, its episodes' metadata rows, cleaning, camera files."""

    def __init__(self, plan: dict, index: int, episodes: list[int]):
        import pyarrow.parquet as pq
        from lerobot.datasets.io_utils import load_info

        info = plan["sources"][index]
        self.info, self.name, self.root = info, info["name"], Path(info["root"])
        self.meta = load_info(self.root)
        self.embodiment = Embodiment.from_spec(info["embodiment"], f"plan sources[{index}] embodiment")
        self.gripper = GripperFit(*info["gripper"]) if info["gripper"] else None
        self.cameras = info["cameras"]
        self.video_codec = plan["video_codec"]
        videos = [c["key"] for c in self.cameras if c["kind"] == "video"]
        copied = [c["key"] for c in self.cameras if c["reuse"]]
        columns = ["episode_index", "data/chunk_index", "data/file_index"]
        columns += [f"videos/{k}/{f}" for k in videos for f in ("chunk_index", "file_index", "from_timestamp")]
        columns += [f"stats/{k}/{s}" for k in copied for s in STAT_NAMES]  # LeRobot's image statistics
        paths = sorted((self.root / "meta" / "episodes").glob("*/*.parquet"))
        table = pq.read_table(paths, columns=columns, filters=[("episode_index", "in", episodes)])
        self.rows = {row["episode_index"]: row for row in table.to_pylist()}
        if info["hub"]:
            fetch_files(info["name"], info["revision"], sorted({
                str(self.video_file(k, e).relative_to(self.root)) for k in videos for e in episodes}))

    def fetched_stream_matches(self, key: str, episode: int, size: tuple[int, int]) -> bool:
        """Whether a Hub source's fetched video file holds the mixture's stream (the plan checked local files)."""
        if not self.info["hub"]:
            return True
        from lerobot.datasets.video_utils import get_video_info

        try:
            info = get_video_info(self.video_file(key, episode))
        except Exception:  # unreadable: decoding it names the file and episode
            return False
        return TargetStream.for_mixture(size, self.video_codec).matches(info)

    def video_file(self, key: str, episode: int) -> Path:
        row = self.rows[episode]
        return self.root / self.meta.video_path.format(video_key=key, chunk_index=row[f"videos/{key}/chunk_index"],
                                                       file_index=row[f"videos/{key}/file_index"])

    def read_episode(self, episode: int, columns: list[str]):
        import pyarrow.parquet as pq

        row = self.rows[episode]
        path = self.root / self.meta.data_path.format(chunk_index=row["data/chunk_index"],
                                                      file_index=row["data/file_index"])
        return pq.read_table(path, columns=columns, filters=[("episode_index", "==", episode)])


def _copied_stats(row: dict, key: str) -> dict:
    """A source episode's image statistics (stored in [0, 1], shape (3, 1, 1)) on the 0-255 scale the writer takes."""
    stats = {s: np.asarray(row[f"stats/{key}/{s}"], dtype=np.float64).reshape(-1) for s in STAT_NAMES}
    return {s: v if s == "count" else v * 255.0 for s, v in stats.items()}


def _episode_buffer(plan: dict, source: _Source, dataset, episode: dict, table) -> tuple[dict, Counter]:
    """The episode's non-camera columns, each one numpy array over the whole episode."""
    n = episode["length"]
    if table.num_rows != n:
        raise ValueError(f"{source.name} episode {episode['episode_index']}: expected {n} data rows, "
                         f"found {table.num_rows}")
    actions = flat_column(table, "action", source.embodiment.action_dim)
    present = np.array([c not in source.info["placeholder_cameras"] for c in plan["cameras"]], dtype=np.float32)
    layout, valid, counts = clean_episode(actions, source.embodiment, source.info["fps"], plan["chunk_size"],
                                          source.gripper)
    buffer = {"size": n, "task": [episode["task"]] * n, "episode_index": dataset.meta.total_episodes,
              "frame_index": np.arange(n), "timestamp": np.arange(n) / plan["fps"], "index": np.zeros(n, dtype=np.int64),
              "task_index": np.zeros(n, dtype=np.int64), "action": layout,
              EMBODIMENT_COLUMN: np.full((n, 1), source.info["embodiment_id"], dtype=np.float32),
              WEIGHT_COLUMN: np.where(valid, source.info["frame_weight"], 0.0).astype(np.float32)[:, None],
              CAMERAS_PRESENT_COLUMN: np.tile(present, (n, 1))}
    state_dim = plan["features"].get("observation.state", {"shape": [0]})["shape"][0]
    if state_dim:
        state = np.zeros((n, state_dim), dtype=np.float32)
        if source.info["state_dim"]:
            state[:, : source.info["state_dim"]] = flat_column(table, "observation.state", source.info["state_dim"])
        buffer["observation.state"] = state
    for camera in source.cameras:
        buffer[camera["target"]] = [None] * n
    for target in source.info["placeholder_cameras"]:
        buffer[target] = [None] * n
    return buffer, counts


def _placeholder_frames(length: int, size: tuple[int, int]):
    """An absent camera's `length` frames: one constant frame (see `format.PLACEHOLDER_VALUE`)."""
    frame = np.full((*size, 3), PLACEHOLDER_VALUE, dtype=np.uint8)
    for _ in range(length):
        yield frame


def _write_episode(plan: dict, source: _Source, dataset, episode: dict, folder: Path, streams: dict) -> Counter:
    index = episode["episode_index"]
    images = [c["key"] for c in source.cameras if c["kind"] == "image"]
    state = ["observation.state"] if source.info["state_dim"] else []
    table = source.read_episode(index, ["action", "timestamp", *state, *images])
    buffer, counts = _episode_buffer(plan, source, dataset, episode, table)
    size = tuple(plan["image_size"])
    videos = dataset.videos
    encoded = []
    for camera in source.cameras:
        if camera["reuse"] and source.fetched_stream_matches(camera["key"], index, size):
            out = Path(tempfile.mkdtemp(dir=folder)) / f"{camera['target']}.mp4"
            row = source.rows[index]
            if copy_stream(source.video_file(camera["key"], index), row[f"videos/{camera['key']}/from_timestamp"],
                           episode["length"], source.meta.fps, out, plan["fps"]):  # source fps -> mixture fps
                videos.add_copied(camera["target"], out, _copied_stats(row, camera["key"]))
                streams["streams_copied"][camera["target"]] += 1
                continue
            shutil.rmtree(out.parent)
        encoded.append(camera)
    encoded += [{"key": None, "target": target, "kind": "placeholder", "reuse": False}
                for target in source.info["placeholder_cameras"]]
    timestamps = table.column("timestamp").to_numpy()
    where = f"{source.name} episode {index}"

    def frames(camera):
        key = camera["key"]
        try:
            if camera["kind"] == "placeholder":
                yield from _placeholder_frames(episode["length"], size)
            elif camera["kind"] == "image":
                yield from image_frames(table.column(key).to_pylist(), size)
            else:
                yield from video_frames(source.video_file(key, index), source.rows[index][f"videos/{key}/from_timestamp"],
                                        timestamps, source.meta.fps, size, videos.encoder.pix_fmt)
        except FrameError as error:
            raise FrameError(f"{where}: camera '{key}': {error}") from None

    try:
        videos.encode({c["target"]: frames(c) for c in encoded}, episode["length"], dataset.root)
    except BaseException:
        videos.cancel_episode()
        raise
    for camera in encoded:
        streams["streams_encoded"][camera["target"]] += 1
    dataset.save_episode(episode_data=buffer)
    return counts


def _pause_for_tests(rank: int, saved: int) -> None:
    """Test hook. With VLACT_TEST_PAUSE_SHARD="RANK:EPISODES:FILE", the writer of shard RANK, once it has saved
    EPISODES episodes (the shard not yet finalised), writes FILE and waits there until its process is stopped:
    tests interrupt or kill a build at that exact point instead of after a guessed time."""
    hook = os.environ.get(PAUSE_HOOK, "").split(":", 2)
    if hook[:2] == [str(rank), str(saved)]:
        Path(hook[2]).write_text(str(os.getpid()))
        while True:
            time.sleep(0.05)


def write_shard(folder: Path, rank: int) -> dict:
    """Write shard `rank` of the plan in `folder` (see the module); returns its report."""
    from .encoder import ShardDataset

    plan = read_plan(folder)
    shard = plan["shards"][rank]
    final = shard_path(folder, rank)
    partial = final.with_name(final.name + ".partial")
    for stale in (partial, final):
        shutil.rmtree(stale, ignore_errors=True)
    final.parent.mkdir(parents=True, exist_ok=True)
    set_progress(folder, rank, 0)
    source = _Source(plan, shard["source"], [e["episode_index"] for e in shard["episodes"]])
    dataset = ShardDataset.create(repo_id=f"{plan['repo_id']}_shard_{rank:05d}", fps=plan["fps"],
                                  features=plan_features(plan), root=partial, robot_type="vlact_mixture",
                                  use_videos=True, streaming_encoding=True,
                                  rgb_encoder=mixture_encoder(plan["video_codec"], plan["video_preset"]))
    counts: Counter = Counter()
    streams = {"streams_copied": Counter(), "streams_encoded": Counter()}
    done = 0
    for saved, episode in enumerate(shard["episodes"], 1):
        counts.update(_write_episode(plan, source, dataset, episode, partial, streams))
        done += episode["length"]
        set_progress(folder, rank, done)
        _pause_for_tests(rank, saved)
    dataset.finalize()
    report = {"rank": rank, "source": shard["source"], "frames": done, "episodes": len(shard["episodes"]),
              "cleaning": dict(counts), **{k: dict(v) for k, v in streams.items()}}
    (partial / SHARD_REPORT).write_text(json.dumps(report, indent=2))
    os.rename(partial, final)
    return report
