"""Contracts of LeRobot 0.6.1's generic policy tests (tests/policies/test_policies.py) checked for `vlact`
at test sizes: construction from a recorded dataset's features, exact save/load, and saving a
pre-gathered (FSDP-style) state dict as one safetensors file. The tests LeRobot runs at each policy's
defaults (class lookup by name included) are in test_lerobot_generic_policy.py."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from lerobot.configs.types import FeatureType
from lerobot.policies.factory import get_policy_class, make_policy_config
from lerobot.utils.feature_utils import dataset_to_policy_features


@pytest.fixture(scope="module")
def dataset_features(tmp_path_factory):
    """Features of a one-camera, 6-dof dataset like LeRobot's generic-test dataset (84x84 camera)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    names = ["shoulder_pan", "shoulder_lift", "elbow_flex", "wrist_flex", "wrist_roll", "gripper"]
    features = {
        "observation.images.laptop": {"dtype": "image", "shape": (84, 84, 3), "names": ["height", "width", "channels"]},
        "observation.state": {"dtype": "float32", "shape": (6,), "names": names},
        "action": {"dtype": "float32", "shape": (6,), "names": names},
    }
    root = tmp_path_factory.mktemp("generic") / "ds"
    dataset = LeRobotDataset.create(repo_id="local/generic", fps=30, features=features, root=root,
                                    robot_type="so100", use_videos=False)
    for _ in range(3):
        dataset.add_frame({"observation.images.laptop": np.zeros((84, 84, 3), np.uint8), "task": "pick the cube",
                           "observation.state": np.zeros(6, np.float32), "action": np.zeros(6, np.float32)})
    dataset.save_episode()
    dataset.finalize()
    return dataset_to_policy_features(dataset.meta.features)


def configured(tiny_vlm, features):
    config = make_policy_config("vlact", vlm_name_or_path=tiny_vlm, device="cpu", dtype="float32", chunk_size=4,
                                n_action_steps=4, oft_hidden_dim=32, image_size=(64, 64), embodiment="so100")
    config.output_features = {k: f for k, f in features.items() if f.type is FeatureType.ACTION}
    config.input_features = {k: f for k, f in features.items() if k not in config.output_features}
    return config


def test_construction_from_dataset_features_and_exact_save_load(tiny_vlm, dataset_features, tmp_path):
    policy_cls = get_policy_class("vlact")
    config = configured(tiny_vlm, dataset_features)
    policy = policy_cls(config)
    policy.to(config.device)
    policy.save_pretrained(tmp_path / "saved")
    loaded = policy_cls.from_pretrained(tmp_path / "saved", config=config)
    torch.testing.assert_close(list(policy.parameters()), list(loaded.parameters()), rtol=0, atol=0)


def test_save_pretrained_with_a_gathered_state_dict_writes_one_file(tiny_vlm, dataset_features, tmp_path):
    policy_cls = get_policy_class("vlact")
    config = configured(tiny_vlm, dataset_features)
    policy = policy_cls(config)
    policy.save_pretrained(tmp_path / "fsdp", state_dict=policy.state_dict())
    assert (tmp_path / "fsdp" / "model.safetensors").is_file()
    assert not (tmp_path / "fsdp" / "model.safetensors.index.json").exists()
    loaded = policy_cls.from_pretrained(tmp_path / "fsdp", config=config)
    torch.testing.assert_close(list(policy.parameters()), list(loaded.parameters()), rtol=0, atol=0)
