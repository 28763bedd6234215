"""The 20-dim action layout, per-embodiment masks and the wrap-aware loss."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch
from factories import TINY_HEADS, make_batch, make_config, make_stats

from lerobot_vlact import VLActPolicy, make_vlact_pre_post_processors
from lerobot_vlact.embodiments import Embodiment, get_embodiment
from lerobot_vlact.policies.vlact.layout_batch import embodiment_spec, layout_batch

REPO = Path(__file__).resolve().parents[1]
DEG = math.pi / 180


def native_sample(embodiment: Embodiment, n: int = 5) -> torch.Tensor:
    g = torch.Generator().manual_seed(0)
    low, high = embodiment.gripper_range
    columns = []
    for kind in embodiment.kinds:
        if kind == "joint":
            columns.append((torch.rand(n, generator=g) * 2 - 1) * 3.1)
        elif kind == "gripper":
            columns.append(low + torch.rand(n, generator=g) * (high - low))
        else:
            columns.append(torch.rand(n, generator=g) * 2 - 1)
    return torch.stack(columns, dim=-1).double()


@pytest.mark.parametrize("name", ["franka", "agilex", str(REPO / "configs/embodiments/so100_joints.yaml")])
def test_layout_round_trip(name):
    embodiment = get_embodiment(name)
    native = native_sample(embodiment)
    layout = embodiment.to_layout(native)
    assert layout.shape == (5, 20)
    assert torch.equal(layout[:, ~embodiment.dim_mask], torch.zeros(5, int((~embodiment.dim_mask).sum()), dtype=layout.dtype))
    torch.testing.assert_close(embodiment.from_layout(layout), native, atol=1e-12, rtol=0)


def test_builtin_slots_follow_the_paper():
    franka = get_embodiment("panda")  # LIBERO's robot_type is an alias
    assert franka.name == "franka" and list(franka.slots) == list(range(12, 19))
    agilex = get_embodiment("agilex")
    assert list(agilex.slots) == [0, 1, 2, 3, 4, 5, 18, 6, 7, 8, 9, 10, 11, 19]
    assert agilex.periodic_mask.nonzero().flatten().tolist() == list(range(12))
    assert franka.periodic_mask.sum() == 0


def test_embodiment_errors(tmp_path):
    with pytest.raises(ValueError, match=r"--policy.embodiment: unknown embodiment 'ur5'; expected one of \['franka', 'agilex'\]"):
        get_embodiment("ur5")
    with pytest.raises(ValueError, match=r"slots overlap, \[18\] used more than once"):
        Embodiment("x", slots=(12, 18, 18), kinds=("eef", "gripper", "gripper"))
    with pytest.raises(ValueError, match=r"slots must lie in \[0, 20\), found \[20\]"):
        Embodiment("x", slots=(19, 20), kinds=("gripper", "gripper"))
    with pytest.raises(ValueError, match=r"expected 7-dim actions, found 6"):
        get_embodiment("franka").to_layout(torch.zeros(2, 6))
    with pytest.raises(FileNotFoundError, match=r"embodiment file .*nope.yaml does not exist"):
        get_embodiment(str(tmp_path / "nope.yaml"))


def layout_policy(tiny_vlm, heads=("oft",), **overrides):
    torch.manual_seed(0)
    config = make_config(tiny_vlm, heads=list(heads), action_layout=True, embodiment="franka",
                         **{**TINY_HEADS, **overrides})
    policy = VLActPolicy(config)
    pre, post = make_vlact_pre_post_processors(config, make_stats())
    return policy, pre, post


def test_policy_maps_native_actions_into_the_layout_and_back(tiny_vlm):
    policy, pre, post = layout_policy(tiny_vlm)
    raw = make_batch()
    batch = layout_batch(policy.config, pre(raw))
    franka = get_embodiment("franka")
    assert batch["action"].shape == (2, 4, 20)
    torch.testing.assert_close(batch["action"], franka.to_layout(raw["action"]))
    assert torch.equal(batch["vlact_dim_mask"][0], franka.dim_mask)
    assert policy.heads["oft"].mlp[-1].out_features == 20
    policy.eval()
    obs = pre(make_batch(with_action=False))
    chunk = policy.predict_action_chunk(obs)
    assert chunk.shape == (2, 4, 7)
    native = post(policy.select_action(obs))
    assert native.shape == (2, 7)
    assert torch.equal(native, post(chunk[:, 0]))


def mixture_policy(tiny_vlm):
    torch.manual_seed(0)
    config = make_config(tiny_vlm, mixture_embodiments=[embodiment_spec(get_embodiment("franka")),
                                                        embodiment_spec(get_embodiment("agilex"))])
    config.output_features["action"] = type(config.output_features["action"])(config.output_features["action"].type, (20,))
    policy = VLActPolicy(config)
    stats = make_stats()
    stats["action"] = {"mean": torch.zeros(20), "std": torch.ones(20)}
    pre, _ = make_vlact_pre_post_processors(config, stats)
    raw = make_batch()
    raw["action"] = torch.randn(2, 4, 20)
    raw["observation.vlact_embodiment"] = torch.tensor([[0.0], [1.0]])
    raw["observation.vlact_sample_weight"] = torch.ones(2, 1)
    return policy, pre(raw)


def test_inactive_slots_and_cleaned_steps_give_zero_loss_and_zero_gradient(tiny_vlm):
    policy, batch = mixture_policy(tiny_vlm)
    batch["action"][0, :, :12] = 50.0  # franka sample: slots it does not use
    batch["action"][1, 2, :] = float("nan")  # agilex sample: a step removed by cleaning
    loss, _ = policy.forward(batch)
    assert torch.isfinite(loss)
    changed = dict(batch, action=batch["action"].clone())
    changed["action"][0, :, :12] = -7.0
    changed["action"][1, 2, :] = float("nan")
    assert torch.equal(policy.forward(changed)[0], loss)
    loss.backward()
    out = policy.heads["oft"].mlp[-1]
    franka_only = get_embodiment("franka").dim_mask & ~get_embodiment("agilex").dim_mask
    policy.zero_grad()  # the franka sample alone: its inactive slots get exactly no gradient
    only_franka = dict(batch, action_is_pad=torch.tensor([[False] * 4, [True] * 4]))
    policy.forward(only_franka)[0].backward()
    inactive = ~get_embodiment("franka").dim_mask
    assert torch.count_nonzero(out.weight.grad[inactive]) == 0 and torch.count_nonzero(out.bias.grad[inactive]) == 0
    assert torch.count_nonzero(out.weight.grad[franka_only]) > 0
    all_padded = dict(batch, action_is_pad=torch.ones_like(batch["action_is_pad"]))
    zero, _ = policy.forward(all_padded)
    assert torch.isfinite(zero) and zero.item() == 0.0


def wrap_case(head_name: str, slot: int, tiny_vlm, monkeypatch) -> float:
    """The head's loss when it predicts 179 deg against a -179 deg target on one layout slot only."""
    policy, _, _ = layout_policy(tiny_vlm, heads=[head_name], flow_noise_draws=1,
                                 wrap_loss_weight=1.0, wrap_blend=1.0, wrap_min_t=0.0)
    head = policy.heads[head_name]
    target = torch.zeros(1, 4, 20)
    target[..., slot] = -179 * DEG
    prediction = target.clone()
    prediction[..., slot] = 179 * DEG
    valid = torch.zeros(1, 4, 20)
    valid[..., slot] = 1.0
    periodic = torch.zeros(1, 20, dtype=torch.bool)
    periodic[:, :12] = True
    extras = {"state": torch.zeros(1, 8), "embodiment_id": None, "periodic": periodic}
    if head_name == "oft":
        monkeypatch.setattr(type(head), "forward", lambda self, z: prediction)
    else:
        monkeypatch.setattr(head, "sample_time", lambda n, device: torch.full((n,), 0.5))
        # v such that the one-step clean estimate x_t + (1 - t) v equals the prediction.
        monkeypatch.setattr(head, "velocity", lambda x_t, t, ctx: (prediction - x_t) / (1 - t[:, None, None]))
        monkeypatch.setattr(head, "context", lambda z, mask, extras: {})
    z, z_mask = torch.zeros(1, 6, 64), torch.ones(1, 6)
    torch.manual_seed(0)
    loss = head.loss(z, z_mask, target, valid, extras)
    if head_name != "oft":  # take away the velocity-matching part (same noise), which never wraps
        head.wrap = None
        torch.manual_seed(0)
        loss = loss - head.loss(z, z_mask, target, valid, extras)
    return loss.item()


@pytest.mark.parametrize("head_name", ["oft", "pi", "gr00t"])
def test_wrap_aware_term_sees_two_degrees(tiny_vlm, monkeypatch, head_name):
    torch.manual_seed(0)
    on_joint = wrap_case(head_name, 3, tiny_vlm, monkeypatch)
    assert on_joint == pytest.approx(2 * DEG, abs=1e-5)


def test_wrap_term_is_absent_on_non_periodic_dims(tiny_vlm, monkeypatch):
    on_eef = wrap_case("oft", 14, tiny_vlm, monkeypatch)
    assert on_eef == pytest.approx(358 * DEG, abs=1e-5)  # plain L1, no wrapping


def test_fine_tune_embodiment_must_match_the_dataset(tiny_vlm):
    config = make_config(tiny_vlm, action_layout=True, embodiment="agilex")
    with pytest.raises(ValueError, match=r"--policy.embodiment=agilex: expected 14-dim actions, the dataset's 'action' has 7"):
        VLActPolicy(config)


def test_embodiment_loss_weights_scale_each_sample(tiny_vlm):
    config = make_config(tiny_vlm, action_layout=True, embodiment="franka",
                         mixture_embodiments=None, embodiment_loss_weights={"franka": 8.0})
    policy = VLActPolicy(config)
    batch = {"vlact_embodiment_id": torch.tensor([0, 0]), "vlact_sample_weight": torch.tensor([1.0, 0.5]),
             "vlact_dim_mask": get_embodiment("franka").dim_mask.expand(2, -1)}
    weights = policy._target_weights(batch, torch.zeros(2, 4, 20))
    assert weights[0, 0, 12].item() == 8.0 and weights[1, 0, 12].item() == 4.0 and weights[0, 0, 0].item() == 0.0
