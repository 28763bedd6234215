"""bench/episode_start_probe.py's spread across episodes: the most varying token's standard deviation
over episodes against the stage's mean token size, written out by hand."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
from episode_start_probe import token_spread  # noqa: E402


def test_the_spread_is_the_most_varying_token_against_the_typical_token_size():
    # 3 episodes, 2 positions, 2 dims: position 0 is the same in every episode, position 1 moves along x.
    tokens = torch.tensor([[[3.0, 4.0], [1.0, 0.0]],
                           [[3.0, 4.0], [3.0, 0.0]],
                           [[3.0, 4.0], [5.0, 0.0]]])
    std_of_position_1 = 2.0  # sample std of 1, 3, 5
    mean_size = (5 + 5 + 5 + 1 + 3 + 5) / 6
    assert token_spread(tokens) == pytest.approx(std_of_position_1 / mean_size)
    assert token_spread(tokens[:, :1]) == 0.0  # nothing differs between episodes
