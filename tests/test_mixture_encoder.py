"""The shard writer's encoder (`lerobot_vlact/data/mixture/encoder.py`): its image statistics against LeRobot's,
the skipped row-by-row image embedding, and a camera's frames pulled, scaled and encoded in its own thread."""

from __future__ import annotations

import av
import datasets
import numpy as np
import pytest
from lerobot.datasets import dataset_writer
from lerobot.datasets.compute_stats import get_feature_stats
from PIL import Image

from lerobot_vlact.data.mixture.encoder import EpisodeVideos, _embedding_only_images, image_stats
from lerobot_vlact.data.mixture.frames import FrameError, video_frames
from lerobot_vlact.data.mixture.sources import mixture_encoder


@pytest.mark.parametrize("low, high, count", [(20, 230, 100), (0, 256, 7), (100, 101, 3)])
def test_image_stats_are_lerobots_feature_stats(low, high, count):
    rng = np.random.default_rng(low)
    images = [rng.integers(low, high, (3, 40, 50), dtype=np.uint8) for _ in range(count)]
    theirs = get_feature_stats(np.stack(images), axis=(0, 2, 3), keepdims=True)
    mine = image_stats(images)
    assert mine.keys() == theirs.keys()
    for name in ("min", "max", "count", "q01", "q10", "q50", "q90", "q99"):  # the same histogram: equal
        np.testing.assert_array_equal(mine[name], theirs[name].reshape(-1), err_msg=name)
        assert mine[name].dtype == theirs[name].dtype, name
    exact = np.stack(images).astype(np.float64)
    # LeRobot sums the float32 pixels (8e-4 off in std here); these come from exact counts, rounded to float32
    np.testing.assert_allclose(mine["mean"], exact.mean(axis=(0, 2, 3)), rtol=1e-6)
    np.testing.assert_allclose(mine["std"], exact.std(axis=(0, 2, 3)), rtol=1e-6)
    np.testing.assert_allclose(mine["std"], theirs["std"].reshape(-1), rtol=2e-3)
    assert mine["mean"].dtype == mine["std"].dtype == np.float32


def test_embedding_is_skipped_only_for_a_dataset_without_images():
    plain = datasets.Dataset.from_dict({"action": [[0.5, 1.0]] * 3})
    image = Image.fromarray(np.full((4, 4, 3), 7, dtype=np.uint8))
    with_images = datasets.Dataset.from_dict({"image": [image] * 2}, features=datasets.Features(
        {"image": datasets.Image()}))
    lerobots = dataset_writer.embed_images
    with _embedding_only_images():
        assert dataset_writer.embed_images(plain) is plain  # nothing to embed: the rows as they are
        embedded = dataset_writer.embed_images(with_images)
        assert embedded is not with_images and embedded.with_format("arrow")[:]["image"][0]["bytes"].as_py()
    assert dataset_writer.embed_images is lerobots


def write_video(path, frames: int, size=(36, 64)) -> None:
    with av.open(str(path), "w") as container:
        stream = container.add_stream("libx264", 10, options={"g": "2", "crf": "20"})
        stream.height, stream.width, stream.pix_fmt = *size, "yuv420p"
        for k in range(frames):
            image = np.zeros((*size, 3), dtype=np.uint8)
            image[..., 0] = 20 * k  # a level per frame: the frame's index can be read back
            image[..., 1] = 90
            container.mux(stream.encode(av.VideoFrame.from_ndarray(image, format="rgb24")))
        container.mux(stream.encode())


def decoded(path) -> np.ndarray:
    with av.open(str(path)) as container:
        return np.stack([f.to_ndarray(format="rgb24") for f in container.decode(container.streams.video[0])])


def test_a_camera_is_decoded_scaled_and_encoded_in_its_thread_and_a_missing_frame_is_raised_as_is(tmp_path):
    source = tmp_path / "source.mp4"
    write_video(source, 8)
    videos = EpisodeVideos(10, mixture_encoder("h264", "ultrafast"))
    timestamps = np.arange(6) / 10
    frames = video_frames(source, 0.1, timestamps, 10, (16, 24), videos.encoder.pix_fmt)  # frames 1..6
    constant = (np.full((16, 24, 3), 128, dtype=np.uint8) for _ in range(6))
    videos.encode({"cam0": frames, "cam1": constant}, 6, tmp_path)
    results = videos.finish_episode()
    moving, still = decoded(results["cam0"][0]), decoded(results["cam1"][0])
    assert moving.shape == still.shape == (6, 16, 24, 3)
    np.testing.assert_allclose(moving[..., 0].mean(axis=(1, 2)), 20 * np.arange(1, 7), atol=4)
    assert np.abs(still.astype(int) - 128).max() <= 3
    assert results["cam1"][1]["count"].tolist() == [6] and results["cam1"][1]["min"].shape == (3,)

    too_many = video_frames(source, 0.1, np.arange(9) / 10, 10, (16, 24), videos.encoder.pix_fmt)
    with pytest.raises(FrameError, match="expected 9 frames from 0.100s, found 7"):
        videos.encode({"cam0": too_many}, 9, tmp_path)
