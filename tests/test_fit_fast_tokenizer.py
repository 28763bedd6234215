"""`vlact-fit-fast-tokenizer` on a LIBERO-like dataset: every in-episode window is a chunk, the
actions are normalised with the dataset's mean and std first, and the folder it writes loads."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from test_fast_tokenizer import dct_matrix

from lerobot_vlact.policies.vlact.heads.fast_tokenizer import FastTokenizer
from lerobot_vlact.testing.datasets_like import libero_like
from lerobot_vlact.tools.fit_fast_tokenizer import episode_windows, main

CHUNK = 8


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("fast") / "libero"
    return libero_like(root, tasks=("pick up the ketchup", "pick up the milk", "pick up the soup"), steps=30,
                       size=(32, 32))


def test_windows_stay_inside_their_episode():
    actions = np.arange(10.0)[:, None]
    episodes = np.array([0] * 4 + [1] * 6)
    windows = episode_windows(actions, episodes, 3, 2)
    assert windows[..., 0].tolist() == [[0, 1, 2], [4, 5, 6], [6, 7, 8]]
    with pytest.raises(ValueError, match="expected episodes of at least 7 frames"):
        episode_windows(actions, episodes, 7, 1)


def test_the_fitted_tokenizer_encodes_the_mean_std_normalised_chunks(dataset, tmp_path, capsys):
    out = tmp_path / "tokenizer"
    main([str(out), "--dataset.repo_id=local/libero", f"--dataset.root={dataset}", f"--chunk-size={CHUNK}",
          "--vocab-size=256"])
    assert f"wrote {out}: FAST tokenizer of 256 tokens fitted on {3 * (30 - CHUNK + 1)} chunks of {CHUNK} x 7" \
        in capsys.readouterr().out
    tokenizer = FastTokenizer.load(out)
    assert (tokenizer.time_horizon, tokenizer.action_dim) == (CHUNK, 7)

    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    data = LeRobotDataset("local/libero", root=dataset)
    actions = np.asarray(data.hf_dataset.with_format("numpy")["action"], dtype=np.float64)
    stats = data.meta.stats["action"]
    normalised = (actions - np.asarray(stats["mean"])) / (np.asarray(stats["std"]) + 1e-8)  # LeRobot's MEAN_STD
    chunk = normalised[30:30 + CHUNK]  # the second episode's first window
    decoded, whole = tokenizer.decode(tokenizer.encode(chunk))
    c = dct_matrix(CHUNK)
    assert whole.all()
    np.testing.assert_allclose(decoded[0], c.T @ np.round(10.0 * (c @ chunk)) / 10.0, atol=1e-5)
    assert np.abs(decoded[0] - chunk).max() <= 0.5 * math.sqrt(CHUNK) / 10.0 + 1e-5
    assert json.loads((out / "processor_config.json").read_text())["scale"] == 10.0


def test_an_existing_folder_is_never_overwritten(dataset, tmp_path):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    with pytest.raises(SystemExit):
        main([str(out), "--dataset.repo_id=local/libero", f"--dataset.root={dataset}", f"--chunk-size={CHUNK}"])
    assert (out / "notes.txt").read_text() == "mine" and sorted(p.name for p in out.iterdir()) == ["notes.txt"]
