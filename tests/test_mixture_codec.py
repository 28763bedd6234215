"""The mixture file's `video_codec` and `video_preset`: the mixture's encoder, its copy check, info.json, resume rule.

The source is AgileX-like (lerobot_vlact/testing/datasets_like.py): 2 episodes of 12 frames, video at
32x32 recorded by LeRobot's writer with its default codec (libsvtav1, stream codec "av1"). At the
mixture's size 32x32 a libsvtav1 mixture copies its streams (tests/test_mixture_build.py); an h264
mixture must decode and re-encode every one.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from lerobot_vlact.testing.datasets_like import agilex_like

from lerobot_vlact.data.mixture.cli import build_mixture, partial_folder

CAMERAS = ["observation.images.cam0", "observation.images.cam1"]
AGILEX_CAMERAS = dict(zip(["observation.images.cam_high", "observation.images.cam_left_wrist"], CAMERAS))


def spec(source, root, **overrides) -> dict:
    data = {"repo_id": "local/mixture", "root": str(root), "image_size": [32, 32], "chunk_size": 4, "cameras": CAMERAS,
            "sources": [{"root": str(source), "embodiment": "agilex", "cameras": dict(AGILEX_CAMERAS)}]}
    return {**data, **overrides}


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    return agilex_like(tmp_path_factory.mktemp("src") / "agilex", tasks=("fold the towel", "stack the cups"), steps=12,
                       size=(32, 32))


def test_an_h264_mixture_re_encodes_a_matching_av1_source_and_lerobot_decodes_it(source, tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = tmp_path / "mixture"
    info = build_mixture(spec(source, root, video_codec="h264"))
    written = info["report"]["local/agilex"]["written"]
    assert written["streams_copied"] == {}  # an AV1 stream is not the target stream of an h264 mixture
    assert written["streams_encoded"] == {CAMERAS[0]: 2, CAMERAS[1]: 2}  # 2 cameras x 2 episodes
    features = json.loads((root / "meta" / "info.json").read_text())["features"]
    for camera in CAMERAS:  # recorded as LeRobot records a stream: codec from the file, encoder settings beside it
        assert features[camera]["info"]["video.codec"] == "h264"
        assert features[camera]["info"]["video.pix_fmt"] == "yuv420p"
        assert features[camera]["info"]["video.g"] == 2 and features[camera]["info"]["video.crf"] == 30
    mixture = LeRobotDataset("local/mixture", root=root)
    original = LeRobotDataset("local/agilex", root=source)
    assert len(mixture) == 24  # 2 episodes x 12 frames, both at 25 fps
    for index in (0, 7, 12, 23):  # first frame, mid-GOP frame, second episode's first and last frames
        for key, target in AGILEX_CAMERAS.items():
            mine, theirs = mixture[index][target], original[index][key]  # (3, 32, 32) float in [0, 1]
            assert mine.shape == theirs.shape == (3, 32, 32)
            # a second lossy encode (CRF 30 of the decoded AV1 frame) of a smooth 32x32 scene: within 6 of 255
            # on average, and never a different image (a wrong frame differs by tens of levels)
            assert float((mine - theirs).abs().mean()) < 6 / 255, (index, key)


def test_a_bad_codec_is_refused_naming_the_key_before_anything_is_written(source, tmp_path):
    root = tmp_path / "mixture"
    with pytest.raises(ValueError, match=r"'video_codec': expected one of \['h264', 'hevc', 'libaom-av1', "
                                         r"'libsvtav1'\], found 'mpeg4'"):
        build_mixture(spec(source, root, video_codec="mpeg4"))
    with pytest.raises(ValueError, match=r"'video_codec': expected one of .*, found 'auto'"):  # resolves per machine
        build_mixture(spec(source, root, video_codec="auto"))
    assert not root.exists() and not partial_folder(root).exists()


def test_a_build_folder_of_another_codec_is_refused_naming_the_key(source, tmp_path):
    root = tmp_path / "mixture"
    folder = partial_folder(root)
    folder.mkdir()
    (folder / "plan.json").write_text(json.dumps({"video_codec": "libsvtav1"}))  # a build left by a kill
    with pytest.raises(ValueError, match=r"'video_codec': the build folder .* holds a build encoded with 'libsvtav1', "
                                         r"found 'h264'; set 'video_codec: libsvtav1' to resume it"):
        build_mixture(spec(source, root, video_codec="h264"))
    assert (folder / "plan.json").is_file() and not root.exists()  # left as it was
    (folder / "plan.json").write_text(json.dumps({}))  # written before the key existed: LeRobot's default codec
    with pytest.raises(ValueError, match=r"holds a build encoded with 'libsvtav1', found 'hevc'"):
        build_mixture(spec(source, root, video_codec="hevc"))


def test_a_preset_reaches_lerobots_encoder_and_a_bad_one_is_refused_naming_the_key(source, tmp_path):
    root = tmp_path / "mixture"
    build_mixture(spec(source, root, video_codec="h264", video_preset="ultrafast"))
    features = json.loads((root / "meta" / "info.json").read_text())["features"]
    assert features[CAMERAS[0]]["info"]["video.preset"] == "ultrafast"  # LeRobot records the encoder it was given
    bad = tmp_path / "bad"
    with pytest.raises(ValueError, match=r"'video_preset': expected one of \['ultrafast', .*'placebo'\] for h264, "
                                         r"found 'quick'"):  # FFmpeg would pass x264 an unknown name unchecked
        build_mixture(spec(source, bad, video_codec="h264", video_preset="quick"))
    with pytest.raises(ValueError, match=r"'video_preset': expected a preset libsvtav1 takes, found 99 "
                                         r"\(.*must be in \[-2.0, 13.0\]"):  # LeRobot's own range check
        build_mixture(spec(source, bad, video_preset=99))
    assert not bad.exists() and not partial_folder(bad).exists()
