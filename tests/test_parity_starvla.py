"""Parity with the authors' code (starVLA/VLAct), in the manner of LeRobot's
tests/policies/pi0_pi05/test_pi05_original_vs_lerobot.py: their code is read from the checkout
named by VLACT_STARVLA_SRC (see starvla_source.py; skipped when unset or when their code does not
import with our packages), the same weights and inputs go into both, and losses and outputs must
agree. Run: VLACT_STARVLA_SRC=/path/to/VLAct bash scripts/test.sh tests/test_parity_starvla.py

The batch: row 0 franka (their tag "franka", 7 dims: layout slots 12-17 and 18), row 1 agilex
(their "robocoin", 14 dims: joints 0-11, grippers 18 and 19), chunk 4; franka's step 1 was
cleaned (NaN here, 0 in their `action_valid_mask`); agilex's steps 2-3 are padding (LeRobot's
repeat of step 1, `action_is_pad`; their loader's padding is supervised, as ours is by default);
agilex's joint 3 predicts 179 deg against -179 deg; every other supervised element misses by 0.1
(franka) or 0.2 (agilex). Their pre-training settings: the disjoint 20-dim layout, single-arm
loss weight 8 and dual-arm 1 (`QwenHybrid_xrobot_padding`), and the released script's
`shortest_angular_joint_loss`, `shortest_angular_joint_loss_diff` and `endpoint_wrap_loss_weight
0.5`; ours: `--policy.recipe=authors` defaults with `embodiment_loss_weights` 8 : 1.

Differences by design, which the tests control for:
- flow time: ours t = 0.999 (1 - s), theirs (0.999 - s) / 0.999 (GR00T clamps s to 0.999 first),
  s ~ Beta(1.5, 1) both, and their own noise draws: the tests give both the same t and noise;
- our cross-attention honours z's padding mask, theirs attends to every token: z has no padding;
- their cross-attention takes `num_heads` / `num_key_value_heads` from the self-attention, which
  transformers' `Qwen3Attention` lacks, so it always has 16 query and 8 KV heads (Qwen3-0.6B's);
  ours takes the expert's: the test's Qwen3 LM has 16 and 8;
- one AdaRMSNorm modulation Linear (scale rows first, then shift) here, `ada_scale` and
  `ada_shift` there; a (1, K, width) position parameter here, rows 0..K-1 of their 256-row
  `action_pos_embed`: the weights are mapped, every tensor of theirs from one of ours;
- their GR00T head (an action encoder concatenating a sinusoidal time code, learned future tokens,
  diffusers' DiT, a ReLU MLP decoder) is not our default GR00T network: here the loss path of
  their `FlowmatchingActionHead.forward` is compared with our network's velocity given to both;
  their network itself runs against `--policy.gr00t_network=authors`, same weights, in
  test_gr00t_authors_original_vs_vlact.py; it needs diffusers (a test dependency; skipped with
  the reason where it does not import);
- R noise draws: both repeat the batch R times; the tests use ours (2; their default is 4).
"""

from __future__ import annotations

import importlib
import math
import sys
from types import SimpleNamespace

import numpy as np
import pytest
import starvla_source as authors
import torch
from test_losses import AGILEX, FRANKA, mixture_batch, mixture_policy
from torch import nn
from transformers import Qwen3Config, Qwen3ForCausalLM

from lerobot_vlact.policies.vlact.heads.base import HeadInputs

DEG = math.pi / 180
T = 4
TAGS = ["franka", "robocoin"]  # the authors' tags of a 7-dim single arm and a 14-dim dual arm
EIGHT_TO_ONE = {"franka_libero": 8.0, "agilex": 1.0}
FLOW_T = torch.tensor([0.7, 0.1, 0.3, 0.6])  # rows draw-major: (draw 0: franka, agilex), (draw 1: ...)
CPU = dict(device=torch.device("cpu"), dtype=torch.float32)
JOINT = 4 * 12  # agilex's supervised joint elements in one draw
SUPERVISED = 3 * 7 + 4 * 14  # franka's 3 uncleaned steps, agilex's 4 steps (2 padded)
ENDPOINT = (4 * (0.5 * 2 * DEG + 0.5 * 358 * DEG) + 44 * 0.4) / JOINT  # the blend of agilex's draw-1 joints


def config(**action_model) -> SimpleNamespace:
    """Their config: the released pre-training script's loss switches, the disjoint 20-dim layout."""
    trainer = SimpleNamespace(shortest_angular_joint_loss=True, shortest_angular_joint_loss_diff=True,
                              endpoint_wrap_loss_weight=0.5)
    return SimpleNamespace(trainer=trainer, framework=SimpleNamespace(
        disjoint_action_layout=True, action_model=SimpleNamespace(action_dim=20, future_action_window_size=T - 1,
                                                                  **action_model)))


@pytest.fixture(scope="module")
def loss_module():
    return authors.module(authors.LOSS)


@pytest.fixture(scope="module")
def framework_class(loss_module):
    names = ["MULTI_ROBOT_ACTION_SPECS", "AUTO_ANGULAR_JOINT_LOSS_GRIPPER_DIMS", "DISJOINT_DUAL_ARM_JOINT_SLICE",
             "DISJOINT_SINGLE_ARM_EEF_SLICE", "DISJOINT_LEFT_GRIPPER_DIM", "DISJOINT_RIGHT_GRIPPER_DIM"]
    names += [f"QwenHybrid_xrobot_padding.{m}" for m in (
        "_compute_action_loss", "_infer_shortest_angular_joint_mask", "_build_action_dim_mask_tensor",
        "_build_action_loss_weight_tensor", "_build_action_valid_mask_tensor", "_get_robot_spec")]
    provided = {"blend_angular_wrap_abs_error": loss_module.blend_angular_wrap_abs_error}
    return authors.definitions(authors.HYBRID, names, provided).QwenHybrid_xrobot_padding


@pytest.fixture
def framework(framework_class):
    """Their framework's loss methods with the pre-training settings (attributes their __init__ sets)."""
    fw = framework_class()
    fw.__dict__.update(disjoint_action_layout=True, mask_padded_action_dims=False, single_arm_gripper_to_dim12=False,
                       single_arm_loss_weight=8.0, dual_arm_loss_weight=1.0, use_shortest_angular_joint_loss=True,
                       use_shortest_angular_joint_loss_diff=True, chunk_len=T)
    return fw


def two_robots():
    """(targets with NaN where unsupervised, the clean-action prediction, action_is_pad, their
    per-step action_valid_mask)."""
    target = torch.randn(2, T, 20, generator=torch.Generator().manual_seed(0))
    target[0][:, ~FRANKA.dim_mask] = float("nan")
    target[1][:, ~AGILEX.dim_mask] = float("nan")
    target[1, :, 3] = -179 * DEG
    target[1, 2:] = target[1, 1]  # the episode ended: LeRobot repeats the last action
    prediction = target.nan_to_num(0.0) + torch.tensor([0.1, 0.2])[:, None, None]
    prediction[1, :, 3] = 179 * DEG
    target[0, 1] = float("nan")  # a step the delta-EEF filter cleaned
    pad = torch.tensor([[False] * 4, [False, False, True, True]])
    step_valid = [np.array([1, 0, 1, 1], dtype=np.float32), None]  # None: all valid, padded steps included
    return target, prediction, pad, step_valid


def authors_masks(fw, step_valid, draws: int = 1):
    """Their (valid steps, dim mask, angular mask, sample weights), repeated for `draws`."""
    valid = fw._build_action_valid_mask_tensor(step_valid, **CPU)
    dims = fw._build_action_dim_mask_tensor(TAGS, action_dim=20, **CPU)
    angular = fw._infer_shortest_angular_joint_mask(TAGS, torch.zeros(2, T, 20), enabled=True)
    weights = fw._build_action_loss_weight_tensor(TAGS, **CPU)
    return valid.repeat(draws, 1), dims.repeat(draws, 1), angular.repeat(draws, 1), weights.repeat(draws)


def our_loss(policy, pre, target, pad) -> float:
    batch = mixture_batch(pre, [0, 1], [1.0, 1.0])
    batch["action"], batch["action_is_pad"] = target, pad
    return policy.forward(batch)[0].item()


def test_the_layout_masks_and_weights_are_the_authors(framework):
    valid, dims, angular, weights = authors_masks(framework, two_robots()[3])
    assert torch.equal(dims.bool(), torch.stack([FRANKA.dim_mask, AGILEX.dim_mask]))
    assert torch.equal(angular, torch.stack([FRANKA.periodic_mask, AGILEX.periodic_mask]))
    assert weights.tolist() == [8.0, 1.0]
    assert valid.tolist() == [[1, 0, 1, 1], [1, 1, 1, 1]]


def test_oft_loss_is_the_authors_l1_with_the_wrap_blend_on_joints(tiny_vlm, monkeypatch, framework):
    target, prediction, pad, step_valid = two_robots()
    valid, dims, _, weights = authors_masks(framework, step_valid)
    theirs = framework._compute_action_loss(prediction, target.nan_to_num(0.0), TAGS, action_valid_mask=valid,
                                            action_dim_mask=dims, action_loss_weights=weights).item()
    blend = 0.5 * 2 * DEG + 0.5 * 358 * DEG  # 180 deg on agilex's joint 3
    assert theirs == pytest.approx((8 * 21 * 0.1 + 1 * (52 * 0.2 + 4 * blend)) / SUPERVISED, rel=1e-5)
    framework.use_shortest_angular_joint_loss = False
    plain = framework._compute_action_loss(prediction, target.nan_to_num(0.0), TAGS, action_valid_mask=valid,
                                           action_dim_mask=dims, action_loss_weights=weights).item()
    assert plain - theirs == pytest.approx(4 * (358 - 180) * DEG / SUPERVISED, rel=1e-5)

    for wrap, expected in ((True, theirs), (False, plain)):
        policy, pre = mixture_policy(tiny_vlm, ["oft"], embodiment_loss_weights=EIGHT_TO_ONE, wrap_loss=wrap)
        assert policy.config.setting("wrap_form") == "authors" and policy.config.setting("wrap_blend") == 0.5
        with monkeypatch.context() as patch:
            patch.setattr(type(policy.heads["oft"]), "forward", lambda self, z, inputs=None: prediction)
            assert our_loss(policy, pre, target, pad) == pytest.approx(expected, rel=1e-5), wrap


def flow_draws(target, draws: int, times: torch.Tensor = FLOW_T):
    """(noise, t, noisy actions, velocity) of `draws` noise draws at flow `times` (rows draw-major)
    whose one-step clean estimate x_t + (1 - t) v misses the target by (draw + 1) x 0.1 (franka)
    or x 0.2 (agilex), agilex's joint 3 at 179 deg: the velocity error is that miss / (1 - t)."""
    assert 2 * draws == len(times)
    target = target.nan_to_num(0.0)
    clean = torch.cat([target + (d + 1) * torch.tensor([0.1, 0.2])[:, None, None] for d in range(draws)])
    clean[1::2, :, 3] = 179 * DEG
    actions = target.repeat(draws, 1, 1)
    noise = torch.randn(actions.shape, generator=torch.Generator().manual_seed(1))
    t = times[:, None, None]
    x_t = (1 - t) * noise + t * actions
    return noise, times.clone(), x_t, (clean - x_t) / (1 - t)


def fix_draws(monkeypatch, head, noise, t, velocity) -> None:
    """Our flow head draws `noise` and `t` and predicts `velocity` (its network bypassed)."""
    randn_like = torch.randn_like
    monkeypatch.setattr(torch, "randn_like", lambda x, **kw: noise.clone() if x.shape == noise.shape
                        else randn_like(x, **kw))
    monkeypatch.setattr(head, "sample_time", lambda n, device: t.clone())
    monkeypatch.setattr(head, "velocity", lambda x_t, t_, context: velocity)


def expected_flow_loss() -> float:
    """The authors' arithmetic by hand: the velocity MSE over the 2 draws' supervised elements
    (franka's rows at t = 0.7, 0.3 missing by 0.1, 0.2; agilex's at t = 0.1, 0.6 missing by 0.2,
    0.4), plus 0.5 x the blend on agilex's joints where t >= 0.2 (its draw-1 row only)."""
    franka = 8 * 21 * (0.1 ** 2 / 0.3 ** 2 + 0.2 ** 2 / 0.7 ** 2)
    agilex = 1 * (52 * (0.2 ** 2 / 0.9 ** 2 + 0.4 ** 2 / 0.4 ** 2)
                  + 4 * (358 * DEG) ** 2 * (1 / 0.9 ** 2 + 1 / 0.4 ** 2))
    return (franka + agilex) / (2 * SUPERVISED) + 0.5 * ENDPOINT


@pytest.mark.parametrize("head_name", ["pi", "gr00t"])
def test_flow_loss_is_the_authors_flow_matching_loss_with_endpoint_wrap(tiny_vlm, monkeypatch, loss_module,
                                                                        framework, head_name):
    target, _, pad, step_valid = two_robots()
    policies = {wrap: mixture_policy(tiny_vlm, [head_name], embodiment_loss_weights=EIGHT_TO_ONE, wrap_loss=wrap)
                for wrap in (True, False)}
    draws = policies[True][0].config.flow_noise_draws
    noise, t, x_t, velocity = flow_draws(target, draws)
    actions = target.nan_to_num(0.0).repeat(draws, 1, 1)
    valid, dims, angular, weights = authors_masks(framework, step_valid, draws)
    theirs, velocity_only, endpoint = loss_module.flow_matching_loss_with_endpoint_wrap(
        velocity_pred=velocity, velocity_target=actions - noise, noisy_actions=x_t, target_actions=actions, t=t,
        config=config(), action_valid_mask=valid, action_dim_mask=dims, angular_dim_mask=angular,
        sample_weights=weights)
    assert theirs.item() == pytest.approx(expected_flow_loss(), rel=1e-5)
    assert endpoint.item() == pytest.approx(ENDPOINT, rel=1e-5)
    for wrap, expected in ((True, theirs.item()), (False, velocity_only.item())):
        policy, pre = policies[wrap]
        with monkeypatch.context() as patch:
            fix_draws(patch, policy.heads[head_name], noise, t, velocity)
            assert our_loss(policy, pre, target, pad) == pytest.approx(expected, rel=1e-5), wrap


WRAP_MIN_T = 0.2  # the authors' `min_t` in flow_matching_loss_with_endpoint_wrap (flow_matching_loss.py, line 196)


@pytest.mark.parametrize("agilex_t", [(0.1999, 0.2), (0.19, 0.21), (0.21, 0.29), (0.29, 0.31), (0.1, 0.15)],
                         ids=lambda times: "-".join(map(str, times)))
def test_the_endpoint_wrap_threshold_on_flow_time_is_the_authors(tiny_vlm, monkeypatch, loss_module, framework,
                                                                  agilex_t):
    """agilex's two draws at flow times on either side of 0.2 and 0.3 (franka's rows, which have no
    joints, at 0.7 and 0.6): the wrap term counts exactly the rows with t >= 0.2, on both sides, so
    moving either side's threshold (to 0.19, 0.21, 0.3, ...) or turning >= into > fails here."""
    times = torch.tensor([0.7, agilex_t[0], 0.6, agilex_t[1]])
    target, _, pad, step_valid = two_robots()
    policy, pre = mixture_policy(tiny_vlm, ["pi"], embodiment_loss_weights=EIGHT_TO_ONE, wrap_loss=True)
    assert policy.config.wrap_min_t == WRAP_MIN_T
    draws = policy.config.flow_noise_draws
    noise, t, x_t, velocity = flow_draws(target, draws, times)
    actions = target.nan_to_num(0.0).repeat(draws, 1, 1)
    valid, dims, angular, weights = authors_masks(framework, step_valid, draws)
    theirs, velocity_only, endpoint = loss_module.flow_matching_loss_with_endpoint_wrap(
        velocity_pred=velocity, velocity_target=actions - noise, noisy_actions=x_t, target_actions=actions, t=t,
        config=config(), action_valid_mask=valid, action_dim_mask=dims, angular_dim_mask=angular,
        sample_weights=weights)
    # by hand: agilex's draw d misses its 44 other joint elements by (d + 1) x 0.2 and joint 3's 4 by
    # the blend 0.5 x 2 deg + 0.5 x 358 deg; the term is the mean over the late rows' 48 elements
    late = [d for d in range(draws) if agilex_t[d] >= WRAP_MIN_T]
    by_hand = sum(4 * (0.5 * 2 + 0.5 * 358) * DEG + 44 * 0.2 * (d + 1) for d in late) / (JOINT * len(late)) \
        if late else 0.0
    assert endpoint.item() == pytest.approx(by_hand, rel=1e-5, abs=1e-7)
    assert theirs.item() == pytest.approx(velocity_only.item() + 0.5 * by_hand, rel=1e-5)
    with monkeypatch.context() as patch:
        fix_draws(patch, policy.heads["pi"], noise, t, velocity)
        assert our_loss(policy, pre, target, pad) == pytest.approx(theirs.item(), rel=1e-5)


# ---- the PI expert -----------------------------------------------------------------------------

def tiny_qwen3_lm(folder) -> None:
    """A random Qwen3 LM with Qwen3-0.6B's 16 query and 8 KV heads (see the docstring), 32 wide."""
    torch.manual_seed(3)
    lm = Qwen3ForCausalLM(Qwen3Config(hidden_size=32, intermediate_size=48, num_hidden_layers=2, vocab_size=64,
                                      num_attention_heads=16, num_key_value_heads=8, head_dim=4))
    lm.save_pretrained(folder)


def authors_names(ours: str, value: torch.Tensor) -> dict[str, torch.Tensor]:
    """Our PI head tensor -> the authors' `QwenPIActionHead` tensors it fills."""
    for mine, theirs in (("z_proj.", "prefix_proj."), ("action_in.", "action_in_proj."),
                         ("action_out.", "action_out_proj."), ("time.mlp.", "time_mlp."), ("layers.", "expert_layers."),
                         ("final_norm.", "expert_final_norm.")):
        if ours.startswith(mine):
            name = theirs + ours.removeprefix(mine)
            if name.endswith(".modulation.weight"):
                scale, shift = value.chunk(2, dim=0)
                stem = name.removesuffix("modulation.weight")
                return {stem + "ada_scale.weight": scale, stem + "ada_shift.weight": shift}
            return {name: value}
    assert ours == "position", ours
    return {"action_pos_embed.weight": value[0]}  # rows 0..K-1 of theirs


@pytest.fixture(scope="module")
def pi_pair(tiny_vlm, loss_module, tmp_path_factory):
    """(our policy, its PI head with random weights, the authors' QwenPIActionHead holding them)."""
    folder = tmp_path_factory.mktemp("qwen3_lm_16_8")
    tiny_qwen3_lm(folder)
    policy, pre = mixture_policy(tiny_vlm, ["pi"], embodiment_loss_weights=EIGHT_TO_ONE,
                                 pi_expert_name_or_path=str(folder))
    ours = policy.heads["pi"]
    torch.manual_seed(4)
    with torch.no_grad():  # every tensor random, the zero-initialised ones included
        for name, param in ours.named_parameters():
            param.copy_(1 + 0.1 * torch.randn_like(param) if name.endswith("norm.weight")
                        else 0.2 * torch.randn_like(param))
    v4 = authors.definitions(authors.PI_V4, ["sinusoidal_embedding", "AdaRMSNorm", "CrossAttention",
                                             "Qwen3ExpertLayer"])
    provided = {**vars(v4), "flow_matching_loss_with_endpoint_wrap": loss_module.flow_matching_loss_with_endpoint_wrap}
    head_class = authors.definitions(authors.HYBRID, ["QwenPIActionHead"], provided).QwenPIActionHead
    cfg = config(num_inference_timesteps=policy.config.flow_steps, expert_model_path=str(folder))
    theirs = head_class(cfg, policy.backbone.hidden_size).float()
    state = theirs.state_dict()
    filled = set()
    for name, value in ours.state_dict().items():
        for their_name, tensor in authors_names(name, value).items():
            state[their_name][: tensor.shape[0]] = tensor
            filled.add(their_name)
    assert filled == set(state), sorted(set(state) ^ filled)  # every tensor of theirs comes from one of ours
    theirs.load_state_dict(state)
    return SimpleNamespace(policy=policy, pre=pre, ours=ours, theirs=theirs, v4=v4)


def test_the_time_embedding_and_adarmsnorm_are_the_authors(pi_pair):
    ours, theirs = pi_pair.ours, pi_pair.theirs
    t = torch.tensor([0.0, 0.3, 0.999])
    time_mlp, ours.time.mlp = ours.time.mlp, nn.Identity()
    try:
        torch.testing.assert_close(ours.time(t), pi_pair.v4.sinusoidal_embedding(t, 32), rtol=0, atol=1e-6)
    finally:
        ours.time.mlp = time_mlp
    g = torch.Generator().manual_seed(9)
    x, cond = torch.randn(3, T, 32, generator=g), torch.randn(3, 32, generator=g)
    with torch.no_grad():
        torch.testing.assert_close(ours.time(t), theirs._embed_timestep(t), rtol=1e-5, atol=1e-6)
        for mine, theirs_norm in ((ours.layers[1].cross_attn_norm, theirs.expert_layers[1].cross_attn_norm),
                                  (ours.final_norm, theirs.expert_final_norm)):
            torch.testing.assert_close(mine(x, cond), theirs_norm(x, cond), rtol=1e-5, atol=1e-6)


def expert_inputs(pi_pair):
    g = torch.Generator().manual_seed(5)
    z = torch.randn(2, 7, pi_pair.policy.backbone.hidden_size, generator=g)
    return z, torch.ones(2, 7, dtype=torch.long), torch.randn(2, T, 20, generator=g), torch.tensor([0.25, 0.8])


def test_each_expert_layer_the_velocity_and_the_sampled_chunk_are_the_authors(pi_pair, monkeypatch):
    ours, theirs = pi_pair.ours, pi_pair.theirs
    z, z_mask, x_t, t = expert_inputs(pi_pair)
    with torch.no_grad():
        context = ours.context(z, z_mask, HeadInputs())
        prefix = theirs.prefix_proj(z)
        cond = ours.time(t)
        x = ours.action_in(x_t) + ours.position
        cos, sin = ours.rotary(x, torch.arange(T).expand(2, -1))
        for i, layer in enumerate(ours.layers):
            torch.testing.assert_close(layer(x, cond, context["kv"][i], z_mask, cos, sin),
                                       theirs.expert_layers[i](x, prefix, cond, (cos, sin)), rtol=1e-5, atol=1e-5)
        velocity = ours.velocity(x_t, t, context)
        torch.testing.assert_close(velocity, theirs._expert_forward(x_t, prefix, theirs._embed_timestep(t)),
                                   rtol=1e-5, atol=1e-5)
        assert velocity.abs().mean() > 0.1  # a real signal, not zero-initialised layers
        noise = torch.randn(2, T, 20, generator=torch.Generator().manual_seed(6))
        ours_chunk = ours.sample(z, z_mask, HeadInputs(), noise=noise.clone())
        monkeypatch.setattr(torch, "randn", lambda *shape, **kw: noise.clone())
        torch.testing.assert_close(ours_chunk, theirs.predict_action(z), rtol=1e-5, atol=1e-5)


def test_pi_loss_is_the_authors_head_loss(pi_pair, monkeypatch, framework):
    ours, theirs, policy = pi_pair.ours, pi_pair.theirs, pi_pair.policy
    target, _, pad, step_valid = two_robots()
    z, z_mask, _, _ = expert_inputs(pi_pair)
    batch = mixture_batch(pi_pair.pre, [0, 1], [1.0, 1.0])
    batch["action"], batch["action_is_pad"] = target, pad
    targets = policy.layout.targets(batch, T)
    draws = policy.config.flow_noise_draws
    noise = torch.randn(draws * 2, T, 20, generator=torch.Generator().manual_seed(7))
    randn_like = torch.randn_like
    monkeypatch.setattr(torch, "randn_like", lambda x, **kw: noise.clone() if x.shape == noise.shape
                        else randn_like(x, **kw))
    monkeypatch.setattr(ours, "sample_time", lambda n, device: FLOW_T.clone())
    monkeypatch.setattr(theirs, "_sample_time", lambda n, device, dtype: FLOW_T.clone())
    with torch.no_grad():
        mine = (ours.loss(z, z_mask, targets, HeadInputs()) * targets.weight).mean().item()
        valid, dims, angular, weights = authors_masks(framework, step_valid, draws)
        their_loss = theirs(z.repeat(draws, 1, 1), target.nan_to_num(0.0).repeat(draws, 1, 1), action_valid_mask=valid,
                            action_dim_mask=dims, angular_dim_mask=angular, action_loss_weights=weights).item()
    assert mine == pytest.approx(their_loss, rel=1e-5)
    assert their_loss > 1.0  # a random expert's loss, far from any rounding


def test_the_flow_time_draw_is_the_authors(pi_pair):
    """The same generator state gives the same Beta draw s on both sides: ours maps it to
    t = 0.999 (1 - s), theirs (their defaults: Beta(1.5, 1), noise_s 0.999) to (0.999 - s) / 0.999,
    so recovering s from either t pins alpha, beta and the 0.999 scale of both."""
    ours, theirs = pi_pair.ours, pi_pair.theirs
    torch.manual_seed(11)
    ours_t = ours.sample_time(4096, torch.device("cpu"))
    torch.manual_seed(11)
    their_t = theirs._sample_time(4096, torch.device("cpu"), torch.float32)
    assert (ours.beta_alpha, ours.beta_beta, ours.time_scale) == (1.5, 1.0, 0.999) == (
        theirs.beta_dist.concentration1.item(), theirs.beta_dist.concentration0.item(), theirs.noise_s)
    torch.testing.assert_close(1 - ours_t / 0.999, 0.999 - 0.999 * their_t, rtol=0, atol=1e-5)
    assert ours_t.std() > 0.1  # real draws, not a constant


def test_the_authors_self_attention_is_causal_in_effect(pi_pair):
    """Their layer calls the self-attention without a mask: transformers' SDPA attention is then
    causal, so action token 2 does not reach tokens 0-1 (our `pi_causal=true`, the default)."""
    theirs = pi_pair.theirs.expert_layers[0]
    assert theirs.self_attn.config._attn_implementation == "sdpa"  # as their from_pretrained loads it
    g = torch.Generator().manual_seed(8)
    x, prefix, cond = (torch.randn(*shape, generator=g) for shape in ((1, T, 32), (1, 5, 32), (1, 32)))
    cos, sin = pi_pair.ours.rotary(x, torch.arange(T)[None])
    changed = x.clone()
    changed[:, 2] += 1.0
    with torch.no_grad():
        before, after = theirs(x, prefix, cond, (cos, sin)), theirs(changed, prefix, cond, (cos, sin))
    torch.testing.assert_close(before[:, :2], after[:, :2], rtol=0, atol=0)
    assert (before[:, 2:] - after[:, 2:]).abs().max() > 1e-3


# ---- the GR00T head ----------------------------------------------------------------------------

def forget_authors_modules(before: set) -> None:
    for name in set(sys.modules) - before:
        if name.split(".")[0] == "starVLA":
            del sys.modules[name]


@pytest.fixture
def gr00t_module(monkeypatch):
    """Their GR00T_ActionHeader imported as part of their package; skipped, naming the failing
    import, where it does not import (it builds on diffusers' DiT)."""
    monkeypatch.syspath_prepend(str(authors.root()))
    before = set(sys.modules)
    try:
        loaded = importlib.import_module(authors.GR00T)
    except ImportError as error:
        forget_authors_modules(before)
        pytest.skip(f"{authors.GR00T} does not import with this environment: {type(error).__name__}: {error}")
    yield loaded
    forget_authors_modules(before)


class Stub(nn.Module):
    """Stands for their DiT or decoder: (B, S, ...) -> (B, S, width) zeros, but the last K rows
    are `tail` (B, K, width)."""

    def __init__(self, tail: torch.Tensor):
        super().__init__()
        self.tail = tail

    def forward(self, x=None, **kwargs):
        x = kwargs.get("hidden_states", x)
        front = torch.zeros(x.shape[0], x.shape[1] - self.tail.shape[1], self.tail.shape[2])
        return torch.cat([front, self.tail], dim=1)


def test_gr00t_loss_through_the_authors_gr00t_head(tiny_vlm, monkeypatch, gr00t_module, framework):
    """Their FlowmatchingActionHead.forward (network replaced by the same velocity prediction) and
    our GR00T head give the same loss."""
    target, _, pad, step_valid = two_robots()
    policy, pre = mixture_policy(tiny_vlm, ["gr00t"], embodiment_loss_weights=EIGHT_TO_ONE)
    draws = policy.config.flow_noise_draws
    noise, t, _, velocity = flow_draws(target, draws)
    z_dim = policy.backbone.hidden_size
    cfg = config(hidden_size=32, action_model_type="DiT-B", num_inference_timesteps=4, state_dim=None,
                 num_target_vision_tokens=2, add_pos_embed=True, max_seq_len=16, noise_beta_alpha=1.5,
                 noise_beta_beta=1.0, noise_s=0.999, num_timestep_buckets=1000,
                 diffusion_model_cfg={"num_layers": 1, "output_dim": 32, "cross_attention_dim": z_dim, "dropout": 0.0})
    theirs = gr00t_module.FlowmatchingActionHead(cfg)
    theirs.model, theirs.action_decoder = Stub(torch.zeros(2 * draws, 1, 32)), Stub(velocity)
    theirs.sample_time = lambda n, device, dtype: t.clone()
    valid, dims, angular, weights = authors_masks(framework, step_valid, draws)
    vl_embs, actions = torch.randn(2 * draws, 5, z_dim), target.nan_to_num(0.0).repeat(draws, 1, 1)
    randn = torch.randn
    with monkeypatch.context() as patch:  # their noise: torch.randn(actions.shape, ...)
        patch.setattr(torch, "randn",
                      lambda *size, **kw: noise.clone() if size == (noise.shape,) else randn(*size, **kw))
        their_loss = theirs(vl_embs, actions, action_valid_mask=valid, action_dim_mask=dims, angular_dim_mask=angular,
                            action_loss_weights=weights).item()
    assert their_loss == pytest.approx(expected_flow_loss(), rel=1e-5)
    with monkeypatch.context() as patch:
        fix_draws(patch, policy.heads["gr00t"], noise, t, velocity)
        assert our_loss(policy, pre, target, pad) == pytest.approx(their_loss, rel=1e-5)
