"""Episode videos for LeRobot's writer: encoded with LeRobot's recording settings, or copied as they are.

`ShardDataset.create(...)` is `LeRobotDataset.create(..., streaming_encoding=True)` whose
streaming encoder is an `EpisodeVideos`. LeRobot's writer calls its `finish_episode()` in
`save_episode`, places each episode file it returns in the dataset's video files (concatenating
them as it does when recording), records the video info, and writes the parquet rows and the
episode metadata: no part of LeRobot's format is written here. `EpisodeVideos`
- encodes each camera in its own thread with the `rgb_encoder` it is given (the mixture's
  `video_codec` with LeRobot's recording settings, `sources.mixture_encoder`; LeRobot's
  `rgb_encoder_defaults()` when none: pixel format, GOP, CRF, preset, codec options; time base
  1/fps); the thread pulls the camera's frames from its iterator, so a camera's decoding,
  resizing and encoding run in that thread, beside the other cameras' (PyAV releases the GIL
  in FFmpeg's calls); every frame is encoded, none dropped (LeRobot's streaming encoder drops
  frames when its queue is full, right for a live recorder, not for a builder);
- computes a camera's image statistics over the frames LeRobot's `compute_episode_stats` samples
  for a recorded episode (`sample_indices`, `auto_downsample_height_width`), as its
  `get_feature_stats` does on them (`image_stats`: the same histogram, so the same min, max and
  quantiles), instead of the streaming encoder's histogram update per frame;
- hands over a copied stream's file with the source episode's statistics (`add_copied`).

`ShardDataset.save_episode` is LeRobot's, except that its writer's `embed_images` (a `datasets.map`
over the episode one row at a time, 1.7 ms a row, to embed image bytes) is skipped when no column
holds any (`datasets`' own test, `require_storage_embed`): a mixture's cameras are all video, so the
rows are written as they are, as the map would have returned them.
"""

from __future__ import annotations

import contextlib
import tempfile
import threading
from collections.abc import Iterable
from fractions import Fraction
from pathlib import Path

import av
import numpy as np
from lerobot.configs.video import rgb_encoder_defaults
from lerobot.datasets.compute_stats import (
    DEFAULT_QUANTILES,
    RunningQuantileStats,
    auto_downsample_height_width,
    sample_indices,
)
from lerobot.datasets import dataset_writer
from lerobot.datasets.lerobot_dataset import LeRobotDataset


def image_stats(images: list[np.ndarray]) -> dict:
    """LeRobot's `get_feature_stats(np.stack(images), axis=(0, 2, 3), keepdims=True)` of (3, H, W) uint8 images,
    flattened to (3,) per statistic (count: (1,), the number of images).

    LeRobot bins every pixel into 5000 histogram bins per channel (about 1.2 s of CPU for 100 frames at
    224x224, more than encoding them); a uint8 channel takes only 256 values, so this counts them once
    (`np.bincount`), bins the 256 counts into LeRobot's bin edges and lets LeRobot's `RunningQuantileStats`
    compute the statistics from them: min, max, count and quantiles equal LeRobot's; mean and std come from
    exact sums (LeRobot's float32 sums over every pixel are off by up to ~1e-3 of the std).
    """
    counts = np.stack([np.bincount(np.concatenate([image[c].ravel() for image in images]), minlength=256)
                       for c in range(3)]).astype(np.float64)  # (3, 256)
    levels = np.arange(256, dtype=np.float64)
    n = counts[0].sum()
    running = RunningQuantileStats(quantile_list=DEFAULT_QUANTILES)
    running._count = int(n)
    running._min = np.array([levels[c > 0][0] for c in counts], dtype=np.float32)
    running._max = np.array([levels[c > 0][-1] for c in counts], dtype=np.float32)
    running._mean = (counts @ levels / n).astype(np.float32)
    running._mean_of_squares = (counts @ levels**2 / n).astype(np.float32)
    running._bin_edges = [np.linspace(low - 1e-10, high + 1e-10, running._num_quantile_bins + 1)  # LeRobot's edges
                          for low, high in zip(running._min, running._max)]
    running._histograms = [np.histogram(levels, bins=edges, weights=c)[0] for c, edges in zip(counts, running._bin_edges)]
    stats = running.get_statistics()
    stats["count"] = np.array([len(images)])
    return stats


class _CameraEncoder(threading.Thread):
    """Encodes one camera's `length` frames into `path`, pulled from `frames`; then their statistics.

    A frame is an (H, W, 3) uint8 RGB array or an `av.VideoFrame` already in the encoder's pixel format
    (`frames.video_frames`), both at the mixture's size."""

    def __init__(self, path: Path, fps: int, length: int, frames: Iterable, encoder, encoder_threads: int | None):
        super().__init__(daemon=True)
        self.path, self.fps, self.length, self.frames = path, fps, length, frames
        self.encoder, self.encoder_threads = encoder, encoder_threads
        self.sampled_at = set(sample_indices(length))
        self.stop = threading.Event()
        self.stats: dict | None = None
        self.error: BaseException | None = None

    def run(self) -> None:
        try:
            sampled, index = [], -1
            with av.open(str(self.path), "w") as container:
                stream = None
                for index, image in enumerate(self.frames):
                    if self.stop.is_set():
                        return  # cancelled
                    frame = image if isinstance(image, av.VideoFrame) else av.VideoFrame.from_ndarray(image, "rgb24")
                    if stream is None:
                        options = self.encoder.get_codec_options(self.encoder_threads, as_strings=True)
                        stream = container.add_stream(self.encoder.vcodec, self.fps, options=options)
                        stream.pix_fmt = self.encoder.pix_fmt
                        stream.height, stream.width = frame.height, frame.width
                        stream.time_base = Fraction(1, self.fps)
                    frame.pts, frame.time_base = index, Fraction(1, self.fps)
                    container.mux(stream.encode(frame))
                    if index in self.sampled_at:
                        rgb = image if isinstance(image, np.ndarray) else frame.to_ndarray(format="rgb24")
                        sampled.append(auto_downsample_height_width(rgb.transpose(2, 0, 1)))
                container.mux(stream.encode())
            if index + 1 != self.length:
                raise RuntimeError(f"{self.path.name}: expected {self.length} frames, its frames gave {index + 1}")
            self.stats = image_stats(sampled)  # the writer scales them by 1/255
        except BaseException as error:  # raised by encode()
            self.error = error


class EpisodeVideos:
    """The writer's streaming encoder for one episode at a time (see the module)."""

    def __init__(self, fps: int, rgb_encoder=None, encoder_threads: int | None = None):
        self.fps, self.encoder_threads = fps, encoder_threads
        self.encoder = rgb_encoder or rgb_encoder_defaults()
        self._cameras: dict[str, _CameraEncoder] = {}
        self._copied: dict[str, tuple[Path, dict | None]] = {}

    def encode(self, frames: dict[str, Iterable], length: int, temp_dir: Path) -> None:
        """Encode each camera's `length` frames (`frames[video_key]`), all cameras at once; raises the first
        camera's error (a `frames.FrameError` as its iterator raised it) once every camera has stopped."""
        for key, camera_frames in frames.items():
            path = Path(tempfile.mkdtemp(dir=temp_dir)) / f"{key}.mp4"
            self._cameras[key] = _CameraEncoder(path, self.fps, length, camera_frames, self.encoder,
                                                self.encoder_threads)
            self._cameras[key].start()
        for camera in self._cameras.values():
            camera.join()
        errors = [camera.error for camera in self._cameras.values() if camera.error is not None]
        if errors:
            self.cancel_episode()
            raise errors[0]

    def add_copied(self, video_key: str, path: Path, stats: dict | None) -> None:
        """An episode file of `video_key` made without encoding, with its statistics (0-255 scale)."""
        self._copied[video_key] = (path, stats)

    def finish_episode(self) -> dict[str, tuple[Path, dict | None]]:
        results = dict(self._copied)
        results.update({key: (camera.path, camera.stats) for key, camera in self._cameras.items()})
        self._cameras, self._copied = {}, {}
        return results

    def cancel_episode(self) -> None:
        for camera in self._cameras.values():
            camera.stop.set()
        for camera in self._cameras.values():
            camera.join()
        self._cameras, self._copied = {}, {}

    def close(self) -> None:
        self.cancel_episode()


class ShardDataset(LeRobotDataset):
    """A `LeRobotDataset` whose writer takes its episode videos from an `EpisodeVideos` (see the module)."""

    @staticmethod
    def _build_streaming_encoder(fps, rgb_encoder, depth_encoder, encoder_queue_maxsize, encoder_threads):
        return EpisodeVideos(fps, rgb_encoder, encoder_threads)

    @property
    def videos(self) -> EpisodeVideos:
        return self.writer._streaming_encoder

    def save_episode(self, episode_data: dict | None = None, parallel_encoding: bool = True) -> None:
        with _embedding_only_images():
            super().save_episode(episode_data, parallel_encoding)


@contextlib.contextmanager
def _embedding_only_images():
    """LeRobot's writer's `embed_images`, skipped for a dataset with no column to embed (see the module)."""
    from datasets.features.features import require_storage_embed

    embed = dataset_writer.embed_images

    def embed_if_needed(dataset):
        return embed(dataset) if any(require_storage_embed(f) for f in dataset.features.values()) else dataset

    dataset_writer.embed_images = embed_if_needed
    try:
        yield
    finally:
        dataset_writer.embed_images = embed
