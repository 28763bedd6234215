"""A mixture source may have fewer cameras than the mixture: LIBERO's two views beside ALOHA's one `top`.

The spec accepts any non-empty subset, the build records each embodiment's cameras and writes a
placeholder column for the camera a robot lacks, and the policy gives each sample's prompt only its
robot's images, in one backbone pass, so the absent camera changes nothing for anyone.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from factories import BIN, CAMERAS, TINY_HEAD_FLAGS, edit_dataset, make_batch, make_config, make_stats, run, train_command

from lerobot_vlact import VLActPolicy, make_vlact_pre_post_processors
from lerobot_vlact.data.mixture.format import CAMERAS_KEY, EMBODIMENT_COLUMN, read_mixture_metadata
from lerobot_vlact.data.mixture.spec import parse_mixture_spec
from lerobot_vlact.embodiments import get_embodiment

CAM0, CAM1 = "observation.images.cam0", "observation.images.cam1"
LIBERO_CAMERAS = {"observation.images.image": CAM0, "observation.images.image2": CAM1}
ALOHA_CAMERAS = {"observation.images.top": CAM0}


def fake_root(folder: Path) -> Path:
    (folder / "meta").mkdir(parents=True)
    (folder / "meta" / "info.json").write_text("{}")  # the spec only checks that it is a dataset folder
    return folder


def mixture_file(libero: Path, aloha: Path, root: Path, aloha_cameras=None) -> dict:
    return {
        "repo_id": "local/cams", "root": str(root), "image_size": [32, 32], "chunk_size": 4, "cameras": [CAM0, CAM1],
        "sources": [
            {"root": str(libero), "repo_id": "local/libero", "embodiment": "franka_libero", "weight": 2.0,
             "cameras": dict(LIBERO_CAMERAS)},
            {"root": str(aloha), "repo_id": "local/aloha", "embodiment": "aloha", "weight": 1.0,
             "cameras": dict(ALOHA_CAMERAS) if aloha_cameras is None else aloha_cameras},
        ],
    }


# ---- spec ------------------------------------------------------------------------------------------------------

@pytest.fixture
def roots(tmp_path):
    return fake_root(tmp_path / "libero"), fake_root(tmp_path / "aloha")


def test_a_one_camera_source_in_a_two_camera_mixture_is_accepted(roots, tmp_path):
    spec = parse_mixture_spec(mixture_file(*roots, tmp_path / "m"))
    assert spec.sources[1].cameras == {"observation.images.top": CAM0}
    assert spec.sources[1].has_cameras(spec.cameras) == [CAM0]
    assert spec.sources[0].has_cameras(spec.cameras) == [CAM0, CAM1]


@pytest.mark.parametrize("cameras, error, message", [
    ({}, ValueError, r"sources\[1\]\.cameras: expected a mapping of one or more source cameras to the mixture's cameras "
                     r"\['observation.images.cam0', 'observation.images.cam1'\], found \{\}"),
    (None, ValueError, r"sources\[1\]\.cameras: expected a mapping of one or more source cameras .* found None"),
    ({"observation.images.top": "observation.images.cam9"}, KeyError,
     r"sources\[1\]\.cameras: targets \['observation.images.cam9'\] are not among the mixture's cameras "
     r"\['observation.images.cam0', 'observation.images.cam1'\]"),
    ({"observation.images.top": CAM0, "observation.images.angle": CAM0}, KeyError,
     r"sources\[1\]\.cameras: expected each mixture camera mapped at most once, found \['observation.images.cam0'\] "
     r"mapped from \['observation.images.angle', 'observation.images.top'\]"),
])
def test_an_empty_or_unknown_camera_mapping_is_refused_naming_the_field(roots, tmp_path, cameras, error, message):
    data = mixture_file(*roots, tmp_path / "m", aloha_cameras=cameras)
    if cameras is None:
        del data["sources"][1]["cameras"]
    with pytest.raises(error, match=message):
        parse_mixture_spec(data)


def test_a_mixture_camera_no_source_maps_is_refused(roots, tmp_path):
    data = mixture_file(*roots, tmp_path / "m")
    data["cameras"].append("observation.images.cam2")
    with pytest.raises(ValueError, match=r"'cameras': expected each mixture camera mapped by at least one source, "
                                         r"found \['observation.images.cam2'\] mapped by none"):
        parse_mixture_spec(data)


def test_the_pretraining_template_holds_the_papers_sources_two_franka_and_three_agilex_views(tmp_path):
    """configs/mixtures/example.yaml parses, pre-trains on no downstream benchmark, and mixes 1 : 2."""
    data = yaml.safe_load((Path(__file__).resolve().parents[1] / "configs/mixtures/example.yaml").read_text())
    for i, source in enumerate(data["sources"]):  # the template's roots are examples: stand-ins here
        source["root"] = str(fake_root(tmp_path / f"source{i}"))
    spec = parse_mixture_spec(data)
    assert [s.repo_id.split("/")[1].split("_")[0] for s in spec.sources] == [
        "droid", "droid", "molmoact", "molmoact", "molmoact", "molmoact", "interndata", "robocoin"]
    assert not any("libero" in s.repo_id.lower() or s.embodiment.name == "franka_libero" for s in spec.sources)
    views = {s.embodiment.name: set() for s in spec.sources}
    weight = {name: 0.0 for name in views}
    for s in spec.sources:
        views[s.embodiment.name].add(tuple(sorted(s.cameras.values())))
        weight[s.embodiment.name] += s.weight
    assert views == {"franka": {(CAM0, CAM1)}, "agilex": {(CAM0, CAM1, "observation.images.cam2")}}
    assert weight == {"franka": 2.0, "agilex": 1.0}  # dual-arm : single-arm = 1 : 2
    assert spec.sources[6].embodiment.units == (1, 1, -1, 1, 1, 1, 1, 1, 1, -1, 1, 1, 1, 1)  # third joints flipped


# ---- build -----------------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def built(tmp_path_factory):
    from lerobot_vlact.data.mixture.cli import build_mixture
    from lerobot_vlact.testing.datasets_like import aloha_like, libero_like

    base = tmp_path_factory.mktemp("cams")
    libero = libero_like(base / "libero", tasks=("put the alphabet soup in the basket", "pick up the ketchup"), steps=12)
    aloha = aloha_like(base / "aloha", tasks=("transfer_cube", "transfer_cube"), steps=12)
    root = base / "mixture"
    return root, build_mixture(mixture_file(libero, aloha, root))


def test_the_build_records_each_embodiments_cameras_and_fills_the_absent_one(built):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root, info = built
    dataset = LeRobotDataset("local/cams", root=root)
    features = dataset.meta.features
    assert features[EMBODIMENT_COLUMN][CAMERAS_KEY] == [[CAM0, CAM1], [CAM0]]  # franka_libero, aloha
    assert features[CAM1]["dtype"] == "video" and tuple(features[CAM1]["shape"]) == (32, 32, 3)
    metadata = read_mixture_metadata(root, features)
    assert metadata["embodiment_cameras"] == [[CAM0, CAM1], [CAM0]]
    assert [s["cameras"] for s in metadata["sources"]] == [[CAM0, CAM1], [CAM0]]
    assert info["report"]["local/aloha"]["cameras"] == [CAM0]
    assert info["report"]["local/aloha"]["placeholder_cameras"] == [CAM1]
    assert info["report"]["local/libero"]["placeholder_cameras"] == []
    ids = np.asarray(dataset.hf_dataset.with_format("numpy")["observation.vlact_embodiment"]).reshape(-1)
    aloha_frame, libero_frame = dataset[int(np.flatnonzero(ids == 1)[0])], dataset[int(np.flatnonzero(ids == 0)[0])]
    assert float(aloha_frame[CAM1].max()) <= 2 / 255  # the placeholder: black, through AV1's 4:2:0
    # the recorded views: shade 40 + 4 * step plus noise in [0, 20) (datasets_like.write_dataset), here step 0
    assert float(aloha_frame[CAM0].mean()) > 40 / 255 and float(libero_frame[CAM1].mean()) > 40 / 255


def test_a_mixture_without_the_camera_lists_has_every_camera_on_every_embodiment(built):
    from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata

    root, _ = built
    features = json.loads(json.dumps(LeRobotDatasetMetadata("local/cams", root=root).features))
    del features[EMBODIMENT_COLUMN][CAMERAS_KEY]  # as a mixture built before the lists were kept
    assert read_mixture_metadata(root, features)["embodiment_cameras"] is None
    features[EMBODIMENT_COLUMN][CAMERAS_KEY] = [[CAM0, CAM1]]
    with pytest.raises(ValueError, match=r"\['vlact_embodiment_cameras'\]: expected one camera list per embodiment "
                                         r"\['franka_libero', 'aloha'\], found 1 entries"):
        read_mixture_metadata(root, features)
    features[EMBODIMENT_COLUMN][CAMERAS_KEY] = [[CAM0, CAM1], ["observation.images.top"]]
    with pytest.raises(ValueError, match=r"embodiment 'aloha': expected a non-empty list among the dataset's cameras "
                                         r"\['observation.images.cam0', 'observation.images.cam1'\], found "
                                         r"\['observation.images.top'\]"):
        read_mixture_metadata(root, features)


@pytest.mark.subprocess
def test_an_edited_copy_keeps_the_cameras_per_embodiment(built, tmp_path):
    root, _ = built
    out = tmp_path / "aloha_only"
    edit_dataset(["--repo_id=local/cams", f"--root={root}", "--new_repo_id=local/aloha_only", f"--new_root={out}",
                  "--operation.type=delete_episodes", "--operation.episode_indices=[0, 1]"])  # LIBERO's
    features = json.loads((out / "meta" / "info.json").read_text())["features"]
    assert read_mixture_metadata(out, features)["embodiment_cameras"] == [[CAM0, CAM1], [CAM0]]


@pytest.mark.subprocess
def test_stock_lerobot_train_pretrains_on_the_two_and_one_camera_mixture(built, tiny_vlm, tmp_path):
    root, _ = built
    out = tmp_path / "pretrain"
    log = run(train_command(tiny_vlm, root, out, "--policy.heads=[oft,pi]", *TINY_HEAD_FLAGS, repo_id="local/cams",
                            steps=3, batch_size=4))
    assert ("cameras per embodiment (from the dataset; a prompt holds only its robot's): franka_libero: "
            "['observation.images.cam0', 'observation.images.cam1'], aloha: ['observation.images.cam0']") in log
    assert "loss_oft:" in log and "loss_pi:" in log
    assert "nan" not in log.split("step:3")[-1].split("\n")[0]
    config = json.loads((out / "checkpoints" / "last" / "pretrained_model" / "config.json").read_text())
    assert config["mixture_cameras"] == [[CAM0, CAM1], [CAM0]]

    # fine-tuning ALOHA alone from that checkpoint (native dims): the policy reads ALOHA's one camera, as in pre-training
    tuned = tmp_path / "finetune_aloha"
    log = run([str(BIN / "lerobot-train"), f"--policy.path={out / 'checkpoints' / 'last' / 'pretrained_model'}",
               '--policy.heads=["oft"]', "--policy.reset_heads=true", "--dataset.repo_id=local/aloha",
               f"--dataset.root={root.parent / 'aloha'}", '--rename_map={"observation.images.top": "observation.images.cam0"}',
               f"--output_dir={tuned}", "--policy.push_to_hub=false", "--policy.device=cpu", "--steps=2", "--save_freq=2",
               "--batch_size=2", "--num_workers=0", "--wandb.enable=false"])
    assert (f"cameras ['{CAM1}'] dropped: 'aloha' had only ['{CAM0}'] in the checkpoint's mixture, which the policy "
            "now reads") in log
    config = json.loads((tuned / "checkpoints" / "last" / "pretrained_model" / "config.json").read_text())
    assert [k for k, f in config["input_features"].items() if f["type"] == "VISUAL"] == [CAM0]
    assert config["embodiment"] == "aloha" and config["mixture_cameras"] is None
    assert config["action_layout"] is False and config["embodiment_spec"] is None  # ALOHA's 14 native dims


# ---- policy ----------------------------------------------------------------------------------------------------

IMAGE, IMAGE2 = CAMERAS  # the factories' LIBERO-like policy cameras
TABLE = [get_embodiment("franka_libero").spec(), get_embodiment("aloha").spec()]


def mixture_policy(tiny_vlm, acting: str | None = None):
    """A 2-embodiment mixture policy: franka_libero has both cameras, aloha only IMAGE. Training on
    the mixture's 20-dim actions, or acting as `acting` (its native actions)."""
    torch.manual_seed(0)
    dim = 20 if acting is None else get_embodiment(acting).action_dim
    config = make_config(tiny_vlm, mixture_embodiments=TABLE, mixture_cameras=[[IMAGE, IMAGE2], [IMAGE]],
                         embodiment=acting or "franka", dataset_fps=20.0, heads=["oft"])
    config.output_features["action"] = type(config.output_features["action"])(config.output_features["action"].type, (dim,))
    policy = VLActPolicy(config).eval()
    stats = {**make_stats(), "action": {"mean": torch.zeros(dim), "std": torch.ones(dim)}}
    return policy, make_vlact_pre_post_processors(config, stats)[0]


def mixed_batch(embodiments: list[int], seed: int = 0) -> dict:
    raw = make_batch(batch_size=len(embodiments), seed=seed)
    raw["action"] = torch.randn(len(embodiments), 4, 20, generator=torch.Generator().manual_seed(seed))
    raw["observation.vlact_embodiment"] = torch.tensor([[float(e)] for e in embodiments])
    raw["observation.vlact_sample_weight"] = torch.ones(len(embodiments), 1)
    return raw


def rows(raw: dict, keep: list[int]) -> dict:
    """The samples `keep` of a raw batch, as a batch of their own."""
    return {k: [v[i] for i in keep] if isinstance(v, list) else v[keep] for k, v in raw.items()}


def recorded_passes(policy, batch) -> list[dict]:
    """Each VLM pass of one policy.forward: its input ids, the number of images and z."""
    passes, run_vlm = [], policy.backbone.run

    def recording(input_ids, mask, images, *args, **kwargs):
        z = run_vlm(input_ids, mask, images, *args, **kwargs)
        passes.append({"ids": input_ids, "mask": mask, "images": images.shape[0], "z": z})
        return z

    policy.backbone.run = recording
    try:
        with torch.no_grad():
            policy.forward(batch)
    finally:
        del policy.backbone.run
    return passes


def image_runs(row: list[int], pad: int) -> list[int]:
    """The lengths of the runs of `pad` in `row`."""
    runs, length = [], 0
    for token in [*row, None]:
        if token == pad:
            length += 1
        elif length:
            runs.append(length)
            length = 0
    return runs


def test_each_sample_holds_its_own_robots_images_in_one_backbone_pass(tiny_vlm):
    policy, pre = mixture_policy(tiny_vlm)
    pad = policy.backbone.vlm.config.image_token_id
    raw = mixed_batch([0, 1])
    mixed = recorded_passes(policy, pre(raw))
    assert len(mixed) == 1 and mixed[0]["images"] == 3  # 2 LIBERO views + 1 ALOHA view
    # 64 x 64 images, 16-pixel patches merged 2 x 2: (64 / 32)^2 = 4 tokens per image
    assert image_runs(mixed[0]["ids"][0].tolist(), pad) == [4, 4]
    assert image_runs(mixed[0]["ids"][1].tolist(), pad) == [4]
    alone = recorded_passes(policy, pre(rows(raw, [0])))  # the same LIBERO sample alone
    assert len(alone) == 1 and alone[0]["images"] == 2
    length = alone[0]["z"].shape[1]
    assert torch.equal(mixed[0]["ids"][0, -length:], alone[0]["ids"][0])
    torch.testing.assert_close(mixed[0]["z"][0, -length:], alone[0]["z"][0], atol=1e-5, rtol=1e-4)


def test_the_absent_cameras_placeholder_never_reaches_the_backbone(tiny_vlm):
    policy, pre = mixture_policy(tiny_vlm)
    raw = mixed_batch([0, 1])
    first = recorded_passes(policy, pre(raw))[0]
    raw[IMAGE2][1] = torch.rand(3, 48, 48, generator=torch.Generator().manual_seed(7))  # ALOHA's IMAGE2 column
    second = recorded_passes(policy, pre(raw))[0]
    assert torch.equal(first["z"], second["z"])
    only_aloha = recorded_passes(policy, pre(mixed_batch([1, 1])))[0]
    assert only_aloha["images"] == 2 and image_runs(only_aloha["ids"][0].tolist(), policy.backbone.vlm.config.image_token_id) == [4]


def test_a_mixture_policy_acting_as_aloha_reads_only_the_aloha_camera(tiny_vlm):
    policy, pre = mixture_policy(tiny_vlm, acting="aloha")
    obs = make_batch(batch_size=1, with_action=False)
    del obs[IMAGE2]
    passes, run_vlm = [], policy.backbone.run

    def counting(input_ids, mask, images, *args, **kwargs):
        passes.append(images.shape[0])
        return run_vlm(input_ids, mask, images, *args, **kwargs)

    policy.backbone.run = counting
    chunk = policy.predict_action_chunk(pre(obs))
    assert passes == [1] and tuple(chunk.shape) == (1, 4, 14)  # one image, aloha's 14 native dims
    franka, pre = mixture_policy(tiny_vlm, acting="franka_libero")
    with pytest.raises(KeyError, match=r"camera 'observation.images.image2': expected in the observation"):
        franka.predict_action_chunk(pre(obs))
