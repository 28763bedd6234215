"""A mixture source opened and checked, read-only: LeRobot's metadata, the action column, the camera files.

`open_source` fails, naming the source, before anything is written when the dataset's features do
not match its declared embodiment (action width), a mapped camera is missing or not an RGB image
or video, or a camera's video file cannot be opened. A source with a `repo_id` and no `root`
is read where LeRobot finds it: its own copy under LeRobot's home folder (`HF_LEROBOT_HOME/<repo_id>`,
where `lerobot-record` leaves one) if there is one, else the Hub at `revision`, fetched into
LeRobot's Hub cache: `meta/` and `data/` here, a shard's video files when that shard runs
(`fetch_files`).

A camera is *reused* when every one of its video files already has the mixture's frame size,
codec (`video_codec`) and pixel format (`TargetStream`): its episodes' packets are copied, never decoded. A Hub
source's video files are not here before its shards fetch them, so its cameras are judged by the
stream info LeRobot recorded in `meta/info.json`, and each shard checks the files it fetched
(a file that does not match is decoded; one that cannot be read is named by the shard's error).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .spec import SourceSpec


def mixture_encoder(video_codec: str, video_preset: int | str | None = None):
    """LeRobot's RGB encoder settings (its recording defaults) with the mixture's `video_codec` and `video_preset`."""
    from lerobot.configs.video import RGBEncoderConfig

    return RGBEncoderConfig(vcodec=video_codec, preset=video_preset)


@dataclass(frozen=True)
class TargetStream:
    """What LeRobot's encoder writes for the mixture's cameras (`get_video_info` names)."""

    codec: str  # canonical name, e.g. "av1" for libsvtav1
    pix_fmt: str
    height: int
    width: int

    @classmethod
    def for_mixture(cls, image_size: tuple[int, int], video_codec: str) -> TargetStream:
        """The stream of `mixture_encoder(video_codec)` at `image_size`."""
        import av

        encoder = mixture_encoder(video_codec)
        return cls(av.codec.Codec(encoder.vcodec, "w").canonical_name, encoder.pix_fmt, *image_size)

    def matches(self, info: dict) -> bool:
        return (info.get("video.codec"), info.get("video.pix_fmt"), info.get("video.height"), info.get("video.width")) == (
            self.codec, self.pix_fmt, self.height, self.width)


@dataclass(frozen=True)
class Camera:
    key: str  # the source's camera key
    target: str  # the mixture's camera key
    kind: str  # "video" or "image"
    reuse: bool  # video already in the target stream format: packets copied, never decoded


@dataclass
class OpenedSource:
    spec: SourceSpec
    meta: object  # LeRobotDatasetMetadata
    actions: np.ndarray  # (frames, action_dim) float64, in the dataset's frame order
    cameras: list[Camera]
    state_dim: int  # 0 when the source has no observation.state
    from_hub: bool  # read from a snapshot in LeRobot's Hub cache (its files fetched as needed)

    @property
    def root(self) -> Path:
        return Path(self.meta.root)


def episode_table(meta, columns: list[str]) -> list[dict]:
    """The rows of LeRobot's episodes metadata, with only `columns`."""
    return meta.episodes.select_columns(columns).to_pandas().to_dict("records")


def flat_column(table, name: str, width: int) -> np.ndarray:
    """A fixed-width list column of a pyarrow table as a (rows, width) float64 array."""
    import pyarrow.compute as pc

    values = pc.list_flatten(table.column(name).combine_chunks()).to_numpy(zero_copy_only=False)
    return np.asarray(values, dtype=np.float64).reshape(-1, width)


def fetch_files(repo_id: str, revision: str, patterns: list[str]) -> None:
    """Download `patterns` of a Hub dataset into the snapshot of LeRobot's Hub cache that holds its metadata."""
    from huggingface_hub import snapshot_download
    from lerobot.datasets.dataset_metadata import HF_LEROBOT_HUB_CACHE

    snapshot_download(repo_id, repo_type="dataset", revision=revision, cache_dir=HF_LEROBOT_HUB_CACHE,
                      allow_patterns=patterns)


def _check_features(source: SourceSpec, meta) -> int:
    features = meta.features
    action = features.get("action")
    width = source.embodiment.action_dim
    if action is None or len(action["shape"]) != 1 or action["shape"][0] != width:
        found = None if action is None else f"{action['shape'][0]}-dim actions"
        raise ValueError(f"{source.where}: embodiment '{source.embodiment.name}' expects {width}-dim actions, "
                         f"the dataset has {found}")
    for key in source.cameras:
        if key not in meta.camera_keys:
            raise KeyError(f"{source.where}: camera '{key}' not in the dataset, which has {meta.camera_keys}")
        shape = tuple(features[key]["shape"])
        if len(shape) != 3 or shape[2] != 3:
            raise ValueError(f"{source.where}: camera '{key}': expected RGB frames (height, width, 3), "
                             f"found shape {list(shape)}")
    state = features.get("observation.state")
    if state is not None and len(state["shape"]) != 1:
        raise ValueError(f"{source.where}: 'observation.state': expected a vector, found shape {list(state['shape'])}")
    return state["shape"][0] if state is not None else 0


def _read_actions(source: SourceSpec, meta) -> np.ndarray:
    import pyarrow.parquet as pq

    files = sorted({(e["data/chunk_index"], e["data/file_index"])
                    for e in episode_table(meta, ["data/chunk_index", "data/file_index"])})
    parts, indices = [], []
    for chunk, file in files:
        path = Path(meta.root) / meta.data_path.format(chunk_index=chunk, file_index=file)
        try:
            table = pq.read_table(path, columns=["index", "action"])
        except (OSError, ValueError) as error:
            raise ValueError(f"{source.where}: data file {path} cannot be read ({error})") from None
        parts.append(flat_column(table, "action", source.embodiment.action_dim))
        indices.append(table.column("index").to_numpy())
    index = np.concatenate(indices)
    if not np.array_equal(index, np.arange(meta.total_frames)):
        raise ValueError(f"{source.where}: expected frames indexed 0..{meta.total_frames - 1} in order across its data "
                         f"files, found {len(index)} rows out of order or missing")
    return np.concatenate(parts)


def _probe_cameras(source: SourceSpec, meta, target: TargetStream, from_hub: bool) -> list[Camera]:
    from lerobot.datasets.video_utils import get_video_info

    cameras = []
    for key, mixture_key in source.cameras.items():
        if key not in meta.video_keys:
            cameras.append(Camera(key, mixture_key, "image", False))
            continue
        if from_hub:  # its videos are fetched by the shards (see the module)
            recorded = meta.features[key].get("info") or {}
            cameras.append(Camera(key, mixture_key, "video", target.matches(recorded)))
            continue
        rows = episode_table(meta, ["episode_index", f"videos/{key}/chunk_index", f"videos/{key}/file_index"])
        files: dict[tuple[int, int], list[int]] = {}
        for row in rows:
            file = (row[f"videos/{key}/chunk_index"], row[f"videos/{key}/file_index"])
            files.setdefault(file, []).append(row["episode_index"])
        infos = []
        for (chunk, file), episodes in sorted(files.items()):
            path = Path(meta.root) / meta.video_path.format(video_key=key, chunk_index=chunk, file_index=file)
            try:
                info = get_video_info(path)
                if not info:
                    raise ValueError("no video stream")
            except Exception as error:  # av raises its own error types for unreadable containers
                shown = episodes[:5] + (["..."] if len(episodes) > 5 else [])
                raise ValueError(f"{source.where}: camera '{key}': video file {path} (episodes {shown}) cannot be "
                                 f"read: {error}") from None
            infos.append(info)
        cameras.append(Camera(key, mixture_key, "video", all(target.matches(i) for i in infos)))
    return cameras


def open_source(source: SourceSpec, target: TargetStream) -> OpenedSource:
    """Open and check one source (see the module); reads its action column, writes nothing."""
    from lerobot.datasets.dataset_metadata import HF_LEROBOT_HUB_CACHE, LeRobotDatasetMetadata

    meta = LeRobotDatasetMetadata(source.repo_id, root=source.root, revision=source.revision)
    if not meta.total_episodes:
        raise ValueError(f"{source.where}: the dataset has no episodes")
    state_dim = _check_features(source, meta)
    # no root: LeRobot reads a copy under its home folder if there is one, else a snapshot of the Hub's
    from_hub = source.root is None and Path(meta.root).is_relative_to(HF_LEROBOT_HUB_CACHE)
    if from_hub:
        fetch_files(source.repo_id, meta.revision, ["data/*"])
    return OpenedSource(source, meta, _read_actions(source, meta), _probe_cameras(source, meta, target, from_hub),
                        state_dim, from_hub)
