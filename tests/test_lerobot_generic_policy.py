"""LeRobot 0.6.1's generic policy tests (tests/policies/test_policies.py: `test_get_policy_and_config_classes`,
`test_policy_defaults`, `test_save_and_load_pretrained`), done for `vlact` in our own words.

The dataset metadata is what LeRobot's `dummy_dataset_metadata` fixture describes (one 84x84 video camera,
a 6-dof state and action, one episode of one frame, one task), here recorded through LeRobot's public
API and read back as `LeRobotDatasetMetadata`. The configs keep every VLAct default except
`vlm_name_or_path`, set to the tiny test backbone where a model is built (the default is
Qwen3-VL-4B, a download). LeRobot's test session imports `datasets` (its dataset fixtures) before any
policy plugin; the slow test reruns this file in that order.
"""

from __future__ import annotations

import inspect
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from factories import ENV
from lerobot.configs.types import FeatureType
from lerobot.policies.factory import get_policy_class, make_policy_config
from lerobot.utils.feature_utils import dataset_to_policy_features

JOINTS = ["shoulder_pan", "shoulder_lift", "elbow_flex", "wrist_flex", "wrist_roll", "gripper"]


@pytest.fixture
def dummy_dataset_metadata(tmp_path):
    from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    features = {
        "observation.images.laptop": {"dtype": "video", "shape": (84, 84, 3), "names": ["height", "width", "channels"]},
        "action": {"dtype": "float32", "shape": (6,), "names": JOINTS},
        "observation.state": {"dtype": "float32", "shape": (6,), "names": JOINTS},
    }
    root = tmp_path / "init"
    dataset = LeRobotDataset.create(repo_id="dummy/repo", fps=30, features=features, root=root,
                                    robot_type="dummy_robot", use_videos=True)
    dataset.add_frame({"observation.images.laptop": np.zeros((84, 84, 3), np.uint8), "task": "Perform action 0.",
                       "action": np.zeros(6, np.float32), "observation.state": np.zeros(6, np.float32)})
    dataset.save_episode()
    dataset.finalize()
    meta = LeRobotDatasetMetadata("dummy/repo", root=root)
    assert (meta.total_episodes, meta.total_frames, meta.total_tasks) == (1, 1, 1)
    return meta


def default_config(dataset_metadata, **model_fields):
    """VLAct's defaults, with the features LeRobot's generic tests give every policy."""
    config = make_policy_config("vlact", **model_fields)
    features = dataset_to_policy_features(dataset_metadata.features)
    config.output_features = {key: ft for key, ft in features.items() if ft.type is FeatureType.ACTION}
    config.input_features = {key: ft for key, ft in features.items() if key not in config.output_features}
    return config


def test_get_policy_and_config_classes():
    policy_cls = get_policy_class("vlact")
    config = make_policy_config("vlact")
    assert policy_cls.name == "vlact"
    assert type(config).__name__ == "VLActConfig"
    annotation = inspect.signature(policy_cls.__init__).parameters["config"].annotation
    assert isinstance(annotation, type) and issubclass(config.__class__, annotation)


def test_policy_defaults(dummy_dataset_metadata, tiny_vlm):
    config = default_config(dummy_dataset_metadata, vlm_name_or_path=tiny_vlm)
    assert sorted(config.input_features) == ["observation.images.laptop", "observation.state"]
    assert config.input_features["observation.images.laptop"].shape == (3, 84, 84)
    assert config.output_features["action"].shape == (6,)
    get_policy_class("vlact")(config)


def test_save_and_load_pretrained(dummy_dataset_metadata, tiny_vlm, tmp_path):
    policy_cls = get_policy_class("vlact")
    config = default_config(dummy_dataset_metadata, vlm_name_or_path=tiny_vlm)
    policy = policy_cls(config)
    policy.to(config.device)
    policy.save_pretrained(tmp_path / "saved")
    loaded = policy_cls.from_pretrained(tmp_path / "saved", config=config)
    torch.testing.assert_close(list(policy.parameters()), list(loaded.parameters()), rtol=0, atol=0)


@pytest.mark.subprocess
@pytest.mark.slow
def test_the_generic_tests_pass_with_datasets_imported_before_the_plugin():
    """As in LeRobot's own test session, where `datasets` is loaded before `vlact` is registered."""
    run_this_file = (
        "import sys, datasets, pytest; "
        f"sys.exit(pytest.main(['-p', 'no:cacheprovider', '-q', '-m', 'not slow', {str(Path(__file__))!r}]))"
    )
    result = subprocess.run([sys.executable, "-c", run_this_file], env=ENV, capture_output=True, text=True,
                            timeout=900, cwd=Path(__file__).parent.parent)
    assert result.returncode == 0, result.stdout[-4000:]
    assert result.stdout.splitlines()[-1].startswith("3 passed"), result.stdout[-4000:]
