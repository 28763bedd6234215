"""Bad input fails early with a message naming the key, what was expected and what was found."""

from __future__ import annotations

import subprocess
from types import SimpleNamespace

import pytest
import torch
from factories import BIN, ENV, make_batch, make_config, make_stats

from lerobot_vlact import VLActPolicy, make_vlact_pre_post_processors
from lerobot_vlact.policies.vlact.config_errors import VLActConfigError
from lerobot_vlact.policies.vlact.training_start import adopt_dataset


@pytest.fixture()
def preprocessor(tiny_vlm):
    pre, _ = make_vlact_pre_post_processors(make_config(tiny_vlm), make_stats())
    return pre


def test_missing_camera(tiny_vlm, preprocessor):
    policy = VLActPolicy(make_config(tiny_vlm))
    batch = make_batch()
    del batch["observation.images.image2"]
    with pytest.raises(KeyError, match=r"camera 'observation.images.image2': expected .* found only \['observation.images.image'\]"):
        policy.forward(preprocessor(batch))


def test_a_training_batch_camera_the_policy_does_not_read_is_named_once(tiny_vlm, preprocessor, caplog):
    """As after `--policy.path` with a --rename_map onto a camera name the checkpoint never had."""
    policy = VLActPolicy(make_config(tiny_vlm)).train()
    batch = make_batch()
    batch["observation.images.cam2"] = batch["observation.images.image"].clone()
    with caplog.at_level("WARNING"):
        policy.forward(preprocessor(batch))
        policy.forward(preprocessor(batch))
    warnings = [r.getMessage() for r in caplog.records if "not inputs of this policy" in r.getMessage()]
    assert warnings == [
        "cameras ['observation.images.cam2'] of the training batch are not inputs of this policy, which reads "
        "['observation.images.image', 'observation.images.image2'] (the cameras it was built or pre-trained with); "
        "they are ignored. Map your cameras onto those names with --rename_map to train on them."]


def test_action_dimension_differs_from_config(tiny_vlm, preprocessor):
    policy = VLActPolicy(make_config(tiny_vlm))
    batch = preprocessor(make_batch())
    batch["action"] = batch["action"][..., :6]
    with pytest.raises(ValueError, match=r"'action': expected \(B, 4, 7\), found \(2, 4, 6\)"):
        policy.forward(batch)


def test_stats_of_another_action_dimension(tiny_vlm):
    stats = make_stats()
    stats["action"] = {"mean": torch.zeros(6), "std": torch.ones(6)}
    with pytest.raises(ValueError, match=r"stats 'action.mean': expected shape \(7,\) .* found \(6,\)"):
        make_vlact_pre_post_processors(make_config(tiny_vlm), stats)


@pytest.mark.parametrize("task", ["", "   "])
def test_empty_task(preprocessor, task):
    batch = make_batch()
    batch["task"] = ["pick up the bowl", task]
    with pytest.raises(ValueError, match=r"'task'\[1\]: expected a non-empty instruction string, found"):
        preprocessor(batch)


def test_image_of_wrong_dtype(preprocessor):
    batch = make_batch()
    batch["observation.images.image"] = (batch["observation.images.image"] * 255).to(torch.uint8)
    with pytest.raises(TypeError, match=r"camera 'observation.images.image': expected a float image .* found torch.uint8"):
        preprocessor(batch)


def test_image_of_wrong_shape(preprocessor):
    batch = make_batch()
    batch["observation.images.image"] = batch["observation.images.image"].permute(0, 2, 3, 1)  # channels last
    with pytest.raises(ValueError, match=r"camera 'observation.images.image': expected shape \(B, 3, H, W\) .* found \(2, 48, 48, 3\)"):
        preprocessor(batch)


def test_unknown_backbone_folder(tmp_path, tiny_vlm):
    missing = tmp_path / "no_such_model"
    with pytest.raises(FileNotFoundError, match=r"--policy.vlm_name_or_path: .* found '.*no_such_model', which is not an existing folder"):
        VLActPolicy(make_config(str(missing)))
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match=r"--policy.vlm_name_or_path: expected a Qwen3-VL folder with config.json"):
        VLActPolicy(make_config(str(tmp_path / "empty")))


def test_missing_normalisation_stats(tiny_vlm):
    stats = make_stats()
    del stats["action"]["std"]
    with pytest.raises(ValueError, match=r"normalisation stats for 'action' \(MEAN_STD\): expected \['mean', 'std'\], found \['mean'\]"):
        make_vlact_pre_post_processors(make_config(tiny_vlm), stats)


def test_the_prompt_name_is_the_robot_type_adopted_when_training_starts():
    config = make_config("unused", embodiment=None)
    with pytest.raises(ValueError, match=r"--policy.embodiment: expected a robot name for the prompt, found none "
                                         r"\(the dataset has no robot_type either\)"):
        make_vlact_pre_post_processors(config, make_stats())
    adopt_dataset(config, SimpleNamespace(root=None, features={}, robot_type="so100_follower", fps=30))
    assert config.embodiment == "so100_follower"
    make_vlact_pre_post_processors(config, make_stats())  # the name is there now: no error


def test_config_field_errors(tiny_vlm):
    with pytest.raises(VLActConfigError, match=r"--policy.n_action_steps: expected between 1 and chunk_size=4, found 5"):
        make_config(tiny_vlm, n_action_steps=5)
    with pytest.raises(VLActConfigError, match=r"--policy.image_size: expected \(height, width\), two positive whole "
                                               r"numbers of pixels, found \(0, 64\)"):
        make_config(tiny_vlm, image_size=(0, 64))
    with pytest.raises(ValueError, match=r"--policy.image_size: expected \(height, width\), each a multiple of 32 "
                                         r"\(the backbone's patch 16 x merge 2\), found \(100, 100\)"):
        VLActPolicy(make_config(tiny_vlm, image_size=(100, 100)))  # the backbone's geometry, before its weights
    with pytest.raises(VLActConfigError, match=r"--policy.dtype: expected one of .* found 'fp8'"):
        make_config(tiny_vlm, dtype="fp8")


@pytest.mark.subprocess
@pytest.mark.parametrize("args, message", [
    (["--policy.heads=[oft,diffusion]"], "--policy.heads: expected a non-empty subset of ['oft', 'pi', 'gr00t', 'fast'], found ['oft', 'diffusion']"),
    (["--policy.chunk_size=0"], "--policy.chunk_size: expected >= 1, found 0"),
    (["--policy.chunk_size=4", "--policy.n_action_steps=5"],
     "--policy.n_action_steps: expected between 1 and chunk_size=4, found 5"),
    (["--policy.image_size=[0,0]"], "--policy.image_size: expected (height, width), two positive whole numbers of pixels, found (0, 0)"),
    (["--policy.heads=[oft]", "--policy.inference_head=pi"], "--policy.inference_head: expected one of ['oft'], found 'pi'"),
    (["--policy.dtype=fp8"], "--policy.dtype: expected one of ('float32', 'bfloat16', 'float16'), found 'fp8'"),
])
def test_config_errors_reach_the_command_line(tmp_path, args, message):
    """Stock lerobot-train: each check's own message on stderr and a non-zero exit, not draccus'
    "Couldn't instantiate class VLActConfig"."""
    cmd = [str(BIN / "lerobot-train"), "--policy.type=vlact", *args, "--dataset.repo_id=local/none",
           f"--output_dir={tmp_path / 'run'}"]
    result = subprocess.run(cmd, env=ENV, capture_output=True, text=True, timeout=120)
    assert result.returncode != 0
    assert message in result.stderr, result.stderr[-3000:]
    assert "Couldn't instantiate" not in result.stderr
    assert not (tmp_path / "run").exists()


def test_truncated_checkpoint_weights_name_the_file(tiny_vlm, tmp_path):
    VLActPolicy(make_config(tiny_vlm)).save_pretrained(tmp_path / "checkpoint")
    weights = tmp_path / "checkpoint" / "model.safetensors"
    weights.write_bytes(weights.read_bytes()[: weights.stat().st_size // 2])  # an interrupted copy
    size = weights.stat().st_size
    with pytest.raises(ValueError, match=rf"{weights}: expected a complete safetensors file, found {size} bytes "
                                         r"that do not parse \(.*\); the file is truncated or corrupt"):
        VLActPolicy.from_pretrained(tmp_path / "checkpoint")


def test_a_camera_missing_at_inference_is_named(tiny_vlm, preprocessor):
    policy = VLActPolicy(make_config(tiny_vlm)).eval()
    batch = make_batch(with_action=False)
    batch["observation.images.cam0"] = batch.pop("observation.images.image")  # a wrong --rename_map target
    with pytest.raises(KeyError, match=r"camera 'observation.images.image': expected in the observation, found only \['observation.images.cam0', 'observation.images.image2'\]"):
        policy.select_action(preprocessor(batch))
