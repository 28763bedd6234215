"""`vlact-build-mixture` on datasets shaped like published ones, and stock lerobot-train on the result."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
from lerobot_vlact.testing.datasets_like import agilex_like, droid_like, libero_like
from factories import BIN, TINY_HEAD_FLAGS, run, train_command

from lerobot_vlact.data.mixture import finish as mixture_finish
from lerobot_vlact.data.mixture.cli import build_mixture, partial_folder

LIBERO_CAMERAS = {"observation.images.image": "observation.images.cam0", "observation.images.image2": "observation.images.cam1"}
AGILEX_CAMERAS = {"observation.images.cam_high": "observation.images.cam0", "observation.images.cam_left_wrist": "observation.images.cam1"}
DROID_CAMERAS = {"observation.images.exterior_image_1_left": "observation.images.cam0",
                 "observation.images.wrist_image_left": "observation.images.cam1"}


@pytest.fixture(scope="module")
def sources(tmp_path_factory):
    base = tmp_path_factory.mktemp("sources")
    libero = libero_like(base / "libero", tasks=("put the alphabet soup in the basket", "n/a", "pick up the ketchup"))
    agilex = agilex_like(base / "agilex", tasks=("fold the towel", "stack the cups"))
    return libero, agilex


def spec(sources, root, **overrides) -> dict:
    libero, agilex = sources
    data = {
        "repo_id": "local/mixture", "root": str(root), "image_size": [32, 32], "chunk_size": 4,
        "cameras": ["observation.images.cam0", "observation.images.cam1"],
        "sources": [
            {"root": str(libero), "repo_id": "local/libero", "embodiment": "franka_libero", "weight": 2.0,
             "cameras": dict(LIBERO_CAMERAS)},
            {"root": str(agilex), "repo_id": "local/agilex", "embodiment": "agilex", "weight": 1.0,
             "cameras": dict(AGILEX_CAMERAS)},
        ],
    }
    data.update(overrides)
    return data


@pytest.fixture(scope="module")
def mixture(sources, tmp_path_factory):
    root = tmp_path_factory.mktemp("mix") / "mixture"
    return root, build_mixture(spec(sources, root))


def test_mixture_merges_different_robots_and_reports_cleaning(mixture):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root, info = mixture
    dataset = LeRobotDataset("local/mixture", root=root)
    assert tuple(dataset.meta.features["action"]["shape"]) == (20,)
    assert set(dataset.meta.camera_keys) == {"observation.images.cam0", "observation.images.cam1"}
    assert dataset[0]["observation.images.cam0"].shape == (3, 32, 32)
    assert dataset.meta.total_episodes == 4  # the "n/a" episode is dropped
    libero, agilex = info["report"]["local/libero"], info["report"]["local/agilex"]
    assert libero["episodes_dropped_task"] == 1 and libero["frames_discarded_task"] == 30
    assert libero["frames_kept"] >= 0.9 * 60 and agilex["frames_kept"] == 60  # LIBERO's OSC units declared
    assert libero["gripper_fit"]["open"] == -1.0 and libero["gripper_fit"]["closed"] == 1.0
    saved = json.loads((root / "meta" / "vlact_mixture.json").read_text())
    assert [e["name"] for e in saved["embodiments"]] == ["franka_libero", "agilex"]
    # the wrist rolls run from pi - 0.1 to pi + 0.1 over 30 steps: past pi from step 15, in both episodes
    assert agilex["frames_with_joints_outside_pi"] == 30 and libero["frames_with_joints_outside_pi"] == 0
    assert saved["report"]["local/agilex"]["frames_with_joints_outside_pi"] == 30
    assert not partial_folder(root).exists()


def test_the_command_prints_each_sources_count_of_joints_outside_pi(mixture, tmp_path, monkeypatch, capsys):
    from lerobot_vlact.data.mixture import cli as command

    monkeypatch.setattr(command, "build_mixture", lambda *args, **kwargs: mixture[1])  # the build above
    (tmp_path / "mixture.yaml").write_text("repo_id: local/mixture\n")
    command.main([str(tmp_path / "mixture.yaml")])
    lines = capsys.readouterr().out.splitlines()
    assert any(line.startswith("  local/agilex: ") and "frames_with_joints_outside_pi=30," in line for line in lines)
    assert any(line.startswith("  local/libero: ") and "frames_with_joints_outside_pi=0," in line for line in lines)


def test_the_demo_like_libero_source_without_its_units_is_refused_naming_the_rule(sources, tmp_path):
    data = spec(sources, tmp_path / "never")
    data["sources"][0]["units"] = [1.0] * 7  # as if LIBERO's commands were metres per step
    with pytest.raises(ValueError, match=r"sources\[0\] \(local/libero\): keeps \d+ of 90 frames .* the eef_velocity rule removes \d+% of its frames .*declare the source's `units`"):
        build_mixture(data)
    assert not (tmp_path / "never").exists()
    data["sources"][0]["max_discard"] = 1.0
    data["sources"][0]["weight"] = 2.0
    with pytest.raises(ValueError, match=r"keeps 0 of 90 frames"):  # a source keeping nothing is never accepted
        build_mixture(data)


def test_a_rule_removing_a_fifth_to_a_half_of_a_source_is_a_named_warning(tmp_path):
    from lerobot_vlact.testing.datasets_like import droid_actions, write_dataset

    rng = np.random.default_rng(4)
    episodes = []
    for index in range(4):
        actions = droid_actions(20, rng)
        if index == 0:
            actions[:, 0] = 1.0 / 15  # 1 m/s for a whole episode: a logging fault
        episodes.append((actions, "put the marker in the cup"))
    droid = write_dataset(tmp_path / "droid", cameras=["observation.images.exterior_image_1_left",
                                                       "observation.images.wrist_image_left"], size=(32, 32), fps=15,
                          robot_type="franka", episodes=episodes, state_dim=8, video=False)
    info = build_mixture({"repo_id": "local/m", "root": str(tmp_path / "m"), "image_size": [32, 32], "chunk_size": 4,
                          "cameras": ["observation.images.cam0", "observation.images.cam1"],
                          "sources": [{"root": str(droid), "embodiment": "franka", "cameras": DROID_CAMERAS}]})
    assert info["report"]["local/droid"]["frames_kept"] == 60
    assert any(w.startswith("sources[0] (local/droid): the eef_velocity rule removes 25% of its frames") for w in info["warnings"])


def test_mixture_weights_set_the_effective_proportions(mixture):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root, _ = mixture
    table = LeRobotDataset("local/mixture", root=root).hf_dataset.with_format("numpy")
    ids = np.asarray(table["observation.vlact_embodiment"]).reshape(-1)
    weights = np.asarray(table["observation.vlact_sample_weight"]).reshape(-1)
    share_franka = weights[ids == 0].sum() / weights.sum()  # expectation under uniform sampling
    assert share_franka == pytest.approx(2 / 3, rel=1e-5)


def test_a_droid_shaped_video_source_with_three_cameras_builds(tmp_path):
    droid = droid_like(tmp_path / "droid")
    info = build_mixture({"repo_id": "local/m", "root": str(tmp_path / "m"), "image_size": [64, 96], "chunk_size": 4,
                          "cameras": ["observation.images.cam0", "observation.images.cam1"],
                          "sources": [{"root": str(droid), "embodiment": "franka", "cameras": DROID_CAMERAS}]})
    assert info["report"]["local/droid"]["frames_kept"] == 20


@pytest.mark.subprocess
def test_stock_lerobot_train_pretrains_on_the_mixture_with_three_heads(mixture, tiny_vlm, tmp_path):
    root, _ = mixture
    out = tmp_path / "pretrain"
    log = run(train_command(tiny_vlm, root, out, "--policy.heads=[oft,pi,gr00t]", *TINY_HEAD_FLAGS,
                            "--policy.embodiment_loss_weights={franka_libero: 8.0, agilex: 1.0}",
                            repo_id="local/mixture", steps=3, batch_size=4))
    for name in ("loss_oft", "loss_pi", "loss_gr00t"):
        assert f"{name}:" in log, name
    assert "nan" not in log.split("step:3")[-1].split("\n")[0]
    config = json.loads((out / "checkpoints" / "last" / "pretrained_model" / "config.json").read_text())
    assert [e["name"] for e in config["mixture_embodiments"]] == ["franka_libero", "agilex"]
    assert config["gr00t_embodiment_conditioning"] is False  # the shared GR00T head, recorded in the checkpoint


def folder_hash(folder: Path) -> str:
    digest = hashlib.sha256()
    for path in sorted(p for p in folder.rglob("*") if p.is_file()):
        digest.update(str(path.relative_to(folder)).encode() + path.read_bytes())
    return digest.hexdigest()


@pytest.mark.parametrize("change, message", [
    (lambda d: d["sources"][0].update(embodiment="ur5"), r"sources\[0\]\.embodiment: unknown embodiment 'ur5'"),
    (lambda d: d["sources"][0].pop("embodiment"), r"sources\[0\]\.embodiment: expected a built-in embodiment name or an embodiment file, found none"),
    (lambda d: d["sources"][1].update(embodiment="franka"), r"sources\[1\] \(local/agilex\): embodiment 'franka' expects 7-dim actions, the dataset has 14-dim actions"),
    (lambda d: d["sources"][0]["cameras"].update({"observation.images.top": d["sources"][0]["cameras"].pop("observation.images.image")}),
     r"camera 'observation.images.top' not in the dataset"),
    (lambda d: d["sources"][0].update(cameras={}), r"sources\[0\]\.cameras: expected a mapping of one or more source cameras to the mixture's cameras \['observation.images.cam0', 'observation.images.cam1'\], found \{\}"),
    (lambda d: d.pop("root"), r"'root': expected a string, found None"),
    (lambda d: d.update(image_size=[0, 0]), r"'image_size': expected \[height, width\], each a multiple of 32, found \[0, 0\]"),
    (lambda d: d.update(chunk_size=0), r"'chunk_size': expected an integer >= 1, found 0"),
    (lambda d: d["sources"][0].update(weight=0), r"sources\[0\]\.weight: expected a number > 0, found 0"),
    (lambda d: d["sources"][0].update(gripper_range=[1.0]), r"gripper_range: expected \(open, closed\), found \[1.0\]"),
])
def test_bad_mixture_input_fails_before_writing(sources, tmp_path, change, message):
    data = spec(sources, tmp_path / "never")
    change(data)
    with pytest.raises((ValueError, KeyError, FileNotFoundError), match=message):
        build_mixture(data)
    assert not (tmp_path / "never").exists() and not partial_folder(tmp_path / "never").exists()


def test_a_missing_source_root_is_named_and_not_created(sources, tmp_path):
    data = spec(sources, tmp_path / "never")
    data["sources"][1]["root"] = str(tmp_path / "no_such_dataset")
    with pytest.raises(FileNotFoundError, match=r"sources\[1\]\.root: expected a LeRobot dataset folder .*no_such_dataset"):
        build_mixture(data)
    assert not (tmp_path / "no_such_dataset").exists()


def test_an_existing_root_is_left_bit_identical(mixture, sources):
    root, _ = mixture
    before = folder_hash(root)
    with pytest.raises(FileExistsError, match=r"already exists; nothing written"):
        build_mixture(spec(sources, root))
    assert folder_hash(root) == before


def test_an_interrupted_build_leaves_no_root_and_a_rerun_completes(sources, tmp_path, monkeypatch):
    root = tmp_path / "mixture"

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt  # after the frames are written and aggregated, before the metadata and the move
    monkeypatch.setattr(mixture_finish, "write_mixture_metadata", interrupted)
    with pytest.raises(KeyboardInterrupt):
        build_mixture(spec(sources, root))
    assert not root.exists() and (partial_folder(root) / "plan.json").is_file()  # kept to resume, beside the root
    monkeypatch.undo()
    build_mixture(spec(sources, root))
    assert (root / "meta" / "vlact_mixture.json").is_file() and not partial_folder(root).exists()


@pytest.mark.subprocess
def test_a_mixture_without_its_metadata_is_refused_by_the_policy(mixture, tmp_path, tiny_vlm):
    """Neither meta/vlact_mixture.json nor the table in meta/info.json (an edited copy of an older build)."""
    import shutil

    root, _ = mixture
    broken = tmp_path / "broken"
    shutil.copytree(root, broken)
    (broken / "meta" / "vlact_mixture.json").unlink()
    info = json.loads((broken / "meta" / "info.json").read_text())
    del info["features"]["observation.vlact_embodiment"]["vlact_embodiments"]
    (broken / "meta" / "info.json").write_text(json.dumps(info))
    import subprocess

    from factories import ENV

    result = subprocess.run([str(BIN / "lerobot-train"), "--policy.type=vlact", f"--policy.vlm_name_or_path={tiny_vlm}",
                             "--policy.device=cpu", "--policy.push_to_hub=false", "--dataset.repo_id=local/broken",
                             f"--dataset.root={broken}", f"--output_dir={tmp_path / 'out'}", "--steps=1",
                             "--wandb.enable=false"], env=ENV, capture_output=True, text=True, timeout=600)
    assert result.returncode != 0
    output = result.stderr + result.stdout
    assert "has VLAct mixture columns" in output and "copy the original mixture's meta/vlact_mixture.json" in output
    assert not (tmp_path / "out" / "checkpoints").exists()


def test_training_start_takes_the_table_and_keeps_the_per_frame_columns_out_of_the_inputs(mixture):
    """LeRobot hands the mixture's embodiment id and sample weight over as input features; the run
    reads them from the batch, so training start takes them out (they are never normalised)."""
    from lerobot.configs.types import FeatureType
    from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata
    from lerobot.utils.feature_utils import dataset_to_policy_features

    from lerobot_vlact import VLActConfig
    from lerobot_vlact.policies.vlact.training_start import adopt_dataset

    root, _ = mixture
    meta = LeRobotDatasetMetadata("local/mixture", root=root)
    features = dataset_to_policy_features(meta.features)
    config = VLActConfig(device="cpu", embodiment=None, output_features={"action": features["action"]},
                         input_features={k: f for k, f in features.items() if f.type is not FeatureType.ACTION})
    assert {"observation.vlact_embodiment", "observation.vlact_sample_weight"} <= set(config.input_features)
    adopt_dataset(config, meta)
    assert sorted(config.input_features) == ["observation.images.cam0", "observation.images.cam1", "observation.state"]
    assert [e["name"] for e in config.mixture_embodiments] == ["franka_libero", "agilex"]
    assert config.action_mode == "mixture" and config.action_dim == 20
