"""The 20-dim action layout: embodiments, their transforms (the paper's equations), masks, errors."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch
from factories import TINY_HEADS, make_batch, make_config, make_stats

from lerobot_vlact import VLActPolicy, make_vlact_pre_post_processors
from lerobot_vlact.embodiments import Embodiment, LayoutTransform, get_embodiment, list_embodiments
from lerobot_vlact.policies.vlact.action_layout import ActionLayout
from lerobot_vlact.policies.vlact.heads import HeadInputs

REPO = Path(__file__).resolve().parents[1]
SO100 = str(REPO / "configs/embodiments/so100_joints.yaml")


def transform(name, fps=None):
    return LayoutTransform(get_embodiment(name), fps, torch.float64)


def layout_of(values: dict[int, float]) -> torch.Tensor:
    """A (1, 20) layout vector from {slot: value}; every other slot 0."""
    row = torch.zeros(1, 20, dtype=torch.float64)
    for slot, value in values.items():
        row[0, slot] = value
    return row


TWO_PI = 2 * math.pi
DEGREE = math.pi / 180
# Each built-in embodiment (and the shipped file): a native action, its layout written out by hand
# (which slots, which scale and offset), the way back without a reference (joints on [-pi, pi)) and
# with one (each joint the equivalent nearest it).
ROUND_TRIPS = {
    # DROID deltas in metres / radians per step at 15 Hz: x 15 / 0.5 (translation), x 15 / 1.0
    # (rotation); gripper 0 open .. 1 closed stays as it is.
    "franka": dict(
        fps=15.0,
        native=[0.01, -0.02, 0.005, 0.05, -0.1, 0.02, 0.25],
        layout={12: 0.3, 13: -0.6, 14: 0.15, 15: 0.75, 16: -1.5, 17: 0.3, 18: 0.25},
    ),
    # LIBERO's OSC command at 20 Hz: a unit moves 0.0125 m (x 20 / 0.5 = 0.5) or 0.12 rad (x 20 = 2.4)
    # per step; gripper -1 open .. +1 closed -> (g + 1) / 2.
    "franka_libero": dict(
        fps=20.0,
        native=[0.4, -0.8, 1.0, 0.5, -0.25, 1.0, 0.5],
        layout={12: 0.2, 13: -0.4, 14: 0.5, 15: 1.2, 16: -0.6, 17: 2.4, 18: 0.75},
    ),
    # AgileX: left joints 0-5, left gripper 18, right joints 6-11, right gripper 19; radians wrapped;
    # grippers 1 open .. 0 closed -> 1 - g.
    "agilex": dict(
        fps=None,
        native=[0.5, -1.0, 3.5, -3.5, 0.0, 1.25, 0.2, -0.5, 2.0, 3.0, -2.0, 0.1, 0.0, 0.9],
        layout={0: 0.5, 1: -1.0, 2: 3.5 - TWO_PI, 3: TWO_PI - 3.5, 4: 0.0, 5: 1.25, 18: 0.8,
                6: -0.5, 7: 2.0, 8: 3.0, 9: -2.0, 10: 0.1, 11: 0.0, 19: 0.1},
        on_the_circle=[0.5, -1.0, 3.5 - TWO_PI, TWO_PI - 3.5, 0.0, 1.25, 0.2, -0.5, 2.0, 3.0, -2.0, 0.1, 0.0, 0.9],
        reference=[0.0, 0.0, 3.0, -3.0, 0.0, 0.0, 0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.5],
    ),
    # gym-aloha (ALOHA sim, docs/layout.md): AgileX's order and slots, radians wrapped; its
    # normalised grippers 1 open .. 0 closed -> 1 - g.
    "aloha": dict(
        fps=None,
        native=[0.1, -0.96, 1.16, 0.0, -0.3, 3.3, 0.25, -0.2, -0.5, 0.9, 0.05, 0.4, -1.0, 1.0],
        layout={0: 0.1, 1: -0.96, 2: 1.16, 3: 0.0, 4: -0.3, 5: 3.3 - TWO_PI, 18: 0.75,
                6: -0.2, 7: -0.5, 8: 0.9, 9: 0.05, 10: 0.4, 11: -1.0, 19: 0.0},
        on_the_circle=[0.1, -0.96, 1.16, 0.0, -0.3, 3.3 - TWO_PI, 0.25, -0.2, -0.5, 0.9, 0.05, 0.4, -1.0, 1.0],
        reference=[0.0, 0.0, 0.0, 0.0, 0.0, 3.0, 0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.5],
    ),
    # SO-100 (configs/embodiments/so100_joints.yaml): degrees x pi / 180 into slots 0-4, wrapped;
    # gripper 100 open .. 0 closed -> 1 - g / 100.
    SO100: dict(
        fps=None,
        native=[90.0, -45.0, 190.0, -200.0, 0.0, 25.0],
        layout={0: 90 * DEGREE, 1: -45 * DEGREE, 2: -170 * DEGREE, 3: 160 * DEGREE, 4: 0.0, 18: 0.75},
        on_the_circle=[90.0, -45.0, -170.0, 160.0, 0.0, 25.0],
        reference=[0.0, 0.0, 180.0, -180.0, 0.0, 50.0],
    ),
}


@pytest.mark.parametrize("name", list(ROUND_TRIPS), ids=["franka", "franka_libero", "agilex", "aloha", "so100_joints"])
def test_layout_round_trip_matches_hand_written_values(name):
    case = ROUND_TRIPS[name]
    native = torch.tensor([case["native"]], dtype=torch.float64)
    layout = transform(name, case["fps"]).to_layout(native)
    torch.testing.assert_close(layout, layout_of(case["layout"]), atol=1e-12, rtol=0)
    back = transform(name, case["fps"]).to_native(layout)
    torch.testing.assert_close(back, torch.tensor([case.get("on_the_circle", case["native"])], dtype=torch.float64),
                               atol=1e-9, rtol=0)
    if "reference" in case:  # joints: the turn comes back from the reference
        reference = torch.tensor(case["reference"], dtype=torch.float64)
        torch.testing.assert_close(transform(name, case["fps"]).to_native(layout, reference), native, atol=1e-9, rtol=0)


def test_builtin_embodiments_and_files_all_have_a_hand_written_round_trip():
    assert sorted(list_embodiments()) == sorted(n for n in ROUND_TRIPS if n != SO100)
    assert sorted(p.name for p in (REPO / "configs/embodiments").iterdir()) == ["so100_joints.yaml"]


def test_transforms_follow_the_paper():
    """Delta EEF: x unit x fps (per second), then / 0.5 (translation) and / 1.0 (rotation); joints
    wrapped to [-pi, pi); grippers min-max to [0, 1] with 0 open and 1 closed, whatever the robot."""
    libero = get_embodiment("panda")  # LIBERO datasets' robot_type
    assert libero.name == "franka_libero"
    command = torch.tensor([[0.2, -0.4, 0.0, 0.02, 0.0, -0.05, -1.0], [0.0, 0.0, 0.1, 0.0, 0.0, 0.0, 1.0]])
    layout = LayoutTransform(libero, fps=20.0).to_layout(command)
    # a command of 0.2 moves 0.2 x 0.0125 m per step (measured), at 20 Hz 0.05 m/s -> / 0.5
    torch.testing.assert_close(layout[0, 12:15], torch.tensor([0.1, -0.2, 0.0]))
    torch.testing.assert_close(layout[0, 15:18], torch.tensor([0.048, 0.0, -0.12]))
    assert layout[:, 18].tolist() == [0.0, 1.0]  # -1 open -> 0, +1 closed -> 1
    droid = LayoutTransform(get_embodiment("franka"), fps=15.0)  # metres and radians per step already
    torch.testing.assert_close(droid.to_layout(torch.tensor([[0.01, 0, 0, 0.05, 0, 0, 1.0]]))[0, [12, 15, 18]],
                               torch.tensor([0.3, 0.75, 1.0]))
    native = torch.zeros(1, 14)
    native[0, 0], native[0, 6], native[0, 13] = 3.5, 1.0, 0.0  # joint past pi; left open, right closed
    layout = LayoutTransform(get_embodiment("agilex")).to_layout(native)
    assert layout[0, 0].item() == pytest.approx(3.5 - 2 * math.pi)
    assert layout[0, 18].item() == 0.0 and layout[0, 19].item() == 1.0
    layout = LayoutTransform(get_embodiment(SO100)).to_layout(torch.tensor([[90.0, 0, 0, 0, 190.0, 100.0]]))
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
    with pytest.raises(ValueError, match=r"embodiment 'franka': expected 7-dim actions, found 6"):
        LayoutTransform(get_embodiment("franka"), fps=10).to_layout(torch.zeros(2, 6))
    with pytest.raises(ValueError, match=r"delta end-effector slot 12: the dataset's fps is needed .* found None"):
        LayoutTransform(get_embodiment("franka"))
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
    """LIBERO at 20 Hz, by hand: translation x 0.0125 x 20 / 0.5 = x 0.5, rotation x 0.12 x 20 = x 2.4,
    gripper (g + 1) / 2; the way back divides by the same numbers."""
    policy, pre, post = layout_policy(tiny_vlm)
    raw = make_batch()
    raw["action"] = torch.tensor([0.4, -0.8, 1.0, 0.5, -0.25, 1.0, 0.5]).expand(2, 4, 7).clone()
    targets = policy.layout.targets(pre(raw), 4)
    assert targets.actions.shape == (2, 4, 20)
    expected = torch.zeros(20)
    expected[12:19] = torch.tensor([0.2, -0.4, 0.5, 1.2, -0.6, 2.4, 0.75])
    torch.testing.assert_close(targets.actions, expected.expand(2, 4, 20))
    assert targets.valid[0, 0].nonzero().flatten().tolist() == [12, 13, 14, 15, 16, 17, 18]
    assert policy.heads["oft"].mlp[-1].out_features == 20
    policy.eval()
    obs = pre(make_batch(with_action=False))
    chunk = policy.predict_action_chunk(obs)
    assert chunk.shape == (2, 4, 7)
    layout_chunk = policy.heads["oft"].sample(*policy._encode(obs), HeadInputs())
    by_hand = torch.cat([layout_chunk[..., 12:15] / 0.5, layout_chunk[..., 15:18] / 2.4,
                         layout_chunk[..., 18:19] * 2 - 1], dim=-1)
    torch.testing.assert_close(chunk, by_hand)
    native = post(policy.select_action(obs))
    assert native.shape == (2, 7) and torch.equal(native, post(chunk[:, 0]))


def test_layout_or_native_is_decided_once_by_the_config():
    native = make_config("unused")
    robot = make_config("unused", action_layout=True, embodiment="franka_libero", dataset_fps=20.0)
    assert (native.action_mode, native.uses_layout, native.action_dim) == ("native", False, 7)
    assert (robot.action_mode, robot.uses_layout, robot.action_dim) == ("robot", True, 20)
    for config in (native, robot):  # the policy's layout reads the decision, it does not make its own
        layout = ActionLayout(config)
        assert (layout.mode, layout.dim) == (config.action_mode, config.action_dim)


def test_fine_tune_embodiment_must_match_the_dataset(tiny_vlm):
    config = make_config(tiny_vlm, action_layout=True, embodiment="agilex")
    with pytest.raises(ValueError, match=r"--policy.embodiment=agilex: expected 14-dim actions, the dataset's 'action' has 7"):
        VLActPolicy(config)


def test_unknown_embodiment_loss_weight_names_the_known_ones(tiny_vlm):
    config = make_config(tiny_vlm, action_layout=True, embodiment="franka_libero", embodiment_loss_weights={"frankaa": 8.0})
    with pytest.raises(ValueError, match=r"--policy.embodiment_loss_weights: unknown embodiment 'frankaa'; expected names among \['franka_libero'\]"):
        VLActPolicy(config)
