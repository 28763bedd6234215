"""The 20-dim action layout: embodiments, their transforms (the paper's equations), masks, errors."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch
from factories import TINY_HEADS, make_batch, make_config, make_stats

from lerobot_vlact import VLActPolicy, make_vlact_pre_post_processors
from lerobot_vlact.embodiments import Embodiment, get_embodiment

REPO = Path(__file__).resolve().parents[1]
SO100 = str(REPO / "configs/embodiments/so100_joints.yaml")


def native_sample(embodiment: Embodiment, n: int = 6) -> torch.Tensor:
    """Values in each dim's native convention: joints near +-pi (in the file's units), grippers
    inside (open, closed), deltas in [-1, 1]."""
    g = torch.Generator().manual_seed(0)
    units = embodiment.units or (1.0,) * embodiment.action_dim
    columns = []
    for kind, unit in zip(embodiment.kinds, units):
        if kind == "joint":
            columns.append(((torch.rand(n, generator=g) * 2 - 1) * 0.2 + math.pi * 0.99) * torch.sign(torch.randn(n, generator=g)) / unit)
        elif kind == "gripper":
            low, high = sorted(embodiment.gripper_range)
            columns.append(low + torch.rand(n, generator=g) * (high - low))
        else:
            columns.append(torch.rand(n, generator=g) * 2 - 1)
    return torch.stack(columns, dim=-1).double()


@pytest.mark.parametrize("name", ["franka", "franka_libero", "agilex", SO100])
def test_layout_round_trip(name):
    embodiment = get_embodiment(name)
    native = native_sample(embodiment)
    layout = embodiment.to_layout(native, fps=20.0)
    assert layout.shape == (6, 20)
    assert torch.count_nonzero(layout[:, ~embodiment.dim_mask]) == 0
    back = embodiment.from_layout(layout, fps=20.0)
    joints = torch.tensor([k == "joint" for k in embodiment.kinds])
    torch.testing.assert_close(back[:, ~joints], native[:, ~joints], atol=1e-9, rtol=0)
    units = torch.tensor(embodiment.units or (1.0,) * embodiment.action_dim, dtype=torch.float64)
    # joints come back wrapped: equal as angles
    difference = (back[:, joints] - native[:, joints]) * units[joints]
    torch.testing.assert_close(torch.remainder(difference + math.pi, 2 * math.pi) - math.pi,
                               torch.zeros_like(difference), atol=1e-9, rtol=0)


def test_transforms_follow_the_paper():
    """Delta EEF: x unit x fps (per second), then / 0.5 (translation) and / 1.0 (rotation); joints
    wrapped to [-pi, pi); grippers min-max to [0, 1] with 0 open and 1 closed, whatever the robot."""
    libero = get_embodiment("panda")  # LIBERO datasets' robot_type
    assert libero.name == "franka_libero"
    command = torch.tensor([[0.2, -0.4, 0.0, 0.02, 0.0, -0.05, -1.0], [0.0, 0.0, 0.1, 0.0, 0.0, 0.0, 1.0]])
    layout = libero.to_layout(command, fps=20.0)
    # a command of 0.2 moves 0.2 x 0.0125 m per step (measured), at 20 Hz 0.05 m/s -> / 0.5
    torch.testing.assert_close(layout[0, 12:15], torch.tensor([0.2 * 0.0125 * 20 / 0.5, -0.4 * 0.0125 * 20 / 0.5, 0.0]))
    torch.testing.assert_close(layout[0, 15:18], torch.tensor([0.02 * 0.12 * 20, 0.0, -0.05 * 0.12 * 20]))
    assert layout[:, 18].tolist() == [0.0, 1.0]  # -1 open -> 0, +1 closed -> 1
    droid = get_embodiment("franka")  # metres and radians per step already
    torch.testing.assert_close(droid.to_layout(torch.tensor([[0.01, 0, 0, 0.05, 0, 0, 1.0]]), fps=15.0)[0, [12, 15, 18]],
                               torch.tensor([0.01 * 15 / 0.5, 0.05 * 15 / 1.0, 1.0]))
    agilex = get_embodiment("agilex")
    native = torch.zeros(1, 14)
    native[0, 0], native[0, 6], native[0, 13] = 3.5, 1.0, 0.0  # joint past pi; left open, right closed
    layout = agilex.to_layout(native)
    assert layout[0, 0].item() == pytest.approx(3.5 - 2 * math.pi)
    assert layout[0, 18].item() == 0.0 and layout[0, 19].item() == 1.0
    so100 = get_embodiment(SO100)
    layout = so100.to_layout(torch.tensor([[90.0, 0, 0, 0, 190.0, 100.0]]))
    assert layout[0, 0].item() == pytest.approx(math.pi / 2) and layout[0, 4].item() == pytest.approx(math.radians(-170))
    assert layout[0, 18].item() == 0.0  # 100 = open


def test_builtin_slots_follow_the_paper():
    franka = get_embodiment("FRANKA")  # names and aliases are case-insensitive
    assert list(franka.slots) == list(range(12, 19)) and franka.periodic_mask.sum() == 0
    agilex = get_embodiment("aloha_agilex")
    assert list(agilex.slots) == [0, 1, 2, 3, 4, 5, 18, 6, 7, 8, 9, 10, 11, 19]
    assert agilex.periodic_mask.nonzero().flatten().tolist() == list(range(12))


def test_embodiment_errors(tmp_path):
    with pytest.raises(ValueError, match=r"--policy.embodiment: unknown embodiment 'ur5'; expected one of \['franka', 'franka_libero', 'agilex', 'aloha'\]"):
        get_embodiment("ur5")
    with pytest.raises(ValueError, match=r"slots overlap, \[18\] used more than once"):
        Embodiment("x", slots=(12, 18, 18), kinds=("eef", "gripper", "gripper"))
    with pytest.raises(ValueError, match=r"slots must be integers in \[0, 20\), found \[20\]"):
        Embodiment("x", slots=(19, 20), kinds=("gripper", "gripper"))
    with pytest.raises(ValueError, match=r"slot 3 is a joint slot, found kind 'eef'"):
        Embodiment("x", slots=(3,), kinds=("eef",))
    with pytest.raises(ValueError, match=r"gripper_range: expected \(open, closed\), found \[1.0\]"):
        Embodiment("x", slots=(18,), kinds=("gripper",), gripper_range=(1.0,))
    with pytest.raises(ValueError, match=r"expected 7-dim actions, found 6"):
        get_embodiment("franka").to_layout(torch.zeros(2, 6), fps=10)
    with pytest.raises(FileNotFoundError, match=r"--policy.embodiment: embodiment file .*nope.yaml does not exist"):
        get_embodiment(str(tmp_path / "nope.yaml"))
    broken = tmp_path / "broken.yaml"
    broken.write_text("name: arm\nslots: [0, 1\nkinds: [joint]\n")
    with pytest.raises(ValueError, match=r"embodiment file .*broken.yaml: not valid YAML"):
        get_embodiment(str(broken))
    partial = tmp_path / "partial.yaml"
    partial.write_text("name: arm\nslots: [0]\nkind: [joint]\n")
    with pytest.raises(ValueError, match=r"embodiment file .*partial.yaml: expected fields .* missing \['kinds'\], unknown \['kind'\]"):
        get_embodiment(str(partial))


def layout_policy(tiny_vlm, heads=("oft",), **overrides):
    torch.manual_seed(0)
    config = make_config(tiny_vlm, heads=list(heads), action_layout=True, embodiment="franka_libero", dataset_fps=20.0,
                         **{**TINY_HEADS, **overrides})
    policy = VLActPolicy(config)
    pre, post = make_vlact_pre_post_processors(config, make_stats())
    return policy, pre, post


def test_policy_maps_native_actions_into_the_layout_and_back(tiny_vlm):
    policy, pre, post = layout_policy(tiny_vlm)
    raw = make_batch()
    targets = policy.layout.targets(pre(raw), 4)
    libero = get_embodiment("franka_libero")
    assert targets.actions.shape == (2, 4, 20)
    torch.testing.assert_close(targets.actions, libero.to_layout(raw["action"], fps=20.0))
    assert torch.equal(targets.valid[0, 0].bool(), libero.dim_mask)
    assert policy.heads["oft"].mlp[-1].out_features == 20
    policy.eval()
    obs = pre(make_batch(with_action=False))
    chunk = policy.predict_action_chunk(obs)
    assert chunk.shape == (2, 4, 7)
    layout_chunk = policy.heads["oft"].sample(*policy._encode(obs), {})
    torch.testing.assert_close(chunk, libero.from_layout(layout_chunk, fps=20.0))
    native = post(policy.select_action(obs))
    assert native.shape == (2, 7) and torch.equal(native, post(chunk[:, 0]))


def test_fine_tune_embodiment_must_match_the_dataset(tiny_vlm):
    config = make_config(tiny_vlm, action_layout=True, embodiment="agilex")
    with pytest.raises(ValueError, match=r"--policy.embodiment=agilex: expected 14-dim actions, the dataset's 'action' has 7"):
        VLActPolicy(config)


def test_unknown_embodiment_loss_weight_names_the_known_ones(tiny_vlm):
    config = make_config(tiny_vlm, action_layout=True, embodiment="franka_libero", embodiment_loss_weights={"frankaa": 8.0})
    with pytest.raises(ValueError, match=r"--policy.embodiment_loss_weights: unknown embodiment 'frankaa'; expected names among \['franka_libero'\]"):
        VLActPolicy(config)
