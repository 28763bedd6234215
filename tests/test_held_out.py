"""Stock `lerobot-train --dataset.eval_split --eval_steps` logs VLAct's held-out metrics per head, and they
are what the saved policy does on the held-out frames, computed here independently."""

from __future__ import annotations

import re

import numpy as np
import pytest
import torch
from factories import BIN, run
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.policies.factory import make_pre_post_processors

from lerobot_vlact import VLActPolicy
from lerobot_vlact.testing.datasets_like import libero_actions, write_dataset

CHUNK, FPS, STEPS = 4, 10, 12
HELD_OUT_EPISODE = 3  # 4 episodes of one task; eval_split=0.25 holds out the last ceil(4 * 0.25) = 1


@pytest.fixture(scope="module")
def four_episodes(tmp_path_factory):
    rng = np.random.default_rng(3)
    episodes = [(libero_actions(STEPS, rng), "put the soup in the basket") for _ in range(4)]
    root = tmp_path_factory.mktemp("held_out") / "libero4"
    return write_dataset(root, cameras=["observation.images.image", "observation.images.image2"], size=(32, 32),
                         fps=FPS, robot_type="panda", episodes=episodes, state_dim=8, video=False)


def held_out_line(log: str) -> dict[str, float]:
    lines = [line for line in log.splitlines() if "held-out:" in line]
    assert len(lines) == 1, f"expected one held-out line (one evaluation), found {lines}"
    frames = int(re.search(r"held-out: (\d+) frames", lines[0]).group(1))
    values = {key: float(value) for key, value in re.findall(r"(\w+)=([-+0-9.e]+)", lines[0])}
    return {"frames": frames, **values}


def predict_held_out(checkpoint, data):
    """Per held-out frame: the saved policy's normalised and native chunks, the recorded ones, the pad mask."""
    policy = VLActPolicy.from_pretrained(checkpoint).eval()
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(checkpoint))
    dataset = LeRobotDataset("local/libero4", root=data, episodes=[HELD_OUT_EPISODE],
                             delta_timestamps={"action": [i / FPS for i in range(CHUNK)]})
    rows = []
    for item in torch.utils.data.DataLoader(dataset, batch_size=4, shuffle=False):
        recorded, pad = item["action"].clone(), item["action_is_pad"].clone()
        batch = pre(item)
        normalised = policy.predict_action_chunk(batch)
        rows.append((normalised, post(normalised), batch["action"], recorded, pad))
    return [torch.cat(column) for column in zip(*rows)]


@pytest.mark.subprocess
@pytest.mark.parametrize("layout", [False, True], ids=["native", "layout"])
def test_eval_split_logs_the_held_out_loss_and_native_l1_of_each_head(tiny_vlm, four_episodes, tmp_path, layout):
    out = tmp_path / "run"
    flags = ["--policy.action_layout=true", "--policy.embodiment=franka_libero"] if layout else []
    log = run([str(BIN / "lerobot-train"), "--policy.type=vlact", f"--policy.vlm_name_or_path={tiny_vlm}",
               "--policy.dtype=float32", "--policy.device=cpu", "--policy.push_to_hub=false",
               f"--policy.chunk_size={CHUNK}", f"--policy.n_action_steps={CHUNK}", "--policy.oft_hidden_dim=32",
               "--policy.image_size=[32,32]", "--policy.heads=[oft]", *flags,
               "--dataset.repo_id=local/libero4", f"--dataset.root={four_episodes}", "--dataset.eval_split=0.25",
               "--eval_steps=2", f"--output_dir={out}", "--steps=2", "--batch_size=4", "--num_workers=0",
               "--save_freq=2", "--log_freq=1", "--wandb.enable=false"])
    logged = held_out_line(log)
    assert re.search(r"eval_loss=", log)  # LeRobot's own line of the same evaluation

    checkpoint = out / "checkpoints" / "000002" / "pretrained_model"  # saved right after the evaluation
    normalised, native, normalised_truth, recorded, pad = predict_held_out(checkpoint, four_episodes)
    assert logged["frames"] == STEPS == native.shape[0]
    valid = ~pad[..., None].expand_as(recorded)
    # L1 in the dataset's units: mean |predicted - recorded| over every element of every unpadded step.
    l1 = (native - recorded).abs()[valid].sum() / valid.sum()
    assert logged["l1_oft"] == pytest.approx(l1.item(), rel=1e-4)
    if not layout:
        # OFT's loss on mean/std-normalised actions under the authors' arithmetic (the defaults): padded
        # steps are supervised on LeRobot's repeat of the last action, and every frame has the same
        # 7 x CHUNK elements, so the batch-element mean is the mean over frames of each frame's mean |error|
        per_frame = [(normalised[i] - normalised_truth[i]).abs().mean() for i in range(len(valid))]
        assert pad.any()  # the held-out episode's last frames reach past its end
        assert logged["loss_oft"] == pytest.approx(torch.stack(per_frame).mean().item(), rel=1e-4)
    assert 0 < logged["loss_oft"] < 100
