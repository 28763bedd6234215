"""Where a resized mixture frame's time goes, per camera frame: decode, resize, encode (docs/benchmarks.md).

Times one camera of the DROID-shaped source that `bench/mixture_build.py` generates (180x320 AV1,
LeRobot's writer): decoding --frames frames in one pass (pyav, the builder's thread setting),
resizing them to 224x224 with the builder's `resize`, and encoding them with LeRobot's recording
encoder settings (`rgb_encoder_defaults()`), once with the encoder's default threads and once
with one thread (`lp=1`), wall time and process CPU time for each.

    .venv/bin/python bench/camera_frame_cost.py
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from fractions import Fraction
from pathlib import Path

import av

from lerobot_vlact.data.mixture.frames import resize


def timed(work):
    wall, cpu = time.perf_counter(), time.process_time()
    result = work()
    return result, time.perf_counter() - wall, time.process_time() - cpu


def decode(path: Path, frames: int) -> list:
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"
        decoded = []
        for frame in container.decode(stream):
            decoded.append(frame)
            if len(decoded) == frames:
                return decoded
    raise SystemExit(f"{path}: fewer than {frames} frames")


def encode(images: list, fps: int, threads: int | None) -> None:
    from lerobot.configs.video import rgb_encoder_defaults

    encoder = rgb_encoder_defaults()
    with tempfile.TemporaryDirectory() as folder, av.open(os.path.join(folder, "out.mp4"), "w") as out:
        stream = out.add_stream(encoder.vcodec, fps, options=encoder.get_codec_options(threads, as_strings=True))
        stream.pix_fmt = encoder.pix_fmt
        stream.height, stream.width = images[0].shape[:2]
        for index, image in enumerate(images):
            frame = av.VideoFrame.from_ndarray(image, format="rgb24")
            frame.pts, frame.time_base = index, Fraction(1, fps)
            out.mux(stream.encode(frame))
        out.mux(stream.encode())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--source", type=Path, default=Path("/tmp/vlact_mixture_bench/droid"),
                        help="a source written by bench/mixture_build.py")
    parser.add_argument("--frames", type=int, default=600)
    args = parser.parse_args()
    os.environ.setdefault("SVT_LOG", "1")
    path = sorted((args.source / "videos").rglob("*.mp4"))[0]
    decoded, *decode_s = timed(lambda: decode(path, args.frames))
    images, *resize_s = timed(lambda: [resize(frame, (224, 224)) for frame in decoded])
    rows = {"decode": decode_s, "resize to 224x224": resize_s}
    for threads in (None, 1):
        _, *rows[f"encode (threads {threads or 'default'})"] = timed(lambda: encode(images, 15, threads))
    print(f"{path} ({decoded[0].width}x{decoded[0].height}), {args.frames} frames, {os.cpu_count()} CPUs")
    print(json.dumps({name: {"wall_ms_per_frame": round(wall / args.frames * 1000, 3),
                             "cpu_ms_per_frame": round(cpu / args.frames * 1000, 3)}
                      for name, (wall, cpu) in rows.items()}, indent=1))


if __name__ == "__main__":
    main()
