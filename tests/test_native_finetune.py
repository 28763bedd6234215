"""Issue 18 (3): fine-tuning a mixture checkpoint as the authors do. The README's command
(`--policy.path=<mixture checkpoint> --policy.heads='["oft"]' --policy.reset_heads=true`) trains a
fresh head on the robot's native action dims, normalised by LeRobot's normaliser with the dataset's
mean and std; `--policy.action_layout=true` keeps the 20-dim layout route. Runs are stock
lerobot-train in this process (tiny sizes, 2 steps)."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
from factories import make_batch, make_config, make_stats
from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.types import FeatureType, NormalizationMode, PolicyFeature
from lerobot.policies.factory import make_pre_post_processors
from lerobot.processor import NormalizerProcessorStep
from lerobot_vlact.testing.datasets_like import libero_like
from test_hub import train_in_process

from lerobot_vlact import VLActPolicy, make_vlact_pre_post_processors
from lerobot_vlact.embodiments import get_embodiment
from lerobot_vlact.policies.vlact.stage_policy import checkpoint_config

TABLE = [get_embodiment("franka_libero").spec(), get_embodiment("aloha").spec()]  # "panda" is franka_libero's alias


@pytest.fixture(scope="module")
def mixture_checkpoint(tiny_vlm, tmp_path_factory) -> Path:
    """A two-robot mixture policy (20-dim actions, OFT + PI) saved as a training run saves it: weights,
    config.json and both processors."""
    torch.manual_seed(0)
    config = make_config(tiny_vlm, heads=["oft", "pi"], mixture_embodiments=TABLE, embodiment="vlact_mixture",
                         dataset_fps=10.0, pi_width=32, pi_depth=2, pi_heads=4, pi_mlp_dim=64, pi_kv_heads=2, pi_head_dim=8,
                         freeze_llm_layers=0.5, push_to_hub=False, output_features={"action": PolicyFeature(FeatureType.ACTION, (20,))})
    policy = VLActPolicy(config)
    folder = tmp_path_factory.mktemp("mixture") / "pretrained_model"
    policy.save_pretrained(folder)
    pre, post = make_vlact_pre_post_processors(config, {"observation.state": make_stats()["observation.state"]})
    pre.save_pretrained(folder)
    post.save_pretrained(folder)
    return folder


@pytest.fixture(scope="module")
def libero(tmp_path_factory) -> Path:
    return libero_like(tmp_path_factory.mktemp("data") / "libero", tasks=("pick up the ketchup", "open the drawer"),
                       steps=12)


class Recorder(logging.Handler):
    def __init__(self):
        super().__init__(logging.INFO)
        self.lines: list[str] = []

    def emit(self, record):
        self.lines.append(record.getMessage())


def fine_tune(checkpoint: Path, data: Path, out: Path, monkeypatch, *extra: str) -> dict:
    """The README's fine-tuning command through lerobot-train in this process: the log of VLAct's
    loggers and the policy and processors as the run left them."""
    import lerobot.scripts.lerobot_train as lerobot_train

    built = {}

    def recorded(function, key):
        def call(*args, **kwargs):
            built[key] = function(*args, **kwargs)
            return built[key]
        return call

    monkeypatch.setattr(lerobot_train, "make_policy", recorded(lerobot_train.make_policy, "policy"))
    monkeypatch.setattr(lerobot_train, "make_pre_post_processors",
                        recorded(lerobot_train.make_pre_post_processors, "processors"))
    recorder, logger = Recorder(), logging.getLogger("lerobot_vlact")
    level = logger.level
    logger.addHandler(recorder)
    logger.setLevel(logging.INFO)
    try:
        train_in_process([f"--policy.path={checkpoint}", '--policy.heads=["oft"]', "--policy.reset_heads=true",
                          "--policy.push_to_hub=false", "--policy.device=cpu", "--dataset.repo_id=local/libero",
                          f"--dataset.root={data}", f"--output_dir={out}", "--steps=2", "--save_freq=2",
                          "--batch_size=2", "--num_workers=0", "--log_freq=1", "--wandb.enable=false", *extra],
                         monkeypatch)
    finally:
        logger.removeHandler(recorder)
        logger.setLevel(level)
    return {"log": "\n".join(recorder.lines), "policy": built["policy"], "processors": built["processors"],
            "saved": out / "checkpoints" / "last" / "pretrained_model"}


def parquet_actions(root: Path) -> np.ndarray:
    """Every frame's action, read from the dataset's own parquet files (not from LeRobot's stats)."""
    frames = pd.concat([pd.read_parquet(path) for path in sorted((root / "data").rglob("*.parquet"))])
    return np.stack(frames["action"].to_numpy()).astype(np.float64)


def normaliser(pipeline) -> NormalizerProcessorStep:
    return next(step for step in pipeline.steps if isinstance(step, NormalizerProcessorStep))


def observation(seed: int = 0) -> dict:
    raw = make_batch(batch_size=1, seed=seed, with_action=False)
    raw["task"] = ["pick up the ketchup"]
    return raw


# ---- what a checkpoint hands ---------------------------------------------------------------------
def test_a_mixture_checkpoint_hands_native_actions_and_still_evaluates_in_the_layout(mixture_checkpoint):
    stored = json.loads((mixture_checkpoint / "config.json").read_text())
    assert stored["action_layout"] is False and stored["normalization_mapping"]["ACTION"] == "MEAN_STD"
    assert stored["embodiment"] is None and [e["name"] for e in stored["mixture_embodiments"]] == ["franka_libero", "aloha"]
    assert {k: stored["trained_with"][k] for k in ("action_layout", "action_normalisation", "action_dim")} == {
        "action_layout": True, "action_normalisation": "IDENTITY", "action_dim": 20}
    # Loaded for evaluation (no dataset): still the mixture policy, every trained head kept.
    restored = VLActPolicy.from_pretrained(mixture_checkpoint)
    assert restored.config.action_mode == "mixture"
    assert restored.config.normalization_mapping["ACTION"] is NormalizationMode.IDENTITY
    assert restored.load_report["dropped"] == [] and restored.load_report["initialised"] == []
    assert restored.heads["oft"].mlp[-1].out_features == 20 and list(restored.heads) == ["oft", "pi"]


def test_loading_a_mixture_checkpoint_with_a_native_config_for_evaluation_never_drops_its_heads(mixture_checkpoint):
    config = PreTrainedConfig.from_pretrained(mixture_checkpoint)
    config.mixture_embodiments = None  # as if the config said native 7-dim actions
    config.output_features = {"action": PolicyFeature(FeatureType.ACTION, (7,))}
    with pytest.raises(RuntimeError, match=r"--policy.reset_heads=true.*heads\.oft\.mlp\.6\.weight: checkpoint "
                                           r"\(20, 64\), policy \(7, 64\)"):
        VLActPolicy.from_pretrained(mixture_checkpoint, config=config)


def test_a_single_robot_layout_checkpoint_hands_its_layout_unchanged(tiny_vlm):
    config = make_config(tiny_vlm, action_layout=True, embodiment="panda", dataset_fps=10.0)
    saved = checkpoint_config(config)
    assert saved.action_layout is True and saved.embodiment == "panda" and saved.embodiment_spec["name"] == "franka_libero"
    assert saved.normalization_mapping["ACTION"] is NormalizationMode.IDENTITY
    assert saved.trained_with["action_dim"] == 20 and saved.trained_with["action_layout"] is True


def test_a_training_run_that_leaves_the_layout_starts_fresh_heads_by_itself(mixture_checkpoint, libero, caplog):
    """Same head set, no --policy.reset_heads: the 20-wide layout heads cannot predict 7 native dims."""
    from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata
    from lerobot.policies.factory import make_policy
    from safetensors.torch import load_file

    config = PreTrainedConfig.from_pretrained(mixture_checkpoint)  # its own heads, no --policy.reset_heads
    config.pretrained_path = mixture_checkpoint
    with caplog.at_level(logging.INFO, logger="lerobot_vlact"):
        policy = make_policy(config, ds_meta=LeRobotDatasetMetadata("local/libero", root=libero))
    assert ("heads: the checkpoint's predict the 20-dim layout, this run's 7 native action dims: they start fresh"
            in caplog.text)
    assert policy.heads["oft"].mlp[-1].out_features == 7 and policy.heads["pi"].action_out.out_features == 7
    saved = load_file(str(mixture_checkpoint / "model.safetensors"))
    assert policy.load_report["dropped"] == sorted(k for k in saved if k.startswith("heads."))
    assert all(torch.equal(policy.state_dict()[k], v) for k, v in saved.items() if k.startswith("backbone."))


# ---- the README's command ------------------------------------------------------------------------
def test_the_readme_fine_tune_trains_a_native_head_normalised_with_the_datasets_mean_and_std(
        mixture_checkpoint, libero, tmp_path, monkeypatch):
    run = fine_tune(mixture_checkpoint, libero, tmp_path / "tuned", monkeypatch)
    for said in ("action_layout: True in the checkpoint's run -> False (the fine-tuning default: the dataset's own "
                 "action dims; set --policy.action_layout to change)",
                 "normalization_mapping['ACTION']: 'IDENTITY' in the checkpoint's run -> 'MEAN_STD' (LeRobot's "
                 "normaliser with the dataset's statistics; set --policy.normalization_mapping to change)",
                 "heads: the checkpoint's predict the 20-dim layout, this run's 7 native action dims: they start fresh",
                 "freeze_llm_layers: 0.5 in the checkpoint's run -> 0.0 (the fine-tuning default",
                 "prompt robot name 'panda' -> 'franka_libero' (the checkpoint's embodiment table"):
        assert said in run["log"], said

    tuned = VLActPolicy.from_pretrained(run["saved"])
    assert tuned.layout.mode == "native" and tuned.layout.names == ["franka_libero"]  # the prompt's robot
    assert list(tuned.heads) == ["oft"] and tuned.heads["oft"].mlp[-1].out_features == 7
    stored = json.loads((run["saved"] / "config.json").read_text())
    assert stored["action_layout"] is False and stored["normalization_mapping"]["ACTION"] == "MEAN_STD"
    assert stored["mixture_embodiments"] is None and stored["embodiment_spec"] is None

    # The saved preprocessor normalises actions with the mean and std of the dataset's own frames.
    pre, post = make_pre_post_processors(tuned.config, pretrained_path=str(run["saved"]))
    actions = parquet_actions(libero)
    mean, std = actions.mean(axis=0), actions.std(axis=0)
    assert actions.shape == (24, 7) and std.min() > 0
    step = normaliser(pre)
    assert step.norm_map[FeatureType.ACTION] is NormalizationMode.MEAN_STD
    np.testing.assert_allclose(step._tensor_stats["action"]["mean"].numpy(), mean, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(step._tensor_stats["action"]["std"].numpy(), std, rtol=1e-5, atol=1e-6)
    two_spreads_up = torch.tensor(mean + 2 * std, dtype=torch.float32)[None, None]  # (a - mean) / std = 2
    batch = {**observation(), "action": two_spreads_up}
    assert torch.allclose(pre(batch)["action"], torch.full((1, 1, 7), 2.0), atol=1e-4)
    assert torch.allclose(post(torch.full((1, 7), 2.0)), two_spreads_up[0], atol=1e-5)  # and back

    # The checkpoint acts exactly as the policy that wrote it (both with their own processors).
    trained, (run_pre, run_post) = run["policy"].eval(), run["processors"]
    trained.reset()
    tuned.eval()
    assert torch.equal(run_post(trained.select_action(run_pre(observation(1)))),
                       post(tuned.select_action(pre(observation(1)))))


def test_with_action_layout_the_fine_tune_keeps_the_20_dim_layout(mixture_checkpoint, libero, tmp_path, monkeypatch):
    run = fine_tune(mixture_checkpoint, libero, tmp_path / "layout", monkeypatch, "--policy.action_layout=true")
    assert "acting embodiment 'panda' -> 'franka_libero' (from the checkpoint's embodiment table)" in run["log"]
    assert not any(said in run["log"] for said in ("action_layout:", "normalization_mapping", "heads: the checkpoint's"))
    tuned = VLActPolicy.from_pretrained(run["saved"])
    assert tuned.layout.mode == "robot" and tuned.layout.acting.name == "franka_libero"
    assert tuned.config.embodiment == "panda" and tuned.heads["oft"].mlp[-1].out_features == 20
    assert tuned.config.normalization_mapping["ACTION"] is NormalizationMode.IDENTITY
    pre, post = make_pre_post_processors(tuned.config, pretrained_path=str(run["saved"]))
    assert normaliser(pre).norm_map[FeatureType.ACTION] is NormalizationMode.IDENTITY
    tuned.eval()
    action = post(tuned.select_action(pre(observation())))
    assert action.shape == (1, 7) and torch.isfinite(action).all()
