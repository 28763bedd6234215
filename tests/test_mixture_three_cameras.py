"""The paper's camera sets in one mixture: a Franka-style source with 2 views (LIBERO's image and
image2, as DROID's exterior + wrist) beside an AgileX source with 3 (head + two wrists).

The build keeps AgileX's 3 views, stock lerobot-train pre-trains the three heads on it, and in the
trained policy a 2-camera sample's prompt holds exactly 2 images and a 3-camera sample's 3, in one
backbone pass; inference runs for a sample of each robot.
"""

from __future__ import annotations

import json

import pytest
import torch
from factories import TINY_HEAD_FLAGS, run, train_command
from test_mixture_cameras import image_runs, recorded_passes

from lerobot_vlact import VLActPolicy

CAMS = [f"observation.images.cam{i}" for i in range(3)]
FRANKA = {"observation.images.image": CAMS[0], "observation.images.image2": CAMS[1]}
AGILEX = {"observation.images.cam_high": CAMS[0], "observation.images.cam_left_wrist": CAMS[1],
          "observation.images.cam_right_wrist": CAMS[2]}


@pytest.fixture(scope="module")
def pretrained(tiny_vlm, tmp_path_factory):
    from lerobot_vlact.data.mixture.cli import build_mixture
    from lerobot_vlact.testing.datasets_like import agilex_like, libero_like

    base = tmp_path_factory.mktemp("cams3")
    libero = libero_like(base / "libero", tasks=("put the alphabet soup in the basket", "pick up the ketchup"),
                         steps=12, size=(32, 32))
    agilex = agilex_like(base / "agilex", tasks=("fold the towel", "stack the bowls"), steps=12, size=(32, 32),
                         video=False)
    root = base / "mixture"
    build_mixture({"repo_id": "local/cams3", "root": str(root), "image_size": [32, 32], "chunk_size": 4,
                   "cameras": CAMS, "sources": [
                       {"root": str(libero), "repo_id": "local/libero", "embodiment": "franka_libero", "weight": 2.0,
                        "cameras": FRANKA},
                       {"root": str(agilex), "repo_id": "local/agilex", "embodiment": "agilex", "weight": 1.0,
                        "cameras": AGILEX}]})
    out = base / "pretrain"
    log = run(train_command(tiny_vlm, root, out, "--policy.heads=[oft,pi,gr00t]", *TINY_HEAD_FLAGS,
                            repo_id="local/cams3", steps=3, batch_size=4))
    return root, out / "checkpoints" / "last" / "pretrained_model", log


@pytest.mark.subprocess
def test_the_three_camera_robot_keeps_its_views_and_the_three_heads_train(pretrained):
    root, model, log = pretrained
    assert ("cameras per embodiment (from the dataset; a prompt holds only its robot's): franka_libero: "
            f"{CAMS[:2]}, agilex: {CAMS}") in log
    assert all(f"{name}:" in log for name in ("loss_oft", "loss_pi", "loss_gr00t"))
    config = json.loads((model / "config.json").read_text())
    assert config["mixture_cameras"] == [CAMS[:2], CAMS]


@pytest.mark.subprocess
def test_a_two_camera_sample_holds_two_images_and_a_three_camera_one_three(pretrained):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_pre_post_processors

    root, model, _ = pretrained
    policy = VLActPolicy.from_pretrained(model).eval()
    pre, _ = make_pre_post_processors(policy.config, pretrained_path=str(model))
    dataset = LeRobotDataset("local/cams3", root=root, delta_timestamps={"action": [i / 10 for i in range(4)]})
    ids = dataset.hf_dataset["observation.vlact_embodiment"]
    franka = next(i for i, e in enumerate(ids) if int(torch.as_tensor(e).flatten()[0]) == 0)
    agilex = next(i for i, e in enumerate(ids) if int(torch.as_tensor(e).flatten()[0]) == 1)
    batch = pre(torch.utils.data.default_collate([dataset[franka], dataset[agilex]]))
    passes = recorded_passes(policy, batch)
    pad = policy.backbone.vlm.config.image_token_id
    assert len(passes) == 1 and passes[0]["images"] == 2 + 3  # one backbone pass, each robot's own views
    per_image = policy.backbone.n_image_tokens
    assert image_runs(passes[0]["ids"][0].tolist(), pad) == [per_image] * 2
    assert image_runs(passes[0]["ids"][1].tolist(), pad) == [per_image] * 3
    with torch.no_grad():
        chunk = policy.predict_action_chunk(batch)
    assert tuple(chunk.shape) == (2, 4, 20) and torch.isfinite(chunk).all()  # both robots, in the layout
