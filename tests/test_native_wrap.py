"""The wrap-aware loss in native fine-tuning (policies/vlact/native_joints.py): a robot with
absolute joints (ALOHA's 14 dims: 6 joints, gripper, 6 joints, gripper) fine-tunes with its joints
in radians, unnormalised, and the wrap term, as the authors fine-tune RoboTwin OFT."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from factories import TINY_HEADS, make_batch, make_config, make_stats
from lerobot.configs.types import FeatureType, NormalizationMode, PolicyFeature

from lerobot_vlact import VLActPolicy, make_vlact_pre_post_processors
from lerobot_vlact.policies.vlact.native_joints import adopt_native_joints

DEG = math.pi / 180
JOINTS = [*range(0, 6), *range(7, 13)]
GRIPPERS = [6, 13]
T = 4


def aloha_stats(mode: NormalizationMode) -> dict:
    """A dataset's action statistics in numpy, as LeRobot's metadata holds them: joint means around 0.5 rad."""
    rng = np.random.default_rng(0)
    return {"mean": rng.uniform(0.2, 0.8, 14).astype(np.float32), "std": rng.uniform(0.3, 0.9, 14).astype(np.float32),
            "min": np.full(14, -2.5, np.float32), "max": np.full(14, 2.0, np.float32)}


def native_aloha(tiny_vlm, mode=NormalizationMode.MEAN_STD, heads=("oft",), **overrides):
    """A native 14-dim run started on an "aloha" dataset (the fields a training start fills), its
    policy and preprocessor, and the log lines and statistics the start left."""
    config = make_config(tiny_vlm, embodiment="aloha", heads=list(heads), **{**TINY_HEADS, **overrides},
                         output_features={"action": PolicyFeature(FeatureType.ACTION, (14,))})
    config.normalization_mapping = {**config.normalization_mapping, "ACTION": mode}
    stats = {"action": aloha_stats(mode)}
    lines = adopt_native_joints(config, SimpleNamespace(stats=stats), [])
    torch.manual_seed(0)
    policy = VLActPolicy(config)
    pre, _ = make_vlact_pre_post_processors(config, {"observation.state": make_stats()["observation.state"],
                                                     "action": {k: torch.as_tensor(v) for k, v in stats["action"].items()}})
    return SimpleNamespace(config=config, policy=policy, pre=pre, lines=lines, stats=stats["action"])


def test_a_native_aloha_run_keeps_its_joints_in_radians_and_its_grippers_normalised(tiny_vlm):
    run = native_aloha(tiny_vlm)
    before = aloha_stats(NormalizationMode.MEAN_STD)
    assert run.config.native_joint_dims == JOINTS
    assert run.lines == [f"native joints {JOINTS} of 'aloha' trained in radians, unnormalised (the authors' "
                         "wrapped-radian joints), with the wrap-aware loss"]
    assert run.stats["mean"][JOINTS].tolist() == [0.0] * 12 and run.stats["std"][JOINTS].tolist() == [1.0] * 12
    assert run.stats["mean"].dtype == np.float32
    np.testing.assert_array_equal(run.stats["mean"][GRIPPERS], before["mean"][GRIPPERS])
    np.testing.assert_array_equal(run.stats["std"][GRIPPERS], before["std"][GRIPPERS])
    raw = make_batch()
    raw["action"] = torch.full((2, T, 14), 3.0)
    action = run.pre(raw)["action"]
    torch.testing.assert_close(action[..., JOINTS], torch.full((2, T, 12), 3.0))  # radians as recorded
    expected = (3.0 - before["mean"][GRIPPERS]) / (before["std"][GRIPPERS] + 1e-8)
    torch.testing.assert_close(action[0, 0, GRIPPERS], torch.tensor(expected, dtype=torch.float32))
    assert run.policy.layout.periodic_masks.tolist() == [[i in JOINTS for i in range(14)]]


def test_min_max_puts_the_joints_in_radians_too_and_units_convert_to_radians(tiny_vlm):
    config = make_config(tiny_vlm, embodiment="aloha", output_features={"action": PolicyFeature(FeatureType.ACTION, (14,))})
    config.normalization_mapping = {**config.normalization_mapping, "ACTION": NormalizationMode.MIN_MAX}
    stats = {"action": aloha_stats(NormalizationMode.MIN_MAX)}
    adopt_native_joints(config, SimpleNamespace(stats=stats), [])
    assert stats["action"]["min"][JOINTS].tolist() == [-1.0] * 12 and stats["action"]["max"][JOINTS].tolist() == [1.0] * 12
    assert stats["action"]["min"][6] == -2.5  # the gripper keeps the dataset's range


@pytest.mark.parametrize("name, lines", [("franka_libero", 14), ("koch", 14), ("aloha", 7)])
def test_no_wrap_term_without_a_known_robot_of_the_datasets_width(tiny_vlm, name, lines):
    """LIBERO's Franka has no joints; an unknown robot and a width the robot does not have say nothing
    about angles: the statistics stay as they are and no dim is periodic."""
    config = make_config(tiny_vlm, embodiment=name, output_features={"action": PolicyFeature(FeatureType.ACTION, (lines,))})
    stats = {"action": {"mean": np.zeros(lines, np.float32) + 0.5, "std": np.ones(lines, np.float32) * 2}}
    assert adopt_native_joints(config, SimpleNamespace(stats=stats), []) == []
    assert config.native_joint_dims is None and stats["action"]["mean"].tolist() == [0.5] * lines
    assert not VLActPolicy(config).layout.periodic_masks.any()


def test_wrap_loss_off_leaves_the_native_statistics_alone(tiny_vlm):
    run = native_aloha(tiny_vlm, wrap_loss=False)
    assert run.lines == [] and run.config.native_joint_dims is None
    np.testing.assert_array_equal(run.stats["mean"], aloha_stats(NormalizationMode.MEAN_STD)["mean"])


def joint_at_179(run, monkeypatch, target_deg=179.0, predicted_deg=-179.0):
    """A training step whose OFT predicts every element 0.1 off its target but joint 3 at
    `predicted_deg` against `target_deg`: (loss, info, d loss / d prediction)."""
    raw = make_batch()
    g = torch.Generator().manual_seed(4)
    raw["action"] = torch.rand(2, T, 14, generator=g)
    raw["action"][..., 3] = target_deg * DEG
    batch = run.pre(raw)
    prediction = (batch["action"] + 0.1).detach()
    prediction[..., 3] = predicted_deg * DEG
    prediction.requires_grad_(True)
    monkeypatch.setattr(type(run.policy.heads["oft"]), "forward", lambda self, z, inputs=None: prediction)
    run.policy.train()
    loss, info = run.policy.forward(batch)
    (grad,) = torch.autograd.grad(loss, prediction)
    return loss.item(), info, grad


def test_native_fine_tuning_logs_the_wrap_term_and_its_gradient_at_179_deg(tiny_vlm, monkeypatch):
    """Joint 3 at -179 deg against +179 deg: 2 deg the short way, 358 deg the long way. Without the
    wrap term the L1 pulls the prediction the long way (d/dpred = -1 per element). The wrap term's
    gradient is +1 per element (the short way) in every form; in the authors' (their blend
    0.5 |wrapped| + 0.5 |raw| in place of the L1 on the joint elements) the raw half's -0.5 cancels
    the wrapped half's +0.5 here, so the total is flat at this point; the paper's L1 + |wrapped|
    (its own mean over the joint elements) leaves a small short-way pull; `wrap_blend=1` in the
    authors' form pulls the short way at full strength."""
    n, joints = 2 * T * 14, 2 * T * 12  # every element is supervised; the joint elements
    blend = 0.5 * 2 * DEG + 0.5 * 358 * DEG

    plain = joint_at_179(native_aloha(tiny_vlm, wrap_loss=False), monkeypatch)
    assert set(plain[1]) == {"loss_oft"}
    torch.testing.assert_close(plain[2][..., 3], torch.full((2, T), -1 / n))  # the long way round

    loss, info, grad = joint_at_179(native_aloha(tiny_vlm), monkeypatch)  # recipe authors, the default
    assert set(info) == {"loss_oft", "wrap_oft"}
    assert info["wrap_oft"] == pytest.approx((2 * T * 11 * 0.1 + 2 * T * blend) / n, rel=1e-5)
    assert loss == pytest.approx((2 * T * 13 * 0.1 + 2 * T * blend) / n, rel=1e-5)
    torch.testing.assert_close(grad[..., 3] - plain[2][..., 3], torch.full((2, T), 1 / n))  # the wrap term's
    torch.testing.assert_close(grad[..., 3], torch.zeros(2, T))
    torch.testing.assert_close(grad[..., 0], torch.full((2, T), 1 / n))  # 0.1 off: the blend's slope is the L1's

    loss, info, grad = joint_at_179(native_aloha(tiny_vlm, recipe="paper"), monkeypatch)
    assert info["wrap_oft"] == pytest.approx((11 * 0.1 + 2 * DEG) / 12, rel=1e-5)
    assert loss == pytest.approx((2 * T * 13 * 0.1 + 2 * T * 358 * DEG) / n + info["wrap_oft"], rel=1e-5)
    torch.testing.assert_close(grad[..., 3], torch.full((2, T), 1 / joints - 1 / n))

    _, info, grad = joint_at_179(native_aloha(tiny_vlm, wrap_blend=1.0), monkeypatch)
    assert info["wrap_oft"] == pytest.approx((2 * T * 11 * 0.1 + 2 * T * 2 * DEG) / n, rel=1e-5)
    torch.testing.assert_close(grad[..., 3], torch.full((2, T), 1 / n))  # the short way only


def test_the_flow_heads_get_the_native_wrap_term(tiny_vlm):
    """PI with the native joints: the wrap term is logged, positive, and enters the loss."""
    run = native_aloha(tiny_vlm, heads=("pi",))
    raw = make_batch()
    raw["action"] = torch.rand(2, T, 14, generator=torch.Generator().manual_seed(5))
    batch = run.pre(raw)
    run.policy.train()
    torch.manual_seed(6)
    _, info = run.policy.forward(batch)
    assert set(info) == {"loss_pi", "wrap_pi"} and info["wrap_pi"] >= 0.0


def test_lerobot_train_on_an_aloha_dataset_trains_the_joints_in_radians_and_logs_the_wrap_term(
        tiny_vlm, tmp_path, monkeypatch, capfd):
    """Stock lerobot-train, a fresh policy on an ALOHA-like recording (robot_type "aloha", 14 dims):
    the start says so, every step logs `wrap_oft`, and the saved preprocessor keeps the joints in
    radians and normalises the grippers with the dataset's mean and std."""
    from lerobot.policies.factory import make_pre_post_processors
    from lerobot.processor import NormalizerProcessorStep
    from lerobot_vlact.testing.datasets_like import aloha_like
    from test_hub import train_in_process

    data = aloha_like(tmp_path / "aloha", tasks=("transfer_cube", "transfer_cube"), steps=12, size=(48, 64))
    out = tmp_path / "run"
    train_in_process([
        "--policy.type=vlact", f"--policy.vlm_name_or_path={tiny_vlm}", "--policy.dtype=float32",
        "--policy.device=cpu", "--policy.chunk_size=4", "--policy.n_action_steps=4", "--policy.oft_hidden_dim=64",
        "--policy.image_size=[64,64]", "--policy.push_to_hub=false", "--dataset.repo_id=local/aloha",
        f"--dataset.root={data}", f"--output_dir={out}", "--steps=2", "--batch_size=2", "--num_workers=0",
        "--save_freq=2", "--log_freq=1", "--wandb.enable=false"], monkeypatch)
    captured = capfd.readouterr()
    log = captured.out + captured.err  # LeRobot's console log
    assert f"native joints {JOINTS} of 'aloha' trained in radians, unnormalised" in log
    steps = [line for line in log.splitlines() if "step:" in line and "loss_oft:" in line]
    assert len(steps) == 2 and all("wrap_oft:" in line for line in steps), steps
    saved = out / "checkpoints" / "last" / "pretrained_model"
    policy = VLActPolicy.from_pretrained(saved)
    assert policy.config.native_joint_dims == JOINTS and policy.layout.periodic_masks[0, JOINTS].all()
    pre, _ = make_pre_post_processors(policy.config, pretrained_path=str(saved))
    stats = next(s for s in pre.steps if isinstance(s, NormalizerProcessorStep))._tensor_stats["action"]
    assert stats["mean"][JOINTS].tolist() == [0.0] * 12 and stats["std"][JOINTS].tolist() == [1.0] * 12
    assert stats["std"][GRIPPERS].min() > 0 and stats["std"][GRIPPERS].tolist() != [1.0, 1.0]
