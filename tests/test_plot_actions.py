"""vlact-plot-actions labels each panel with the dataset's action names (`dim i` only without any)."""

from __future__ import annotations

import numpy as np
import pytest
from lerobot_vlact.testing.datasets_like import libero_like

from lerobot_vlact.tools.plot_actions import dimension_labels, plot

LIBERO_NAMES = ["dx", "dy", "dz", "droll", "dpitch", "dyaw", "gripper"]


def test_labels_are_the_datasets_action_names(tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    unnamed = LeRobotDatasetMetadata("local/libero", root=libero_like(tmp_path / "libero", steps=4))
    assert unnamed.features["action"]["names"] is None
    assert dimension_labels(unnamed.features, 7) == ["dim 0", "dim 1", "dim 2", "dim 3", "dim 4", "dim 5", "dim 6"]
    named = {"action": {"dtype": "float32", "shape": [7], "names": LIBERO_NAMES}}
    assert dimension_labels(named, 7) == ["dx", "dy", "dz", "droll", "dpitch", "dyaw", "gripper"]
    older = {"action": {"dtype": "float32", "shape": [2], "names": {"motors": ["shoulder_pan", "gripper"]}}}
    assert dimension_labels(older, 2) == ["shoulder_pan", "gripper"]
    with pytest.raises(ValueError, match=r"features\['action'\]\['names'\]: expected 7 names .*found 2"):
        dimension_labels({"action": {"names": ["a", "b"]}}, 7)


def test_each_panel_carries_its_label(tmp_path, monkeypatch):
    import matplotlib.pyplot as plt

    figures = []
    monkeypatch.setattr(plt, "close", figures.append)
    truth = np.zeros((5, 7))
    plot(truth + 1, truth, "episode 0", tmp_path / "plot.png", dimension_labels(
        {"action": {"names": LIBERO_NAMES}}, 7))
    assert [ax.get_ylabel() for ax in figures[0].axes] == LIBERO_NAMES
    assert (tmp_path / "plot.png").is_file()
    plot(truth + 1, truth, "episode 0", tmp_path / "plot2.png")
    assert [ax.get_ylabel() for ax in figures[1].axes][-1] == "dim 6"
