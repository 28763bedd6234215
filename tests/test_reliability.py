"""Bad data never trains silently: non-finite data, losses and weights stop the run by name."""

from __future__ import annotations

import subprocess

import numpy as np
import pytest
import torch
from safetensors.torch import load_file
from lerobot_vlact.testing.datasets_like import libero_actions, write_dataset
from factories import BIN, ENV, TINY_HEADS, make_batch, make_config, make_policy, run, stop_build_at, train_command

from lerobot_vlact import VLActPolicy


@pytest.fixture(scope="module")
def nan_dataset(tmp_path_factory):
    """A LIBERO-shaped dataset with a third of episode 1's actions NaN."""
    rng = np.random.default_rng(0)
    episodes = [(libero_actions(12, rng), "pick up the ketchup"), (libero_actions(12, rng), "pick up the soup")]
    episodes[1][0][:4, 2] = np.nan
    root = tmp_path_factory.mktemp("nan") / "libero_nan"
    return write_dataset(root, cameras=["observation.images.image", "observation.images.image2"], size=(32, 32),
                         fps=10, robot_type="panda", episodes=episodes, state_dim=8, video=False)


def train(tiny_vlm, data, out, *extra):
    return train_command(tiny_vlm, data, out, *extra, repo_id="local/libero_nan", batch_size=4, hidden=32)


@pytest.mark.subprocess
def test_nan_actions_are_refused_before_the_first_step(tiny_vlm, nan_dataset, tmp_path):
    result = subprocess.run(train(tiny_vlm, nan_dataset, tmp_path / "run"), env=ENV, capture_output=True, text=True,
                            timeout=600)
    output = result.stdout + result.stderr
    assert result.returncode != 0
    assert "'action' holds NaN/inf" in output and "episode 1 frame 0" in output and "--policy.nan_actions=mask" in output
    assert not (tmp_path / "run" / "checkpoints").exists()


@pytest.mark.subprocess
def test_nan_actions_mask_trains_with_a_finite_loss(tiny_vlm, nan_dataset, tmp_path):
    log = run(train(tiny_vlm, nan_dataset, tmp_path / "run", "--policy.nan_actions=mask"))
    assert "frames of 'action' hold NaN/inf; those steps get no loss" in log
    losses = [float(line.split("loss:")[1].split()[0]) for line in log.splitlines() if " loss:" in line]
    assert losses and all(np.isfinite(losses)) and losses[0] > 0
    model = tmp_path / "run" / "checkpoints" / "last" / "pretrained_model"
    stats = load_file(str(next(model.glob("policy_preprocessor_step_*_normalizer_processor.safetensors"))))
    assert torch.isfinite(stats["action.mean"]).all() and torch.isfinite(stats["action.std"]).all()


def test_a_non_finite_loss_stops_training_naming_the_losses(tiny_vlm, monkeypatch):
    policy, pre, _ = make_policy(tiny_vlm, heads=["oft", "pi"], **TINY_HEADS)
    batch = pre(make_batch())
    batch["index"] = torch.tensor([17, 18])
    policy.train()
    policy.forward(batch)
    pi = policy.heads["pi"]
    monkeypatch.setattr(pi, "velocity", lambda x_t, t, ctx: torch.full_like(x_t, float("inf")))
    with pytest.raises(FloatingPointError, match=r"non-finite loss at training step 2 .*'loss_oft': [0-9.]+, 'loss_pi': (inf|nan).*batch frames \[17, 18\]"):
        policy.forward(batch)


def test_a_checkpoint_with_non_finite_weights_is_never_written(tiny_vlm, tmp_path):
    policy = VLActPolicy(make_config(tiny_vlm))
    with torch.no_grad():
        policy.heads["oft"].mlp[-1].weight[0, 0] = float("nan")
    with pytest.raises(FloatingPointError, match=r"not written, 1 of \d+ weight tensors hold NaN/inf \(e.g. \['heads.oft.mlp.6.weight'\]\)"):
        policy.save_pretrained(tmp_path / "ckpt")
    assert not (tmp_path / "ckpt" / "model.safetensors").exists() and not (tmp_path / "ckpt" / "config.json").exists()


@pytest.mark.subprocess
def test_a_mixture_build_interrupted_three_times_leaves_no_root_and_a_rerun_completes(tmp_path):
    import signal

    import yaml
    from lerobot_vlact.testing.datasets_like import agilex_like, libero_like

    libero = libero_like(tmp_path / "libero", tasks=("pick up the soup", "pick up the ketchup"), steps=40)
    agilex = agilex_like(tmp_path / "agilex", tasks=("fold the towel", "stack the cups"), steps=40)
    root = tmp_path / "mixture"
    spec = tmp_path / "mixture.yaml"
    spec.write_text(yaml.safe_dump({
        "repo_id": "local/mixture", "root": str(root), "image_size": [64, 64], "chunk_size": 4,
        "cameras": ["observation.images.cam0", "observation.images.cam1"],
        "sources": [
            {"root": str(libero), "embodiment": "franka_libero", "weight": 2,
             "cameras": {"observation.images.image": "observation.images.cam0", "observation.images.image2": "observation.images.cam1"}},
            {"root": str(agilex), "embodiment": "agilex", "weight": 1,
             "cameras": {"observation.images.cam_high": "observation.images.cam0", "observation.images.cam_left_wrist": "observation.images.cam1"}},
        ]}))
    # two shards (LIBERO's two episodes, then AgileX's): inside the first, at its last episode, inside the second
    for rank, episodes in ((0, 1), (0, 2), (1, 1)):
        reached, code = stop_build_at(spec, rank, episodes, signal.SIGINT, tmp_path / "paused")
        assert reached and code != 0, f"shard {rank} after {episodes} episodes: reached {reached}, exit {code}"
        assert not root.exists(), f"a root appeared after SIGINT in shard {rank} after {episodes} episodes"
    run([str(BIN / "vlact-build-mixture"), str(spec)])
    assert (root / "meta" / "vlact_mixture.json").is_file()
