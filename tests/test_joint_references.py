"""Joint angles back in the robot's own range: the equivalent angle nearest the joint's reference.

A 6-joint arm in degrees (units pi/180) whose joints run past 180 degrees: the layout keeps them on
the circle ([-pi, pi)), and the native side turns each back by k * 360 to the value nearest the
current joint state, else the centre of the training data's action range (docs/layout.md).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch
from lerobot_vlact.testing.datasets_like import DEGREE_ARM_JOINTS, degree_arm_like
from factories import TINY_HEAD_FLAGS, make_config, run, train_command
from lerobot.configs.types import FeatureType, PolicyFeature

from lerobot_vlact import VLActConfig, VLActPolicy, make_vlact_pre_post_processors
from lerobot_vlact.embodiments import Embodiment, LayoutTransform
from lerobot_vlact.policies.vlact.action_layout import ActionLayout
from lerobot_vlact.policies.vlact.heads import HeadInputs
from lerobot_vlact.policies.vlact.training_start import adopt_dataset
from lerobot_vlact.processors.raw_state import RAW_STATE_KEY
from lerobot_vlact.testing.host_syncs import HostSyncs

DEGREE = 0.017453292519943295  # pi / 180, as an embodiment file writes it
ARM = Embodiment("degree_arm", slots=(0, 1, 2, 3, 4, 5), kinds=("joint",) * 6, units=(DEGREE,) * 6)
NATIVE = [170.0, 179.0, 181.0, 190.0, 210.0, 100.0]
NEAR_185 = [170.0, 179.0, 181.0, 190.0, 210.0, 100.0]
NEAR_MINUS_175 = [-190.0, -181.0, -179.0, -170.0, -150.0, -260.0]
ON_THE_CIRCLE = [170.0, 179.0, -179.0, -170.0, -150.0, 100.0]  # no reference: [-180, 180)


def arm_file(folder: Path) -> Path:
    path = folder / "degree_arm.yaml"
    path.write_text(f"name: degree_arm\nslots: [0, 1, 2, 3, 4, 5]\nkinds: [joint, joint, joint, joint, joint, joint]\n"
                    f"units: [{', '.join([str(DEGREE)] * 6)}]\n")
    return path


ARM_TRANSFORM = LayoutTransform(ARM, dtype=torch.float64)


def layout_of(native: list[float]) -> torch.Tensor:
    return ARM_TRANSFORM.to_layout(torch.tensor([native], dtype=torch.float64))


def test_layout_transform_returns_the_equivalent_nearest_the_reference():
    layout = layout_of(NATIVE)
    torch.testing.assert_close(layout[0, 2], torch.tensor(math.radians(-179), dtype=torch.float64))  # on the circle
    near = ARM_TRANSFORM.to_native(layout, reference=torch.full((6,), 185.0, dtype=torch.float64))
    torch.testing.assert_close(near, torch.tensor([NEAR_185], dtype=torch.float64))
    far = ARM_TRANSFORM.to_native(layout, reference=torch.full((1, 6), -175.0, dtype=torch.float64))
    torch.testing.assert_close(far, torch.tensor([NEAR_MINUS_175], dtype=torch.float64))
    torch.testing.assert_close(ARM_TRANSFORM.to_native(layout), torch.tensor([ON_THE_CIRCLE], dtype=torch.float64))
    with pytest.raises(ValueError, match=r"embodiment 'degree_arm': reference: expected 6 native values per sample, "
                                         r"found shape \(5,\)"):
        ARM_TRANSFORM.to_native(layout, reference=torch.zeros(5))


def arm_config(tmp_path, **fields) -> VLActConfig:
    return make_config("unused", action_layout=True, embodiment=str(arm_file(tmp_path)),
                       input_features={"observation.images.front": PolicyFeature(FeatureType.VISUAL, (3, 32, 32)),
                                       "observation.state": PolicyFeature(FeatureType.STATE, (6,))},
                       output_features={"action": PolicyFeature(FeatureType.ACTION, (6,))}, **fields)


def test_action_layout_refers_to_the_range_centre_then_to_the_raw_state(tmp_path):
    chunk = layout_of(NATIVE).float().expand(2, 3, 20)  # (B, T, 20)
    near = ActionLayout(arm_config(tmp_path, action_range_centre=[185.0] * 6))
    torch.testing.assert_close(near.to_native(chunk), torch.tensor(NEAR_185).expand(2, 3, 6))
    far = ActionLayout(arm_config(tmp_path, action_range_centre=[-175.0] * 6))
    torch.testing.assert_close(far.to_native(chunk), torch.tensor(NEAR_MINUS_175).expand(2, 3, 6))
    # the current state of a joint wins over the range; a joint without a state dim (-1) or with a
    # non-finite state keeps the range's reference
    by_state = ActionLayout(arm_config(tmp_path, action_range_centre=[185.0] * 6, action_state_index=[5, 4, 3, 2, 1, -1]))
    state = torch.tensor([[0.0, -175.0, -175.0, -175.0, -175.0, 185.0],
                          [0.0, float("nan"), -175.0, -175.0, -175.0, -175.0]])
    torch.testing.assert_close(by_state.to_native(chunk, state), torch.tensor(
        [[[170.0, -181.0, -179.0, -170.0, -150.0, 100.0]] * 3,
         [[-190.0, -181.0, -179.0, -170.0, 210.0, 100.0]] * 3]))
    with HostSyncs() as syncs:
        by_state.to_native(chunk, state)
    assert syncs.calls == []  # the reference is chosen on the device
    with pytest.raises(ValueError, match=r"raw 'observation.state': expected \(2, 6\) .* found \(2, 5\)"):
        by_state.to_native(chunk, state[:, :5])


def test_no_recorded_range_keeps_the_circle_and_bad_references_are_named(tmp_path):
    chunk = layout_of(NATIVE).float()[:, None]
    torch.testing.assert_close(ActionLayout(arm_config(tmp_path)).to_native(chunk), torch.tensor([[ON_THE_CIRCLE]]))
    with pytest.raises(ValueError, match=r"--policy.action_range_centre: expected 6 values \(one per native action "
                                         r"dim of 'degree_arm'\), found 5"):
        ActionLayout(arm_config(tmp_path, action_range_centre=[0.0] * 5))
    with pytest.raises(ValueError, match=r"--policy.action_state_index: expected indices into the 6-dim "
                                         r"'observation.state' or -1, found \[0, 1, 2, 3, 4, 6\]"):
        ActionLayout(arm_config(tmp_path, action_state_index=[0, 1, 2, 3, 4, 6]))


def meta(action_names, state_names, state_dim=6, action_min=None, action_max=None):
    return SimpleNamespace(
        root=None, fps=30, robot_type=None,
        features={"action": {"dtype": "float32", "shape": [6], "names": action_names},
                  "observation.state": {"dtype": "float32", "shape": [state_dim], "names": state_names}},
        stats={"action": {"min": action_min or [170.0, 0.0, -10.0, 5.0, -90.0, 350.0],
                          "max": action_max or [190.0, 20.0, 10.0, 5.0, 90.0, 370.0]}})


def test_training_start_records_the_range_centre_and_the_state_dim_of_each_joint(tmp_path):
    config = arm_config(tmp_path)
    reordered = [DEGREE_ARM_JOINTS[i] for i in (1, 0, 2, 5, 4)] + ["gripper.pos"]
    adopt_dataset(config, meta(DEGREE_ARM_JOINTS, reordered))
    assert config.action_range_centre == [180.0, 10.0, 0.0, 5.0, 0.0, 360.0]
    assert config.action_state_index == [1, 0, 2, -1, 4, 3]  # by name; wrist_flex has no state dim
    adopt_dataset(config, meta(None, None))
    assert config.action_state_index == [0, 1, 2, 3, 4, 5]  # no names, same width: the same index
    changes = adopt_dataset(config, meta(None, None, state_dim=7))
    assert config.action_state_index == [-1] * 6  # no names, other width: none
    assert "action_state_index [0, 1, 2, 3, 4, 5] -> [-1, -1, -1, -1, -1, -1] (from the dataset)" in changes
    native = make_config("unused")  # no layout: nothing is wrapped, nothing recorded
    adopt_dataset(native, SimpleNamespace(root=None, fps=10, robot_type=None, features={}, stats={}))
    assert native.action_range_centre is None and native.action_state_index is None


def test_the_references_are_saved_in_config_json(tmp_path):
    from lerobot.configs.policies import PreTrainedConfig

    config = arm_config(tmp_path, action_range_centre=[180.0, 10.0, -20.0, 30.0, -40.0, 50.0],
                        action_state_index=[0, 1, 2, 3, 4, 5])
    config._save_pretrained(tmp_path)
    saved = json.loads((tmp_path / "config.json").read_text())
    assert saved["action_range_centre"] == [180.0, 10.0, -20.0, 30.0, -40.0, 50.0]
    restored = PreTrainedConfig.from_pretrained(tmp_path)
    assert restored.action_range_centre == [180.0, 10.0, -20.0, 30.0, -40.0, 50.0]
    assert restored.action_state_index == [0, 1, 2, 3, 4, 5]


def test_the_preprocessor_keeps_the_raw_state_before_normalising(tmp_path):
    config = arm_config(tmp_path)
    stats = {"observation.state": {"mean": torch.full((6,), 100.0), "std": torch.full((6,), 50.0)},
             "action": {"mean": torch.zeros(6), "std": torch.ones(6)}}
    pre, _ = make_vlact_pre_post_processors(config, stats)
    raw = {"observation.images.front": torch.rand(1, 3, 32, 32), "task": ["turn the knob"],
           "observation.state": torch.tensor([[190.0, 10.0, -20.0, 30.0, -40.0, 50.0]])}
    batch = pre(raw)
    torch.testing.assert_close(batch[RAW_STATE_KEY], torch.tensor([[190.0, 10.0, -20.0, 30.0, -40.0, 50.0]]))
    torch.testing.assert_close(batch["observation.state"], torch.tensor([[1.8, -1.8, -2.4, -1.4, -2.8, -1.0]]))


@pytest.mark.subprocess
@pytest.mark.slow
def test_an_arm_trained_past_180_degrees_is_commanded_past_180(tiny_vlm, tmp_path):
    """Recorded 170 -> 190 (mostly 190): the restored policy answers near 190, where the old wrap
    answered -170; with the preprocessor's raw state and with the range alone (an older pipeline)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_pre_post_processors

    data = degree_arm_like(tmp_path / "arm")
    out = tmp_path / "run"
    run(train_command(tiny_vlm, data, out, "--policy.action_layout=true", f"--policy.embodiment={arm_file(tmp_path)}",
                      *TINY_HEAD_FLAGS, "--policy.optimizer_lr=3e-3", "--policy.scheduler_warmup_steps=1",
                      "--policy.scheduler_decay_steps=100", repo_id="local/arm", steps=30, batch_size=4, log_freq=10))
    model_dir = out / "checkpoints" / "last" / "pretrained_model"
    saved = json.loads((model_dir / "config.json").read_text())
    assert saved["action_range_centre"] == pytest.approx([180.0, 10.0, -20.0, 30.0, -40.0, 50.0])
    assert saved["action_state_index"] == [0, 1, 2, 3, 4, 5]
    policy = VLActPolicy.from_pretrained(model_dir).eval()
    pre, _ = make_pre_post_processors(policy.config, pretrained_path=str(model_dir))
    frame = LeRobotDataset("local/arm", root=data)[12]  # shoulder pan at 190
    batch = pre({k: frame[k] for k in ("observation.images.front", "observation.state", "task")})
    layout = policy.heads["oft"].sample(*policy._encode(batch), HeadInputs())[..., 0]
    old_answer = torch.rad2deg(torch.remainder(layout + math.pi, 2 * math.pi) - math.pi)
    assert (old_answer < -150).all(), old_answer  # learnt as -170 on the circle: the old code answered that
    with_state = policy.predict_action_chunk(batch)[..., 0]
    assert ((with_state > 150) & (with_state < 210)).all(), with_state
    batch.pop(RAW_STATE_KEY)
    with_range = policy.predict_action_chunk(batch)[..., 0]
    assert ((with_range > 150) & (with_range < 210)).all(), with_range
