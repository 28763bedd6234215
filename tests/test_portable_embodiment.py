"""Issue 19: a checkpoint carries its embodiment's spec (no file needed), the acting robot is looked
up in the checkpoint's own table first, and common flags answer as a user expects
(`use_amp`, `chunk_size` alone, an embodiment file without `action_layout`)."""

from __future__ import annotations

import json
import logging
import shutil
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch
from lerobot_vlact.testing.datasets_like import libero_like
from factories import BIN, TINY_HEAD_FLAGS, make_batch, make_config, run

from lerobot_vlact import VLActConfig
from lerobot_vlact.embodiments import find_embodiment, get_embodiment
from lerobot_vlact.policies.vlact.action_layout import ActionLayout
from lerobot_vlact.policies.vlact.config_errors import VLActConfigError
from lerobot_vlact.policies.vlact.training_start import adopt_dataset

SO100 = Path(__file__).resolve().parents[1] / "configs" / "embodiments" / "so100_joints.yaml"
# A 7-dim LIBERO-like robot under its own name (a user's file: not a built-in).
MY_PANDA = """name: my_panda
slots: [12, 13, 14, 15, 16, 17, 18]
kinds: [eef, eef, eef, eef, eef, eef, gripper]
units: [0.0125, 0.0125, 0.0125, 0.12, 0.12, 0.12, 1.0]
gripper_range: [-1.0, 1.0]
aliases: [my_arm]
"""


def so100_mixture_table() -> list[dict]:
    """A mixture checkpoint's table: franka_libero and the SO-100 file's embodiment (aliases so100,
    so100_follower), which no built-in declares."""
    return [get_embodiment("franka_libero").spec(), get_embodiment(str(SO100)).spec()]


# ---- one name lookup ----------------------------------------------------------------------------
def test_one_lookup_matches_names_and_aliases_case_insensitively():
    table = [get_embodiment("agilex"), get_embodiment(str(SO100))]
    assert find_embodiment(table, "SO100_Follower") == 1 and find_embodiment(table, "aloha-agilex") == 0
    assert find_embodiment(table, "ur5") is None
    assert get_embodiment("Panda").name == "franka_libero"
    assert get_embodiment("so100", known=table[1:]).name == "so100_joints"  # the checkpoint's table first


# ---- the acting robot from the checkpoint's own table -------------------------------------------
def finetune_meta(robot_type: str) -> SimpleNamespace:
    """A single-robot dataset's metadata as LeRobot hands it to the policy (6-dim SO-100 actions)."""
    return SimpleNamespace(root=None, features={}, robot_type=robot_type, fps=30)


def mixture_checkpoint_config(tiny_vlm: str):
    """A mixture checkpoint's config.json as a `--policy.path` run reads it (embodiment None, layout on)."""
    from lerobot.configs.types import FeatureType, PolicyFeature

    config = make_config(tiny_vlm, embodiment=None, action_layout=True, mixture_embodiments=so100_mixture_table(),
                         dataset_fps=20.0)
    config.output_features["action"] = PolicyFeature(FeatureType.ACTION, (6,))
    return config


def test_a_mixture_checkpoint_fine_tunes_on_a_robot_named_only_by_its_table(tiny_vlm):
    config = mixture_checkpoint_config(tiny_vlm)
    changes = adopt_dataset(config, finetune_meta("so100_follower"))
    assert config.mixture_embodiments is None and config.embodiment == "so100_follower"
    assert config.embodiment_spec["name"] == "so100_joints" and config.embodiment_spec["slots"] == [0, 1, 2, 3, 4, 18]
    assert "acting embodiment 'so100_follower' -> 'so100_joints' (from the checkpoint's embodiment table)" in changes
    layout = ActionLayout(config)
    assert layout.mode == "robot" and layout.acting.name == "so100_joints"
    assert [layout.names[i] for i in layout.sample_embodiments({}, 2)] == ["so100_joints", "so100_joints"]
    native = torch.tensor([[[90.0, 0.0, -45.0, 180.0, 30.0, 100.0]]])  # degrees, gripper fully open
    layout_actions = layout.to_layout(native)
    assert torch.allclose(layout_actions[0, 0, [0, 2, 18]], torch.tensor([1.5707963, -0.7853982, 0.0]))


def test_a_robot_in_neither_the_table_nor_the_built_ins_names_the_checkpoints_embodiments(tiny_vlm):
    config = mixture_checkpoint_config(tiny_vlm)
    with pytest.raises(ValueError) as error:
        adopt_dataset(config, finetune_meta("ur5"))
    message = str(error.value)
    assert "unknown embodiment 'ur5'" in message and "--policy.embodiment" in message
    assert "the checkpoint's embodiments ['franka_libero', 'panda', 'libero', 'so100_joints', 'so100', 'so100_follower']" in message


# ---- an embodiment file -------------------------------------------------------------------------
def test_an_embodiment_file_turns_the_layout_on_and_the_prompt_holds_its_name(tiny_vlm, tmp_path):
    path = tmp_path / "my_panda.yaml"
    path.write_text(MY_PANDA)
    config = make_config(tiny_vlm, embodiment=str(path))
    assert config.action_layout is True and config.embodiment == "my_panda"
    assert config.embodiment_spec["slots"] == [12, 13, 14, 15, 16, 17, 18] and config.embodiment_spec["aliases"] == ["my_arm"]
    changes = adopt_dataset(config, SimpleNamespace(root=None, features={}, robot_type="panda", fps=10))
    said = [line for line in changes if "my_panda.yaml" in line]
    assert len(said) == 1 and f"--policy.embodiment={path}: embodiment 'my_panda' read from the file" in said[0]
    assert "layout is on" in said[0] and config.embodiment == "my_panda"  # the dataset's robot_type does not rename it
    layout = ActionLayout(config)
    assert layout.mode == "robot" and [layout.names[i] for i in layout.sample_embodiments({}, 1)] == ["my_panda"]


def test_a_built_in_name_without_the_layout_stays_native():
    config = VLActConfig(embodiment="panda", device="cpu")  # a native checkpoint's config.json (robot_type)
    assert config.action_layout is False and config.embodiment == "panda" and config.embodiment_spec is None


def test_a_missing_embodiment_file_is_named_at_config_time(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"--policy.embodiment: embodiment file .*gone.yaml does not exist"):
        VLActConfig(embodiment=str(tmp_path / "gone.yaml"), device="cpu")


def test_an_old_layout_config_with_a_built_in_name_and_no_spec_loads():
    config = VLActConfig(embodiment="franka_libero", action_layout=True, device="cpu")
    assert config.embodiment_spec["name"] == "franka_libero" and config.embodiment_spec["units"][0] == 0.0125


# ---- flags --------------------------------------------------------------------------------------
def test_chunk_size_alone_sets_n_action_steps():
    assert VLActConfig(chunk_size=4, device="cpu").n_action_steps == 4
    assert VLActConfig(chunk_size=8, n_action_steps=3, device="cpu").n_action_steps == 3
    with pytest.raises(VLActConfigError, match=r"--policy.n_action_steps: expected between 1 and chunk_size=4, found 5"):
        VLActConfig(chunk_size=4, n_action_steps=5, device="cpu")


def test_an_old_config_json_with_explicit_chunk_numbers_loads_unchanged(tiny_vlm, tmp_path):
    from lerobot.configs.policies import PreTrainedConfig

    make_config(tiny_vlm, chunk_size=50, n_action_steps=50)._save_pretrained(tmp_path)
    stored = json.loads((tmp_path / "config.json").read_text())
    assert stored["chunk_size"] == 50 and stored["n_action_steps"] == 50
    stored["n_action_steps"] = 20  # an older checkpoint executing fewer than it predicts
    (tmp_path / "config.json").write_text(json.dumps(stored))
    loaded = PreTrainedConfig.from_pretrained(tmp_path)
    assert (loaded.chunk_size, loaded.n_action_steps) == (50, 20)


def test_use_amp_is_named_with_the_dtype_flag(tiny_vlm, caplog):
    from lerobot_vlact import VLActPolicy

    with caplog.at_level(logging.WARNING):
        VLActPolicy(make_config(tiny_vlm, use_amp=True))
    said = [r.getMessage() for r in caplog.records if "--policy.use_amp=true" in r.getMessage()]
    assert len(said) == 1 and "--policy.dtype" in said[0] and "'float32'" in said[0]


# ---- a portable checkpoint (stock lerobot-train) ------------------------------------------------
TINY = ["--policy.dtype=float32", "--policy.device=cpu", "--policy.oft_hidden_dim=64", *TINY_HEAD_FLAGS,
        "--policy.image_size=[32,32]", "--batch_size=2", "--num_workers=0", "--log_freq=1", "--wandb.enable=false",
        "--policy.push_to_hub=false"]


def chunk_of(model_dir: Path):
    """The restored policy and its chunk for one fixed observation (seeded batch)."""
    from lerobot.policies.factory import make_pre_post_processors

    from lerobot_vlact import VLActPolicy

    policy = VLActPolicy.from_pretrained(model_dir).eval()
    pre, _ = make_pre_post_processors(policy.config, pretrained_path=str(model_dir))
    with torch.no_grad():
        return policy.predict_action_chunk(pre(make_batch(batch_size=1, with_action=False))), policy


@pytest.mark.subprocess
@pytest.mark.slow
def test_a_checkpoint_trained_with_an_embodiment_file_needs_it_no_more(tiny_vlm, tmp_path, monkeypatch):
    data = libero_like(tmp_path / "libero", tasks=("put the alphabet soup in the basket",))
    work = tmp_path / "work"
    work.mkdir()
    (work / "my_panda.yaml").write_text(MY_PANDA)
    log = run([str(BIN / "lerobot-train"), "--policy.type=vlact", f"--policy.vlm_name_or_path={tiny_vlm}",
               "--policy.embodiment=my_panda.yaml", "--policy.chunk_size=4", "--dataset.repo_id=local/libero",
               f"--dataset.root={data}", f"--output_dir={tmp_path / 'run'}", "--steps=2", "--save_freq=2", *TINY],
              cwd=work)  # relative path, no --policy.action_layout: the file turns the layout on
    assert "--policy.embodiment=my_panda.yaml: embodiment 'my_panda' read from the file" in log
    model = tmp_path / "run" / "checkpoints" / "last" / "pretrained_model"
    stored = json.loads((model / "config.json").read_text())
    assert stored["embodiment"] == "my_panda" and stored["action_layout"] is True and stored["n_action_steps"] == 4
    assert stored["embodiment_spec"]["slots"] == [12, 13, 14, 15, 16, 17, 18]
    monkeypatch.chdir(work)
    before, policy = chunk_of(model)
    assert before.shape == (1, 4, 7) and [policy.layout.names[i] for i in policy.layout.sample_embodiments({}, 1)] == ["my_panda"]

    (work / "my_panda.yaml").unlink()
    shutil.move(str(tmp_path / "run"), str(tmp_path / "elsewhere"))
    moved = tmp_path / "elsewhere" / "checkpoints" / "last" / "pretrained_model"
    monkeypatch.chdir(tmp_path)  # another working directory
    after, policy = chunk_of(moved)
    assert policy.layout.acting.name == "my_panda" and policy.layout.acting.units[0] == 0.0125
    assert torch.equal(before, after)  # OFT is deterministic: the same actions


@pytest.mark.subprocess
@pytest.mark.slow
def test_use_amp_is_named_in_the_training_log(tiny_vlm, tmp_path):
    data = libero_like(tmp_path / "libero", tasks=("pick up the ketchup",))
    log = run([str(BIN / "lerobot-train"), "--policy.type=vlact", f"--policy.vlm_name_or_path={tiny_vlm}",
               "--policy.use_amp=true", "--policy.chunk_size=4", "--dataset.repo_id=local/libero",
               f"--dataset.root={data}", f"--output_dir={tmp_path / 'run'}", "--steps=1", "--save_freq=1", *TINY])
    assert "--policy.use_amp=true has no effect on VLAct: its precision is --policy.dtype (now 'float32'" in log


def so100_like(root: Path, robot_type: str, seed: int) -> Path:
    """A LeRobot SO-100 recording's conventions: 6 dims, joints in degrees, gripper 100 open .. 0 closed."""
    import numpy as np
    from lerobot_vlact.testing.datasets_like import write_dataset

    t = np.linspace(0, 1, 30)[:, None]
    actions = np.zeros((30, 6))
    actions[:, :5] = 10 * np.sin(2 * np.pi * t + np.arange(5)) + 20
    actions[:, 5] = np.where(t[:, 0] < 0.8, 100.0, 0.0)
    return write_dataset(root, cameras=["observation.images.front", "observation.images.wrist"], size=(32, 32), fps=30,
                         robot_type=robot_type, episodes=[(actions, "pick up the cube")], state_dim=6, video=False,
                         seed=seed)


@pytest.mark.subprocess
@pytest.mark.slow
def test_stock_fine_tuning_of_a_mixture_checkpoint_on_a_robot_its_table_names(tiny_vlm, tmp_path):
    from lerobot_vlact.data.mixture.cli import build_mixture

    cams = {"observation.images.front": "observation.images.cam0", "observation.images.wrist": "observation.images.cam1"}
    build_mixture({"repo_id": "local/mix", "root": str(tmp_path / "mix"), "image_size": [32, 32], "chunk_size": 4,
                   "cameras": list(cams.values()),
                   "sources": [{"root": str(so100_like(tmp_path / "a", "so100", 0)), "embodiment": str(SO100),
                                "weight": 1, "cameras": cams}]})
    run([str(BIN / "lerobot-train"), "--policy.type=vlact", f"--policy.vlm_name_or_path={tiny_vlm}",
         "--policy.chunk_size=4", "--dataset.repo_id=local/mix", f"--dataset.root={tmp_path / 'mix'}",
         f"--output_dir={tmp_path / 'pre'}", "--steps=2", "--save_freq=2", *TINY])
    model = tmp_path / "pre" / "checkpoints" / "last" / "pretrained_model"
    rename = '--rename_map={"observation.images.front": "observation.images.cam0", "observation.images.wrist": "observation.images.cam1"}'
    log = run([str(BIN / "lerobot-train"), f"--policy.path={model}", "--policy.action_layout=true", "--dataset.repo_id=local/so100",
               f"--dataset.root={so100_like(tmp_path / 'b', 'so100_follower', 1)}", rename,
               f"--output_dir={tmp_path / 'tuned'}", "--steps=2", "--save_freq=2", *TINY])
    assert "acting embodiment 'so100_follower' -> 'so100_joints' (from the checkpoint's embodiment table)" in log
    stored = json.loads((tmp_path / "tuned" / "checkpoints" / "last" / "pretrained_model" / "config.json").read_text())
    assert stored["embodiment"] == "so100_follower" and stored["embodiment_spec"]["name"] == "so100_joints"
    assert stored["mixture_embodiments"] is None and stored["embodiment_spec"]["gripper_range"] == [100.0, 0.0]
