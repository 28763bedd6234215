"""The card LeRobot pushes (`generate_model_card`) for a two-robot mixture run and for a LoRA run:
the names the prompts carry, the embodiment loss and mixture weights, the adapter, the backbone."""

from __future__ import annotations

import json
from pathlib import Path

from lerobot_vlact.testing.datasets_like import agilex_like, libero_like
from factories import TINY_HEAD_FLAGS, grant_hub_access
from huggingface_hub import HfApi, ModelCard
from lerobot.configs.policies import PreTrainedConfig
from test_hub import CapturedHub, train_in_process
from test_mixture import spec

from lerobot_vlact.data.mixture.cli import build_mixture
from lerobot_vlact.policies.vlact.model_card import hub_base_model

TINY = ["--policy.dtype=float32", "--policy.device=cpu", "--policy.chunk_size=4", "--policy.n_action_steps=4",
        "--policy.oft_hidden_dim=64", "--policy.image_size=[32,32]", *TINY_HEAD_FLAGS,
        "--batch_size=2", "--num_workers=0", "--wandb.enable=false"]


def pushed_with(args: list[str], repo: str, tmp_path: Path, monkeypatch) -> Path:
    """lerobot-train in this process with the Hub's network calls replaced; the pushed folder."""
    hub = CapturedHub(tmp_path / "hub")
    grant_hub_access(monkeypatch)
    monkeypatch.setattr(HfApi, "create_repo", lambda api, repo_id, **kw: hub.create_repo(api, repo_id, **kw))
    monkeypatch.setattr(HfApi, "upload_folder", lambda api, **kw: hub.upload_folder(api, **kw))
    train_in_process([*args, "--policy.push_to_hub=true", f"--policy.repo_id={repo}"], monkeypatch)
    return tmp_path / "hub" / repo


def test_the_card_of_a_two_robot_mixture_names_the_prompts_and_the_weights(tiny_vlm, tmp_path, monkeypatch):
    sources = libero_like(tmp_path / "libero"), agilex_like(tmp_path / "agilex")
    root = tmp_path / "mixture"
    build_mixture(spec(sources, root))  # weights: local/libero 2.0, local/agilex 1.0
    pushed = pushed_with([
        "--policy.type=vlact", f"--policy.vlm_name_or_path={tiny_vlm}", *TINY,
        "--policy.embodiment_loss_weights={franka_libero: 8.0, agilex: 1.0}",
        "--dataset.repo_id=local/mixture", f"--dataset.root={root}", f"--output_dir={tmp_path / 'run'}",
        "--steps=1", "--save_freq=1",
    ], "me/vlact-mix", tmp_path, monkeypatch)
    card = ModelCard.load(pushed / "README.md")
    config = json.loads((pushed / "config.json").read_text())
    train_config = json.loads((pushed / "train_config.json").read_text())

    # The run's config, and the card, name what the prompts carry (not the dataset's robot_type `vlact_mixture`).
    assert [e["name"] for e in config["mixture_embodiments"]] == ["franka_libero", "agilex"]
    assert "embodiment in the prompt: each sample's own: `franka_libero`, `agilex`" in card.text
    assert "vlact_mixture" not in card.text
    assert train_config["policy"]["embodiment_loss_weights"] == {"franka_libero": 8.0, "agilex": 1.0}
    assert "| franka_libero | 7 |" in card.text and "| agilex | 14 |" in card.text
    assert [line.rsplit("|", 2)[-2].strip() for line in card.text.splitlines()
            if line.startswith(("| franka_libero | 7 |", "| agilex | 14 |"))] == ["8", "1"]
    assert config["mixture_sources"] == [{"name": "local/libero", "embodiment": "franka_libero", "weight": 2.0},
                                         {"name": "local/agilex", "embodiment": "agilex", "weight": 1.0}]
    assert "| local/libero | franka_libero | 2 |" in card.text and "| local/agilex | agilex | 1 |" in card.text
    assert PreTrainedConfig.from_pretrained(pushed).mixture_sources == config["mixture_sources"]  # reloads
    # A local backbone is said in the text, by its folder's name only, never given as `base_model` (the Hub reads
    # that as a repo id).
    assert card.data.base_model is None
    assert f"backbone: local folder `<local>/{Path(tiny_vlm).name}` (not on the Hub)" in card.text


def test_the_card_of_a_lora_run_is_ours_with_the_adapter(tiny_vlm, tmp_path, monkeypatch):
    data = libero_like(tmp_path / "libero")
    common = [*TINY, "--dataset.repo_id=local/libero", f"--dataset.root={data}", "--steps=1", "--save_freq=1"]
    train_in_process(["--policy.type=vlact", f"--policy.vlm_name_or_path={tiny_vlm}", "--policy.push_to_hub=false",
                      "--policy.action_layout=true", "--policy.embodiment=panda", *common,
                      f"--output_dir={tmp_path / 'base'}"], monkeypatch)
    base = tmp_path / "base" / "checkpoints" / "last" / "pretrained_model"
    out = tmp_path / "lora"
    pushed = pushed_with([f"--policy.path={base}", "--policy.reset_heads=true", "--peft.method_type=LORA",
                          "--peft.r=4", "--peft.lora_alpha=16", *common, f"--output_dir={out}"],
                         "me/vlact-lora", tmp_path, monkeypatch)
    checkpoint = out / "checkpoints" / "last" / "pretrained_model"
    adapter = json.loads((checkpoint / "adapter_config.json").read_text())
    assert (adapter["r"], adapter["lora_alpha"], adapter["modules_to_save"]) == (4, 16, ["heads.oft"])
    for folder in (checkpoint, pushed):  # PEFT's save_pretrained wrote the checkpoint's README.md
        card = ModelCard.load(folder / "README.md")
        assert "# VLAct: me/vlact-lora" in card.text, folder
        assert "embodiment in the prompt: `franka_libero`" in card.text and "`panda`" not in card.text
        assert "policy ready for the `franka_libero` embodiment" in card.text
        assert "| franka_libero | 7 |" in card.text
        assert "- method: LORA, r 4, alpha 16" in card.text
        assert f"- target modules: `{adapter['target_modules']}`" in card.text
        assert "(modules_to_save): ['heads.oft']" in card.text
        assert f"base checkpoint `{base}`" in card.text
        assert card.data.library_name == "lerobot" and {"peft", "lora"} <= set(card.data.tags)
    assert "steps 1, batch size 2" in ModelCard.load(pushed / "README.md").text


def test_base_model_is_a_hub_id_only(tmp_path, monkeypatch):
    assert hub_base_model("Qwen/Qwen3-VL-4B-Instruct") == "Qwen/Qwen3-VL-4B-Instruct"
    assert hub_base_model("/nonexistent/models/qwen3-vl") is None  # a path the Hub cannot name
    (tmp_path / "Qwen" / "Qwen3-VL-4B-Instruct").mkdir(parents=True)
    monkeypatch.chdir(tmp_path)
    assert hub_base_model("Qwen/Qwen3-VL-4B-Instruct") is None  # a local folder of that name is local


def test_a_robot_from_an_embodiment_file_is_named_as_its_prompt_names_it(tiny_vlm, tmp_path):
    """`--policy.embodiment=<file>`: the card names the file's embodiment (the prompt's), not the path."""
    from factories import make_config
    from lerobot.configs.types import FeatureType, PolicyFeature

    from lerobot_vlact import VLActPolicy

    path = tmp_path / "my_robot.yaml"
    path.write_text("name: my_so100\nslots: [0, 1, 2, 3, 4, 18]\nkinds: [joint, joint, joint, joint, joint, gripper]\n"
                    "gripper_range: [100.0, 0.0]\n")
    config = make_config(tiny_vlm, action_layout=True, embodiment=str(path), dataset_fps=30.0,
                         embodiment_loss_weights={"my_so100": 2.5},
                         output_features={"action": PolicyFeature(FeatureType.ACTION, (6,))})
    card = VLActPolicy(config).generate_model_card("me/so100_data", "vlact", None, None).text
    assert "embodiment in the prompt: `my_so100`" in card and str(path) not in card
    assert "policy ready for the `my_so100` embodiment" in card
    assert "| my_so100 | 6 | 0 (left_joint_0), 1 (left_joint_1), 2 (left_joint_2), 3 (left_joint_3), " \
           "4 (left_joint_4), 18 (gripper) | [0, 1, 2, 3, 4] | 2.5 |" in card
