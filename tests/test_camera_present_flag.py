"""The per-frame camera-present flag: two sources of one robot with different cameras in one mixture.

A LIBERO-like source with both views (agentview + wrist) beside a LIBERO-like source of the same
`franka_libero` embodiment that maps only the agentview (a dataset recorded without the wrist
camera). Each frame's `observation.vlact_cameras_present` says which of the mixture's cameras it
has; a sample's prompt holds the images its flag marks present, whatever its embodiment has.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from factories import TINY_HEAD_FLAGS, edit_dataset, run, train_command
from test_mixture_cameras import IMAGE, IMAGE2, fake_root, image_runs, mixed_batch, mixture_policy, recorded_passes

from lerobot_vlact import VLActPolicy
from lerobot_vlact.data.mixture.format import CAMERAS_KEY, CAMERAS_PRESENT_COLUMN, EMBODIMENT_COLUMN, read_mixture_metadata
from lerobot_vlact.data.mixture.spec import parse_mixture_spec
from lerobot_vlact.policies.vlact.camera_sets import CameraSets

CAM0, CAM1 = "observation.images.cam0", "observation.images.cam1"
BOTH = {"observation.images.image": CAM0, "observation.images.image2": CAM1}
AGENTVIEW_ONLY = {"observation.images.image": CAM0}


def mixture_file(both, agentview, root) -> dict:
    return {"repo_id": "local/flag", "root": str(root), "image_size": [32, 32], "chunk_size": 4, "cameras": [CAM0, CAM1],
            "sources": [{"root": str(both), "repo_id": "local/both", "embodiment": "franka_libero", "weight": 1.0,
                         "cameras": dict(BOTH)},
                        {"root": str(agentview), "repo_id": "local/agentview", "embodiment": "franka_libero",
                         "weight": 1.0, "cameras": dict(AGENTVIEW_ONLY)}]}


def test_two_sources_of_one_embodiment_may_map_different_cameras(tmp_path):
    spec = parse_mixture_spec(mixture_file(fake_root(tmp_path / "a"), fake_root(tmp_path / "b"), tmp_path / "m"))
    assert [s.has_cameras(spec.cameras) for s in spec.sources] == [[CAM0, CAM1], [CAM0]]


# ---- the choice of cameras, by hand ------------------------------------------------------------------------

def test_the_flag_decides_each_samples_cameras_over_its_embodiments():
    keys = ["observation.images.a", "observation.images.b", "observation.images.c"]
    sets = CameraSets(keys, ["franka", "agilex"], [keys[:2], keys], flag_cameras=keys)
    # embodiment 1 (all three views), but its frame lacks b; embodiment 0's frame has both of its own
    assert sets.for_samples([1, 0], present=[[1.0, 0.0, 1.0], [1.0, 1.0, 0.0]]) == (keys, [(0, 2), (0, 1)])
    assert sets.for_samples([1, 1], present=[[0.0, 1.0, 0.0], [0.0, 1.0, 0.0]]) == ([keys[1]], None)
    assert sets.for_samples([0, 1]) == (keys, [(0, 1), (0, 1, 2)])  # no flag: the embodiments' cameras
    with pytest.raises(ValueError, match=r"camera-present flag of sample 1: expected at least one of the policy's "
                                         r"cameras .* present, found \[0.0, 0.0, 0.0\]"):
        sets.for_samples([0, 0], present=[[1.0, 1.0, 1.0], [0.0, 0.0, 0.0]])
    with pytest.raises(ValueError, match=r"camera-present flag of sample 0: expected 3 entries for .*, found 2"):
        sets.for_samples([0], present=[[1.0, 1.0]])


def flagged_policy(tiny_vlm):
    """The 2-embodiment mixture policy of test_mixture_cameras (franka_libero: both cameras, aloha:
    IMAGE), with frames that carry the flag over (IMAGE, IMAGE2)."""
    policy, pre = mixture_policy(tiny_vlm)
    policy.camera_sets.flag_cameras = [IMAGE, IMAGE2]
    return policy, pre


def test_a_frame_without_a_camera_holds_one_image_fewer_and_its_placeholder_never_reaches_the_backbone(tiny_vlm):
    policy, pre = flagged_policy(tiny_vlm)
    pad = policy.backbone.vlm.config.image_token_id
    raw = mixed_batch([0, 0])  # two franka_libero frames: the second lacks the wrist view
    raw[CAMERAS_PRESENT_COLUMN] = torch.tensor([[1.0, 1.0], [1.0, 0.0]])
    first = recorded_passes(policy, pre(raw))
    assert len(first) == 1 and first[0]["images"] == 3
    assert image_runs(first[0]["ids"][0].tolist(), pad) == [4, 4]  # 64 x 64 images: 4 tokens each
    assert image_runs(first[0]["ids"][1].tolist(), pad) == [4]
    raw[IMAGE2][1] = torch.rand(3, 48, 48, generator=torch.Generator().manual_seed(7))
    assert torch.equal(recorded_passes(policy, pre(raw))[0]["z"], first[0]["z"])
    raw[IMAGE2][0] = torch.rand(3, 48, 48, generator=torch.Generator().manual_seed(7))  # a present view counts
    assert not torch.equal(recorded_passes(policy, pre(raw))[0]["z"][0], first[0]["z"][0])


# ---- the build, an edited copy, and stock lerobot-train ------------------------------------------------------

@pytest.fixture(scope="module")
def built(tmp_path_factory):
    from lerobot_vlact.data.mixture.cli import build_mixture
    from lerobot_vlact.testing.datasets_like import libero_like

    base = tmp_path_factory.mktemp("flag")
    both = libero_like(base / "both", tasks=("put the alphabet soup in the basket", "pick up the ketchup"), steps=12)
    agentview = libero_like(base / "agentview", tasks=("pick up the milk", "pick up the butter"), steps=12, seed=5)
    root = base / "mixture"
    build_mixture(mixture_file(both, agentview, root))
    return root


def flags_by_episode(root) -> dict[int, set[tuple[float, ...]]]:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    data = LeRobotDataset("local/flag", root=root).hf_dataset.with_format("numpy")
    episodes, flags = np.asarray(data["episode_index"]), np.asarray(data[CAMERAS_PRESENT_COLUMN])
    return {int(e): {tuple(float(v) for v in row) for row in flags[episodes == e]} for e in np.unique(episodes)}


def test_the_build_writes_each_frames_flag_and_the_robots_cameras(built):
    features = json.loads((built / "meta" / "info.json").read_text())["features"]
    assert features[CAMERAS_PRESENT_COLUMN]["names"] == [CAM0, CAM1]
    assert features[EMBODIMENT_COLUMN][CAMERAS_KEY] == [[CAM0, CAM1]]  # the robot: any of its sources' cameras
    assert read_mixture_metadata(built, features)["flag_cameras"] == [CAM0, CAM1]
    # episodes 0, 1 from the source with both views, 2, 3 from the agentview-only one
    assert flags_by_episode(built) == {0: {(1.0, 1.0)}, 1: {(1.0, 1.0)}, 2: {(1.0, 0.0)}, 3: {(1.0, 0.0)}}


def test_a_flag_that_names_no_camera_of_the_dataset_is_refused(built):
    features = json.loads((built / "meta" / "info.json").read_text())["features"]
    features[CAMERAS_PRESENT_COLUMN]["names"] = [CAM0, "observation.images.wrist"]
    with pytest.raises(ValueError, match=r"\['observation.vlact_cameras_present'\]\['names'\]: expected the dataset's "
                                         r"cameras \['observation.images.cam0', 'observation.images.cam1'\] .*, found "
                                         r"\['observation.images.cam0', 'observation.images.wrist'\]"):
        read_mixture_metadata(built, features)


@pytest.mark.subprocess
def test_an_edited_copy_keeps_each_frames_flag(built, tmp_path):
    out = tmp_path / "edited"
    edit_dataset(["--repo_id=local/flag", f"--root={built}", "--new_repo_id=local/flag", f"--new_root={out}",
                  "--operation.type=delete_episodes", "--operation.episode_indices=[0, 3]"])
    assert flags_by_episode(out) == {0: {(1.0, 1.0)}, 1: {(1.0, 0.0)}}  # former episodes 1 and 2


@pytest.mark.subprocess
def test_stock_lerobot_train_reads_the_flag_and_the_trained_policy_gives_each_frame_its_views(built, tiny_vlm, tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_pre_post_processors

    out = tmp_path / "pretrain"
    log = run(train_command(tiny_vlm, built, out, "--policy.heads=[oft,gr00t]", *TINY_HEAD_FLAGS, repo_id="local/flag",
                            steps=2, batch_size=4))
    assert "loss_oft:" in log and "loss_gr00t:" in log
    model = out / "checkpoints" / "last" / "pretrained_model"
    assert json.loads((model / "config.json").read_text())["mixture_flag_cameras"] == [CAM0, CAM1]
    policy = VLActPolicy.from_pretrained(model).eval()
    pre, _ = make_pre_post_processors(policy.config, pretrained_path=str(model))
    dataset = LeRobotDataset("local/flag", root=built, delta_timestamps={"action": [i / 10 for i in range(4)]})
    episodes = np.asarray(dataset.hf_dataset.with_format("numpy")["episode_index"])
    both, agentview = int(np.flatnonzero(episodes == 0)[0]), int(np.flatnonzero(episodes == 2)[0])
    passes = recorded_passes(policy, pre(torch.utils.data.default_collate([dataset[both], dataset[agentview]])))
    pad, per_image = policy.backbone.vlm.config.image_token_id, policy.backbone.n_image_tokens
    assert len(passes) == 1 and passes[0]["images"] == 2 + 1
    assert image_runs(passes[0]["ids"][0].tolist(), pad) == [per_image] * 2
    assert image_runs(passes[0]["ids"][1].tolist(), pad) == [per_image]
