"""Data cleaning rules and multi-dataset mixtures trained by stock lerobot-train."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from factories import BIN, run

from lerobot_vlact.data.cleaning import GripperBounds, clean_episode, is_valid_task
from lerobot_vlact.data.mixture import build_mixture
from lerobot_vlact.embodiments import get_embodiment

FRANKA, AGILEX = get_embodiment("franka"), get_embodiment("agilex")


def franka_actions(steps=10, fps=10.0):
    actions = np.zeros((steps, 7))
    actions[:, :3] = 0.02  # 0.2 m/s at 10 fps
    actions[:, 3:6] = 0.05  # 0.5 rad/s
    actions[:, 6] = np.where(np.arange(steps) % 2, 1.0, -1.0)
    return actions


def agilex_actions(steps=10):
    rng = np.random.default_rng(0)
    actions = rng.uniform(-3, 3, (steps, 14))
    actions[:, [6, 13]] = rng.uniform(0, 0.08, (steps, 2))
    return actions


# ---- cleaning rules ---------------------------------------------------------------------------
def test_invalid_task_names():
    assert [is_valid_task(t) for t in ("unknown_task", "N/A", " none ", "no action", "   ", "", "pick up the cup")] == [
        False, False, False, False, False, False, True]


def test_eef_velocity_rule_masks_rescales_and_reports():
    actions = franka_actions()
    actions[[2, 7], 0] = 0.06  # 0.6 m/s > 0.5
    actions[4, 5] = 0.11  # 1.1 rad/s > 1.0
    layout, valid, counts = clean_episode(actions, FRANKA, fps=10.0, chunk_size=4, gripper=None)
    assert counts["steps_masked_eef_velocity"] == 3
    assert np.isnan(layout[[2, 4, 7]]).all() and not np.isnan(layout[0, 12:19]).any()
    np.testing.assert_allclose(layout[0, 12:15], 0.2 / 0.5, rtol=1e-6)  # per second, then / 0.5
    np.testing.assert_allclose(layout[0, 15:18], 0.5 / 1.0, rtol=1e-6)
    assert np.isnan(layout[:, :12]).all() and np.isnan(layout[:, 19]).all()  # inactive slots
    assert counts["chunks_discarded"] == 0 and valid.all()


def test_joint_range_rule_and_wrapping():
    actions = agilex_actions()
    actions[1, 0], actions[5, 8], actions[6, 2] = 7.0, -6.5, 6.4  # outside [-2pi, 2pi]
    actions[3, 1] = 3.5  # inside: wrapped
    layout, _, counts = clean_episode(actions, AGILEX, fps=30.0, chunk_size=4, gripper=None)
    assert counts["steps_masked_joint_range"] == 3
    assert np.isnan(layout[[1, 5, 6]]).all()
    assert layout[3, 1] == pytest.approx(3.5 - 2 * math.pi, abs=1e-6)
    assert np.nanmax(np.abs(layout[:, :12])) < math.pi


def test_gripper_outlier_rule_and_min_max_scaling():
    actions = agilex_actions()
    actions[4, 6] = 1000.0
    bounds = GripperBounds.fit(actions[:, [6, 13]].reshape(-1))
    layout, _, counts = clean_episode(actions, AGILEX, fps=30.0, chunk_size=4, gripper=bounds)
    assert counts["steps_masked_gripper_outlier"] == 1 and np.isnan(layout[4]).all()
    grippers = layout[~np.isnan(layout[:, 0])][:, [18, 19]]
    assert grippers.min() == pytest.approx(0.0, abs=1e-6) and grippers.max() == pytest.approx(1.0, abs=1e-6)


def test_chunks_with_more_than_half_masked_steps_are_discarded():
    actions = franka_actions(steps=10)
    actions[[3, 4, 5], 0] = 0.2  # three masked steps in a row
    _, valid, counts = clean_episode(actions, FRANKA, fps=10.0, chunk_size=4, gripper=None)
    # chunks of 4 from t: t=2 -> {3,4,5} of {2..5} = 3/4, t=3 -> 3/4, t=4 -> 2/4 (kept), t=5 -> 1/4
    assert valid.tolist() == [True, True, False, False, True, True, True, True, True, True]
    assert counts["chunks_discarded"] == 2


# ---- mixtures -----------------------------------------------------------------------------------
def make_source(root, cameras, size, actions_per_episode, tasks, state_dim, robot):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    features = {cam: {"dtype": "image", "shape": (*size, 3), "names": ["height", "width", "channels"]} for cam in cameras}
    features["observation.state"] = {"dtype": "float32", "shape": (state_dim,), "names": None}
    features["action"] = {"dtype": "float32", "shape": (actions_per_episode[0].shape[1],), "names": None}
    dataset = LeRobotDataset.create(repo_id=f"local/{root.name}", fps=10, features=features, root=root,
                                    robot_type=robot, use_videos=False)
    rng = np.random.default_rng(len(cameras))
    for actions, task in zip(actions_per_episode, tasks):
        for action in actions:
            frame = {cam: rng.integers(0, 255, (*size, 3), dtype=np.uint8) for cam in cameras}
            frame.update(task=task, action=action.astype(np.float32),
                         **{"observation.state": rng.normal(size=state_dim).astype(np.float32)})
            dataset.add_frame(frame)
        dataset.save_episode()
    dataset.finalize()
    return root


@pytest.fixture(scope="module")
def sources(tmp_path_factory):
    base = tmp_path_factory.mktemp("sources")
    franka = make_source(base / "franka", ["observation.images.image", "observation.images.wrist"], (32, 32),
                         [franka_actions(12), franka_actions(12), franka_actions(8)],
                         ["pick up the bowl", "n/a", "open the drawer"], 8, "panda")
    agilex = make_source(base / "agilex", ["observation.images.cam_high", "observation.images.cam_left_wrist"], (40, 48),
                         [agilex_actions(10), agilex_actions(14)], ["fold the towel", "stack the cups"], 14, "agilex")
    return franka, agilex


def mixture_spec(sources, root, **overrides):
    franka, agilex = sources
    spec = {
        "repo_id": "local/mixture", "root": str(root), "image_size": [32, 32], "chunk_size": 4,
        "cameras": ["observation.images.cam0", "observation.images.cam1"],
        "sources": [
            {"root": str(franka), "repo_id": "local/franka", "embodiment": "franka", "weight": 2.0,
             "cameras": {"observation.images.image": "observation.images.cam0",
                         "observation.images.wrist": "observation.images.cam1"}},
            {"root": str(agilex), "repo_id": "local/agilex", "embodiment": "agilex", "weight": 1.0,
             "cameras": {"observation.images.cam_high": "observation.images.cam0",
                         "observation.images.cam_left_wrist": "observation.images.cam1"}},
        ],
    }
    spec.update(overrides)
    return spec


@pytest.fixture(scope="module")
def mixture(sources, tmp_path_factory):
    root = tmp_path_factory.mktemp("mix") / "mixture"
    info = build_mixture(mixture_spec(sources, root))
    return root, info


def test_mixture_merges_different_robots_and_reports_cleaning(mixture):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root, info = mixture
    dataset = LeRobotDataset("local/mixture", root=root)
    assert dataset.meta.features["action"]["shape"] == [20] or tuple(dataset.meta.features["action"]["shape"]) == (20,)
    assert set(dataset.meta.camera_keys) == {"observation.images.cam0", "observation.images.cam1"}
    assert dataset[0]["observation.images.cam0"].shape == (3, 32, 32)
    assert dataset.meta.total_episodes == 4  # the "n/a" episode is dropped
    assert info["report"]["local/franka"]["episodes_dropped_task"] == 1
    assert info["report"]["local/franka"]["samples_kept"] == 20 and info["report"]["local/agilex"]["samples_kept"] == 24
    assert [e["name"] for e in json.loads((root / "meta" / "vlact_mixture.json").read_text())["embodiments"]] == ["franka", "agilex"]


def test_mixture_weights_set_the_effective_proportions(mixture):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root, _ = mixture
    table = LeRobotDataset("local/mixture", root=root).hf_dataset.with_format("numpy")
    ids = np.asarray(table["observation.vlact_embodiment"]).reshape(-1)
    weights = np.asarray(table["observation.vlact_sample_weight"]).reshape(-1)
    draws = np.random.default_rng(0).integers(0, len(ids), 2000)  # LeRobot's uniform sampling
    share_franka = weights[draws][ids[draws] == 0].sum() / weights[draws].sum()
    assert share_franka == pytest.approx(2 / 3, abs=0.05)


def test_stock_lerobot_train_pretrains_on_the_mixture(mixture, tiny_vlm, tmp_path):
    root, _ = mixture
    out = tmp_path / "pretrain"
    log = run([str(BIN / "lerobot-train"), "--policy.type=vlact", f"--policy.vlm_name_or_path={tiny_vlm}",
               "--policy.dtype=float32", "--policy.device=cpu", "--policy.push_to_hub=false",
               "--policy.chunk_size=4", "--policy.n_action_steps=4", "--policy.oft_hidden_dim=64",
               "--policy.image_size=[32,32]", "--policy.heads=[oft,gr00t]", "--policy.gr00t_width=32",
               "--policy.gr00t_depth=2", "--policy.gr00t_heads=4", "--policy.gr00t_num_embodiments=2",
               "--policy.embodiment_loss_weights={franka: 8.0, agilex: 1.0}",
               "--dataset.repo_id=local/mixture", f"--dataset.root={root}", f"--output_dir={out}", "--steps=3",
               "--batch_size=4", "--num_workers=0", "--save_freq=3", "--log_freq=1", "--wandb.enable=false"])
    assert "loss_oft" in log and "loss_gr00t" in log and "nan" not in log.split("step:3")[-1].split("\n")[0]
    config = json.loads((out / "checkpoints" / "last" / "pretrained_model" / "config.json").read_text())
    assert [e["name"] for e in config["mixture_embodiments"]] == ["franka", "agilex"]


def test_bad_mixture_input_fails_before_writing(sources, tmp_path):
    root = tmp_path / "never"
    spec = mixture_spec(sources, root)
    spec["sources"][0]["embodiment"] = "ur5"
    with pytest.raises(ValueError, match=r"unknown embodiment 'ur5'"):
        build_mixture(spec)
    spec = mixture_spec(sources, root)
    spec["sources"][1]["embodiment"] = "franka"
    with pytest.raises(ValueError, match=r"sources\[1\] \(local/agilex\): embodiment 'franka' expects 7-dim actions, the dataset has 14"):
        build_mixture(spec)
    spec = mixture_spec(sources, root)
    spec["sources"][0]["cameras"] = {"observation.images.top": "observation.images.cam0",
                                     "observation.images.wrist": "observation.images.cam1"}
    with pytest.raises(KeyError, match=r"camera 'observation.images.top' not in the dataset"):
        build_mixture(spec)
    assert not root.exists()
