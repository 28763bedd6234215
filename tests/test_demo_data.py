"""The demo's two data sources: the LIBERO scripted expert (real simulator) and the synthetic bimanual set."""

from __future__ import annotations

import importlib.util
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from factories import BIN, ENV, run
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from lerobot_vlact.demo.bimanual_demo import CAMERAS, GRIPPERS, MOTORS, WRIST_ROTATE, make_bimanual_demo
from lerobot_vlact.demo.pick_place_expert import PickPlaceExpert

LIBERO_FPS = 20


def osc_output_max() -> np.ndarray:
    """Metres / radians per control step for a unit command, from the installed robosuite's OSC_POSE config."""
    config = Path(importlib.util.find_spec("robosuite").submodule_search_locations[0]) / "controllers/config/osc_pose.json"
    return np.array(json.loads(config.read_text())["output_max"], dtype=np.float64)


def load(root: Path, repo_id: str) -> LeRobotDataset:
    return LeRobotDataset(repo_id, root=root, video_backend="pyav")


def columns(dataset: LeRobotDataset, *keys: str) -> list[np.ndarray]:
    table = dataset.hf_dataset.with_format("numpy")
    return [np.stack(table[k]) for k in keys]


# ---- LIBERO expert ----------------------------------------------------------------------------
@pytest.mark.subprocess
@pytest.mark.libero
def test_libero_expert_puts_the_soup_in_the_basket_within_the_speed_bounds(tmp_path):
    root = tmp_path / "libero"
    log = run([str(BIN / "vlact-record-libero-demo"), str(root), "--episodes", "1", "--max-steps", "260",
               "--height", "32", "--width", "32"])
    assert "1/1 episodes succeeded" in log, log[-3000:]
    dataset = load(root, "local/libero_demo")
    action, success = columns(dataset, "action", "next.success")
    assert dataset.meta.tasks.index[0] == "pick up the alphabet soup and place it in the basket"
    assert success[-1].item() and not success[:-1].any()  # LIBERO's own flag ends the episode
    assert 150 < len(action) < 260
    # Physical speed with the cleaning rule's conversion (output_max per step at 20 Hz).
    velocity = np.abs(action[:, :6].astype(np.float64)) * osc_output_max() * LIBERO_FPS
    assert (velocity[:, :3] <= 0.5).all(1).mean() >= 0.9 and velocity[:, :3].max() <= 0.4 + 1e-6
    assert (velocity[:, 3:] <= 1.0).all() and np.abs(action[:, 3:6]).max() < 0.1
    assert np.abs(np.diff(action[:, :3], axis=0)).max() <= 0.05  # smooth: bounded change per step
    # LIBERO's gripper convention: -1 open, +1 closed; open until the grasp, one grasp, released.
    gripper = action[:, 6]
    assert set(np.unique(gripper)) == {-1.0, 1.0}
    closed = np.flatnonzero(gripper == 1.0)
    assert closed[0] > 40 and (gripper[: closed[0]] == -1.0).all()
    assert np.array_equal(closed, np.arange(closed[0], closed[-1] + 1)) and gripper[-1] == -1.0


def test_expert_commands_stay_capped_and_smooth_on_a_point_mass():
    """Against a plant that moves as measured in LIBERO (0.0128 m per step per unit), from far away."""
    expert, eef = PickPlaceExpert(), np.array([0.5, -0.5, 0.5])
    obj, place, commands = np.array([-0.1, -0.2, 0.04]), np.array([0.0, 0.25, 0.0]), []
    for _ in range(600):
        action = expert.act(eef, obj if expert.phase in ("approach", "descend", "close") else eef, place)
        commands.append(action)
        eef = eef + 0.0128 * action[:3]
        if expert.phase == "retreat":
            break
    commands = np.array(commands)
    assert expert.phase == "retreat"
    assert np.linalg.norm(commands[:, :3], axis=1).max() <= 0.4 + 1e-6
    assert np.linalg.norm(np.diff(commands[:, :3], axis=0), axis=1).max() <= 0.04 + 1e-6
    assert (commands[:, 3:6] == 0).all()
    with pytest.raises(ValueError, match="max_speed"):
        PickPlaceExpert(max_speed=1.5)


# ---- bimanual synthetic source ----------------------------------------------------------------
@pytest.fixture(scope="module")
def bimanual(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("bimanual") / "agilex"
    run([sys.executable, "-m", "lerobot_vlact.demo.bimanual_demo", str(root), "--episodes", "2", "--frames", "40"])
    return root


@pytest.mark.subprocess
def test_bimanual_dataset_follows_the_agilex_conventions(bimanual):
    dataset = load(bimanual, "local/bimanual_demo")
    assert dataset.meta.robot_type == "agilex" and dataset.fps == 50 and dataset.num_episodes == 2
    assert dataset.meta.video_keys == list(CAMERAS) and dataset.meta.info.codebase_version == "v3.0"
    assert dataset.meta.features["action"]["names"] == MOTORS and MOTORS[6] == "left_gripper"
    action, state, episode = columns(dataset, "action", "observation.state", "episode_index")
    assert action.shape == (80, 14) and state.shape == (80, 14)
    joints = [i for i in range(14) if i not in GRIPPERS]
    assert (action[:, joints] >= -math.pi).all() and (action[:, joints] < math.pi).all()
    grippers = action[:, list(GRIPPERS)]
    assert grippers.min() == 0.0 and grippers.max() == 1.0  # RoboTwin: 1 open, 0 closed
    assert 0.75 <= (grippers > 0.5).mean() <= 0.85
    for ep in (0, 1):
        a, s = action[episode == ep], state[episode == ep]
        jumps = np.abs(np.diff(a, axis=0))
        assert all((jumps[:, d] > math.pi).sum() >= 1 for d in WRIST_ROTATE)  # crosses the wrap boundary
        smooth = [d for d in joints if d not in WRIST_ROTATE]
        assert jumps[:, smooth].max() < 0.2 and jumps[:, smooth].max() > 0.0
        np.testing.assert_array_equal(s[1:], a[:-1])  # the follower is one step behind the command
        np.testing.assert_array_equal(s[0], a[0])
    tasks = [dataset[i]["task"] for i in (0, 40)]
    assert tasks[0] != tasks[1] and all(t.strip() for t in tasks)


@pytest.mark.subprocess
def test_bimanual_video_frames_decode_and_move_with_the_arms(bimanual):
    dataset = load(bimanual, "local/bimanual_demo")
    first, later = dataset[0], dataset[25]
    for cam in CAMERAS:
        assert tuple(first[cam].shape) == (3, 96, 128)
        assert 0.0 <= first[cam].min() and first[cam].max() <= 1.0 and first[cam].std() > 0.05
        assert (first[cam] - later[cam]).abs().mean() > 0.01


@pytest.mark.subprocess
def test_bimanual_generator_is_deterministic_and_refuses_to_overwrite(bimanual, tmp_path):
    again = make_bimanual_demo(tmp_path / "again", episodes=2, frames=40)
    other = make_bimanual_demo(tmp_path / "other", episodes=2, frames=40, seed=1)
    reference = load(bimanual, "local/bimanual_demo")
    same, different = load(again, "local/bimanual_demo"), load(other, "local/bimanual_demo")
    for key in ("action", "observation.state"):
        np.testing.assert_array_equal(columns(same, key)[0], columns(reference, key)[0])
        assert not np.array_equal(columns(different, key)[0], columns(reference, key)[0])
    for cam in CAMERAS:
        assert (same[33][cam] == reference[33][cam]).all()

    kept = tmp_path / "again" / "notes.txt"
    kept.write_text("mine")
    result = subprocess.run([sys.executable, "-m", "lerobot_vlact.demo.bimanual_demo", str(tmp_path / "again")],
                            env=ENV, capture_output=True, text=True)
    assert result.returncode != 0 and "already exists; pass --overwrite" in result.stderr
    assert kept.read_text() == "mine"
    with pytest.raises(ValueError, match="even and >= 16"):
        make_bimanual_demo(tmp_path / "odd", height=95)
