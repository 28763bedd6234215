"""ALOHA (gym-aloha): the scripted recorder, its dataset, vlact training on it, stock lerobot-eval,
and the `aloha` embodiment's layout mapping.

One transfer-cube episode is recorded (about 1-2 minutes on 2 cores: gym-aloha renders 480 x 640
every step); the tiny policy trains 2 steps on it and is evaluated for 10 env steps.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from factories import BIN, run

RECORD = [str(BIN / "vlact-record-aloha-demo")]  # the console script, as a user runs it


@pytest.fixture(scope="module")
def aloha_demo(tmp_path_factory) -> tuple[Path, str]:
    root = tmp_path_factory.mktemp("aloha") / "transfer_cube"
    log = run([*RECORD, str(root), "--task", "transfer_cube", "--episodes", "1", "--seed", "0"], timeout=1500)
    return root, log


def load(root: Path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset("local/aloha_demo", root=root)


@pytest.mark.subprocess
@pytest.mark.aloha
@pytest.mark.timeout(1800)  # recording renders 480 x 640 frames; a loaded 2-core machine is slow
def test_the_expert_completes_the_transfer_and_only_its_success_is_kept(aloha_demo):
    root, log = aloha_demo
    assert "seed 0: max reward 4 of 4 -> kept" in log
    ds = load(root)
    assert ds.meta.total_episodes == 1
    rewards = np.array([float(torch.as_tensor(r).reshape(-1)[0]) for r in ds.hf_dataset["next.reward"]])
    assert rewards.max() == 4.0  # the task's max reward: cube held by the left gripper, off the table
    assert rewards[-1] == 4.0  # the env terminates at success, so the episode ends there
    assert 150 < len(ds) < 400  # the handover happens around step 300 of the 400-step plan


@pytest.mark.subprocess
@pytest.mark.aloha
@pytest.mark.timeout(1800)  # recording renders 480 x 640 frames; a loaded 2-core machine is slow
def test_the_dataset_holds_what_lerobot_eval_feeds_an_aloha_policy(aloha_demo):
    root, _ = aloha_demo
    ds = load(root)
    assert ds.meta.fps == 50 and ds.meta.robot_type == "aloha"
    assert ds.meta.video_keys == ["observation.images.top"]
    assert tuple(ds.meta.features["observation.images.top"]["shape"]) == (480, 640, 3)
    assert ds.meta.features["observation.state"]["names"][6] == "left_gripper"
    frame = ds[0]
    assert frame["observation.images.top"].shape == (3, 480, 640)
    assert frame["observation.state"].shape == (14,) and frame["action"].shape == (14,)
    assert frame["task"] == "transfer_cube"  # what lerobot-eval's rollout reads from gym-aloha (env.task)
    # the first state is gym-aloha's START_ARM_POSE: waist 0, shoulder -0.96, elbow 1.16, ...
    assert torch.allclose(frame["observation.state"][:6], torch.tensor([0.0, -0.96, 1.16, 0.0, -0.3, 0.0]), atol=2e-3)
    # ... with the fingers at 0.02239 m, normalised (0.02239 - 0.01844) / (0.058 - 0.01844) = 0.0998
    assert frame["observation.state"][6].item() == pytest.approx(0.0998, abs=1e-3)
    actions = torch.stack([ds.hf_dataset[i]["action"] for i in range(len(ds))])
    assert actions[:, [6, 13]].min() >= 0.0 and actions[:, [6, 13]].max() <= 1.0
    assert actions[:, 13].max() == pytest.approx(1.0, abs=1e-3)  # the right gripper opens fully to grasp


@pytest.fixture(scope="module")
def trained_on_aloha(tiny_vlm, aloha_demo, tmp_path_factory) -> Path:
    root, _ = aloha_demo
    out = tmp_path_factory.mktemp("aloha_runs") / "run"
    log = run([
        str(BIN / "lerobot-train"),
        "--policy.type=vlact", f"--policy.vlm_name_or_path={tiny_vlm}", "--policy.dtype=float32",
        "--policy.device=cpu", "--policy.push_to_hub=false", "--policy.chunk_size=4",
        "--policy.n_action_steps=4", "--policy.oft_hidden_dim=64", "--policy.image_size=[64,64]",
        "--policy.action_layout=true", "--policy.scheduler_warmup_steps=1", "--policy.scheduler_decay_steps=10",
        "--dataset.repo_id=local/aloha_demo", f"--dataset.root={root}",
        f"--output_dir={out}", "--steps=2", "--batch_size=2", "--num_workers=0",
        "--save_freq=2", "--log_freq=1", "--wandb.enable=false",
    ])
    assert "loss_oft:" in log
    return out / "checkpoints" / "last" / "pretrained_model"


@pytest.mark.subprocess
@pytest.mark.aloha
@pytest.mark.timeout(1800)  # recording renders 480 x 640 frames; a loaded 2-core machine is slow
def test_vlact_trains_on_the_recording_with_the_aloha_embodiment(trained_on_aloha):
    config = json.loads((trained_on_aloha / "config.json").read_text())
    assert config["action_layout"] is True
    assert config["embodiment_spec"]["name"] == "aloha"  # resolved from the dataset's robot_type
    assert config["output_features"]["action"]["shape"] == [14]


@pytest.mark.subprocess
@pytest.mark.aloha
@pytest.mark.timeout(1800)  # recording renders 480 x 640 frames; a loaded 2-core machine is slow
def test_stock_lerobot_eval_runs_the_restored_policy_in_aloha(trained_on_aloha, tmp_path):
    out = tmp_path / "eval"
    run([str(BIN / "lerobot-eval"), f"--policy.path={trained_on_aloha}", "--policy.device=cpu",
         "--env.type=aloha", "--env.task=AlohaTransferCube-v0", "--env.episode_length=10",
         "--eval.n_episodes=1", "--eval.batch_size=1", f"--output_dir={out}"])
    info = json.loads((out / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 1


@pytest.mark.aloha
@pytest.mark.timeout(600)
def test_the_insertion_expert_puts_the_peg_on_the_pin_in_the_joint_replay():
    """Seeds 0 and 4 stopped at reward 2 before the peg was aimed closed-loop (2026-12-17)."""
    from lerobot_vlact.demo.aloha_expert import get_task, joint_trajectory, replay_max_reward

    task = get_task("insertion")
    for seed in (0, 4):
        actions, _ = joint_trajectory(task, seed)
        assert actions.shape == (400, 14)
        assert replay_max_reward(task, seed, actions) == 4.0  # gym-aloha's "pin touched"


def test_the_recorder_refuses_a_bad_task_and_a_folder_in_use(tmp_path, capsys):
    from lerobot_vlact.demo.record_aloha_demo import main

    with pytest.raises(SystemExit):
        main([str(tmp_path / "a"), "--task", "transfer", "--episodes", "1"])
    assert "--task: unknown ALOHA task 'transfer'; expected one of ['insertion', 'transfer_cube']" in capsys.readouterr().err
    held = tmp_path / "held"
    held.mkdir()
    (held / "notes.txt").write_text("mine")
    with pytest.raises(SystemExit):
        main([str(held), "--task", "insertion", "--episodes", "1"])
    assert "found one holding notes.txt; pass --overwrite to replace it" in capsys.readouterr().err
    assert (held / "notes.txt").read_text() == "mine" and not (tmp_path / "a").exists()
