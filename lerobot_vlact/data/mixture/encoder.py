"""Episode videos for LeRobot's writer: encoded with LeRobot's recording settings, or copied as they are.

`ShardDataset.create(...)` is `LeRobotDataset.create(..., streaming_encoding=True)` whose
streaming encoder is an `EpisodeVideos`. LeRobot's writer calls its `finish_episode()` in
`save_episode`, places each episode file it returns in the dataset's video files (concatenating
them as it does when recording), records the video info, and writes the parquet rows and the
episode metadata: no part of LeRobot's format is written here. `EpisodeVideos`
- encodes each camera in its own thread with the `rgb_encoder` it is given (the mixture's
  `video_codec` with LeRobot's recording settings, `sources.mixture_encoder`; LeRobot's
  `rgb_encoder_defaults()` when none: pixel format, GOP, CRF, preset, codec options; time base
  1/fps), frames fed in order; a full queue makes the feeder wait, a frame is never dropped (LeRobot's streaming
  encoder drops frames when its queue is full, right for a live recorder, not for a builder);
- computes a camera's image statistics as LeRobot's `compute_episode_stats` does for a recorded
  episode (`sample_indices` frames, `auto_downsample_height_width`, `get_feature_stats`),
  instead of the streaming encoder's histogram update per frame, measured here at 4 ms a frame
  per camera, more than decoding, resizing and encoding it together;
- hands over a copied stream's file with the source episode's statistics (`add_copied`).
"""

from __future__ import annotations

import queue
import tempfile
import threading
from fractions import Fraction
from pathlib import Path

import av
import numpy as np
from lerobot.configs.video import rgb_encoder_defaults
from lerobot.datasets.compute_stats import (
    DEFAULT_QUANTILES,
    auto_downsample_height_width,
    get_feature_stats,
    sample_indices,
)
from lerobot.datasets.lerobot_dataset import LeRobotDataset


class _CameraEncoder(threading.Thread):
    """Encodes one camera's `length` frames (H, W, 3 uint8, from a queue) into `path`; then its statistics."""

    def __init__(self, path: Path, fps: int, length: int, encoder, encoder_threads: int | None):
        super().__init__(daemon=True)
        self.path, self.fps, self.length = path, fps, length
        self.encoder, self.encoder_threads = encoder, encoder_threads
        self.frames: queue.Queue = queue.Queue(maxsize=16)
        self.sampled_at = set(sample_indices(length))
        self.stats: dict | None = None
        self.error: BaseException | None = None

    def run(self) -> None:
        try:
            sampled = []
            with av.open(str(self.path), "w") as container:
                stream = None
                for index in range(self.length):
                    image = self.frames.get()
                    if image is None:
                        return  # cancelled
                    if stream is None:
                        options = self.encoder.get_codec_options(self.encoder_threads, as_strings=True)
                        stream = container.add_stream(self.encoder.vcodec, self.fps, options=options)
                        stream.pix_fmt = self.encoder.pix_fmt
                        stream.height, stream.width = image.shape[:2]
                        stream.time_base = Fraction(1, self.fps)
                    frame = av.VideoFrame.from_ndarray(image, format="rgb24")
                    frame.pts, frame.time_base = index, Fraction(1, self.fps)
                    container.mux(stream.encode(frame))
                    if index in self.sampled_at:
                        sampled.append(auto_downsample_height_width(image.transpose(2, 0, 1)))
                container.mux(stream.encode())
            stats = get_feature_stats(np.stack(sampled), axis=(0, 2, 3), keepdims=True, quantile_list=DEFAULT_QUANTILES)
            self.stats = {k: v if k == "count" else v.reshape(-1) for k, v in stats.items()}  # the writer scales by 1/255
        except BaseException as error:  # reported by finish()
            self.error = error

    def put(self, image: np.ndarray | None) -> None:
        while self.is_alive():
            try:
                self.frames.put(image, timeout=0.5)
                return
            except queue.Full:
                continue
        if image is not None:
            raise RuntimeError(f"the video encoder of {self.path.name} stopped: {self.error!r}")


class EpisodeVideos:
    """The writer's streaming encoder for one episode at a time (see the module)."""

    def __init__(self, fps: int, rgb_encoder=None, encoder_threads: int | None = None):
        self.fps, self.encoder_threads = fps, encoder_threads
        self.encoder = rgb_encoder or rgb_encoder_defaults()
        self._cameras: dict[str, _CameraEncoder] = {}
        self._copied: dict[str, tuple[Path, dict | None]] = {}

    def start(self, video_keys: list[str], length: int, temp_dir: Path) -> None:
        for key in video_keys:
            path = Path(tempfile.mkdtemp(dir=temp_dir)) / f"{key}.mp4"
            self._cameras[key] = _CameraEncoder(path, self.fps, length, self.encoder, self.encoder_threads)
            self._cameras[key].start()

    def feed(self, video_key: str, image: np.ndarray) -> None:
        self._cameras[video_key].put(image)

    def add_copied(self, video_key: str, path: Path, stats: dict | None) -> None:
        """An episode file of `video_key` made without encoding, with its statistics (0-255 scale)."""
        self._copied[video_key] = (path, stats)

    def finish_episode(self) -> dict[str, tuple[Path, dict | None]]:
        results = dict(self._copied)
        for key, camera in self._cameras.items():
            camera.join()
            if camera.error is not None:
                raise RuntimeError(f"encoding {key} failed: {camera.error!r}") from camera.error
            results[key] = (camera.path, camera.stats)
        self._cameras, self._copied = {}, {}
        return results

    def cancel_episode(self) -> None:
        for camera in self._cameras.values():
            camera.put(None)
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
