"""bench/learning.py's reference for the episode-start error: a policy blind to the images predicts
the training episodes' mean first chunk, scored on each held-out episode's first chunk."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from lerobot_vlact.testing.datasets_like import aloha_actions, write_dataset

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
from learning_metrics import blind_start_l1  # noqa: E402

CHUNK, STEPS = 5, 9


def test_the_blind_episode_start_error_is_the_mean_first_chunk_against_the_held_out_ones(tmp_path):
    rng = np.random.default_rng(11)
    actions = [aloha_actions(STEPS, rng) for _ in range(5)]  # eval_split 0.4 holds out the last 2 of 5
    root = write_dataset(tmp_path / "aloha5", cameras=["observation.images.top"], size=(16, 16), fps=50,
                         robot_type="aloha", episodes=[(a, "transfer_cube") for a in actions], state_dim=14,
                         video=False)
    mean_first_chunk = sum(a[:CHUNK] for a in actions[:3]) / 3
    by_hand = np.mean([np.abs(a[:CHUNK] - mean_first_chunk).mean() for a in actions[3:]])
    assert blind_start_l1(root, 0.4, CHUNK) == pytest.approx(by_hand, rel=1e-5)
    assert blind_start_l1(root, 0.4, 1) != pytest.approx(by_hand, rel=1e-3)  # the chunk length counts
