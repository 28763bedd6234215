"""Video decoding through the plugin: where FFmpeg is missing, LeRobot's torchcodec fallback warning is one
line and pyav decodes; the plugin leaves torchcodec's import state (`sys.modules`) to Python, so `datasets`,
which checks `"torchcodec" in sys.modules`, works whichever of the two is imported first."""

from __future__ import annotations

import logging
import subprocess
import sys

import numpy as np
import pytest
from factories import ENV

from lerobot_vlact.video_decoder import LEROBOT_LOGGER, OneLineTorchcodecFallback, shorten_torchcodec_fallback_warning

PROBE = "from lerobot.configs.default import DatasetConfig; print(DatasetConfig(repo_id='local/x').video_backend)"


def python(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], env=ENV, capture_output=True, text=True, timeout=120)


@pytest.fixture(scope="module")
def torchcodec_loads() -> bool:
    return python("import torchcodec").returncode == 0


@pytest.mark.subprocess
def test_lerobot_picks_its_decoder_with_a_one_line_warning_through_the_plugin(torchcodec_loads):
    result = python(f"import lerobot_policy_vlact; import lerobot.datasets.lerobot_dataset; {PROBE}")
    assert result.returncode == 0, result.stderr[-3000:]
    assert "Traceback" not in result.stderr and "libtorchcodec" not in result.stderr, result.stderr[-3000:]
    assert result.stdout.split()[-1] == ("torchcodec" if torchcodec_loads else "pyav")
    if not torchcodec_loads:  # this machine lacks FFmpeg's shared libraries: LeRobot alone prints the traceback
        said = [line for line in result.stderr.splitlines() if "torchcodec" in line]
        assert len(said) == 1 and "cannot be loaded" in said[0] and "pyav" in said[0], result.stderr[-3000:]
        bare = python(PROBE)
        assert "Traceback" in bare.stderr and bare.stdout.split()[-1] == "pyav"


def warning(message: str) -> logging.LogRecord:
    return logging.LogRecord(LEROBOT_LOGGER, logging.WARNING, "import_utils.py", 78, message, (), None)


def test_only_lerobots_error_then_fallback_warning_is_cut_to_one_line():
    cut = warning("Could not load libtorchcodec. Likely causes:\n  1. FFmpeg is not installed\n"
                  "'torchcodec' is installed but cannot be loaded (see the error above). "
                  "Falling back to 'pyav' as a default decoder.")
    assert OneLineTorchcodecFallback().filter(cut)
    assert cut.getMessage() == ("'torchcodec' is installed but cannot be loaded (2-line import error left out; "
                                "`python -c \"import torchcodec\"` prints it). Falling back to 'pyav' as a default decoder.")
    other = "'torchcodec' is not available in your platform, falling back to 'pyav' as a default decoder"
    kept = warning(other)
    assert OneLineTorchcodecFallback().filter(kept) and kept.getMessage() == other
    shorten_torchcodec_fallback_warning()  # the plugin did it once at import already
    assert sum(isinstance(f, OneLineTorchcodecFallback) for f in logging.getLogger(LEROBOT_LOGGER).filters) == 1


# `datasets.features.features._cast_to_python_objects` (behind `cast_to_python_objects`, which
# `Dataset.from_dict` and LeRobot's `save_episode` go through) imports `torchcodec.decoders` whenever
# `datasets.config.TORCHCODEC_AVAILABLE and "torchcodec" in sys.modules`.
DATASETS_PATH = (
    "import sys, datasets, lerobot_vlact; from datasets import config; "
    "from datasets.features.features import cast_to_python_objects; "
    "print(sys.modules.get('torchcodec', 'absent') is not None, config.TORCHCODEC_AVAILABLE); "
    "print(cast_to_python_objects({'stats': [[0.5, 0.25]]})); "
    "print(datasets.Dataset.from_dict({'stats': [[0.5, 0.25]]}).to_dict())"
)


@pytest.mark.subprocess
@pytest.mark.slow
@pytest.mark.parametrize("first", ["datasets", "lerobot_vlact"])
def test_datasets_casts_and_builds_after_the_plugin_is_imported(first):
    bare = python("from datasets import config; print(config.TORCHCODEC_AVAILABLE)")
    assert bare.returncode == 0, bare.stderr[-3000:]
    result = python(f"import {first}; {DATASETS_PATH}")
    assert result.returncode == 0, result.stderr[-3000:]
    assert result.stdout.splitlines()[-3:] == [
        f"True {bare.stdout.split()[-1]}",  # no None entry; datasets sees torchcodec as it does without the plugin
        "{'stats': [[0.5, 0.25]]}",
        "{'stats': [[0.5, 0.25]]}",
    ]


@pytest.mark.subprocess
def test_video_dataset_decodes_with_the_default_backend(tmp_path, torchcodec_loads):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    features = {
        "observation.images.cam": {"dtype": "video", "shape": (32, 32, 3), "names": ["height", "width", "channels"]},
        "action": {"dtype": "float32", "shape": (2,), "names": None},
    }
    dataset = LeRobotDataset.create(repo_id="local/video", fps=10, features=features, root=tmp_path / "video",
                                    robot_type="panda", use_videos=True)
    for i in range(6):
        dataset.add_frame({"observation.images.cam": np.full((32, 32, 3), 20 * i, dtype=np.uint8),
                           "action": np.array([i, -i], dtype=np.float32), "task": "pick up the bowl"})
    dataset.save_episode()
    dataset.finalize()

    back = LeRobotDataset("local/video", root=tmp_path / "video")
    assert back._video_backend == ("torchcodec" if torchcodec_loads else "pyav")
    assert back.meta.video_keys == ["observation.images.cam"]
    for i in range(6):
        frame = back[i]
        assert tuple(frame["observation.images.cam"].shape) == (3, 32, 32)
        assert abs(float(frame["observation.images.cam"].mean()) * 255 - 20 * i) < 3  # lossy AV1, flat frames
        assert frame["action"].tolist() == [i, -i]
