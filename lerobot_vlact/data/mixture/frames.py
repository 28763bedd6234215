"""A source episode's camera frames, read in one sequential pass, and its stream copied without decoding.

- `video_frames`: one seek to the episode's first frame, then decoding forward: frame k is the
  decoded frame within half a frame period of `from_timestamp + timestamps[k]` (what LeRobot's
  reader returns for that frame), resized by FFmpeg's scaler (bilinear) to the mixture's size:
  as RGB, or with `pix_fmt` as an `av.VideoFrame` in the encoder's pixel format (one scaler pass
  from the decoder's YUV to the encoder's, no RGB in between).
- `image_frames`: the PNG/JPEG bytes of an image column, decoded in order and resized the same way.
- `copy_stream`: the episode's packets remuxed into a new file, retimed to the mixture's fps;
  returns False (nothing written) when the episode is not a self-contained run of one packet per
  frame starting on a keyframe, so the caller decodes it instead.
Each error names the file and the episode's frame.
"""

from __future__ import annotations

import io
from collections.abc import Iterable, Iterator
from fractions import Fraction
from pathlib import Path

import av
import numpy as np

RESIZE = "BILINEAR"  # FFmpeg swscale's bilinear: its taps widen with the scale factor, so downscaling averages


class FrameError(ValueError):
    """A camera's frames cannot be read as the metadata describes them."""


def resize(frame: av.VideoFrame, size: tuple[int, int], pix_fmt: str | None = None) -> np.ndarray | av.VideoFrame:
    """`frame` at `size` = (height, width): (H, W, 3) uint8 RGB, or with `pix_fmt` a frame in that format."""
    height, width = size
    if pix_fmt is not None:
        return frame.reformat(width=width, height=height, format=pix_fmt, interpolation=RESIZE)
    if (frame.height, frame.width) == (height, width):
        return frame.to_ndarray(format="rgb24")
    return frame.to_ndarray(format="rgb24", width=width, height=height, interpolation=RESIZE)


def video_frames(path: Path, from_timestamp: float, timestamps: np.ndarray, fps: float,
                 size: tuple[int, int], pix_fmt: str | None = None) -> Iterator[np.ndarray | av.VideoFrame]:
    """The episode's frames (see the module), one decoded frame in memory at a time."""
    half = 0.5 / fps
    queries = from_timestamp + np.asarray(timestamps, dtype=np.float64)
    k = 0
    try:
        with av.open(str(path)) as container:
            stream = container.streams.video[0]
            stream.thread_type = "AUTO"
            container.seek(max(0, round((queries[0] - half) / stream.time_base)), backward=True, any_frame=False,
                           stream=stream)
            for frame in container.decode(stream):
                if frame.pts is None:
                    continue
                t = float(frame.pts * stream.time_base)
                if t < queries[k] - half:
                    continue
                if t >= queries[k] + half:
                    break  # a frame is missing: reported below
                yield resize(frame, size, pix_fmt)
                k += 1
                if k == len(queries):
                    return
    except av.FFmpegError as error:
        raise FrameError(f"video file {path}: cannot decode frame {k} at {queries[k]:.3f}s: {error}") from None
    raise FrameError(f"video file {path}: expected {len(queries)} frames from {queries[0]:.3f}s, found {k} "
                     f"(no frame within {half * 1000:.1f} ms of {queries[k]:.3f}s): the file is truncated or its "
                     "timestamps do not match the dataset's metadata")


def image_frames(values: Iterable[dict], size: tuple[int, int]) -> Iterator[np.ndarray]:
    """Frames of an image column ({"bytes", "path"} per row, LeRobot's image feature), resized."""
    from PIL import Image

    for k, value in enumerate(values):
        try:
            with Image.open(io.BytesIO(value["bytes"])) as image:
                rgb = np.asarray(image.convert("RGB"))
        except Exception as error:  # PIL raises several types for a broken image
            raise FrameError(f"frame {k}: cannot decode its image ({type(error).__name__}: {error})") from None
        yield resize(av.VideoFrame.from_ndarray(rgb, format="rgb24"), size)


def copy_stream(path: Path, from_timestamp: float, length: int, fps: float, out_path: Path, out_fps: int) -> bool:
    """Remux the episode's `length` packets into `out_path` at `out_fps` (see the module)."""
    half = 0.5 / fps
    with av.open(str(path)) as source:
        stream = source.streams.video[0]
        source.seek(max(0, round((from_timestamp - half) / stream.time_base)), backward=True, any_frame=False,
                    stream=stream)
        packets = []
        for packet in source.demux(stream):
            if packet.pts is None or packet.size == 0:
                continue
            t = float(packet.pts * stream.time_base)
            if t < from_timestamp - half:
                continue
            if abs(t - (from_timestamp + len(packets) / fps)) >= half:
                return False  # a gap, or frames out of presentation order
            packets.append(packet)
            if len(packets) == length:
                break
        if len(packets) != length or not packets[0].is_keyframe:
            return False
        with av.open(str(out_path), "w", options={"movflags": "faststart"}) as out:
            out_stream = out.add_stream_from_template(template=stream, opaque=True)
            out_stream.time_base = Fraction(1, out_fps)
            for k, packet in enumerate(packets):
                packet.stream = out_stream
                packet.time_base = Fraction(1, out_fps)
                packet.pts = packet.dts = k
                packet.duration = 1
                out.mux(packet)
    return True
