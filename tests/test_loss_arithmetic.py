"""The loss arithmetic of every head under each setting, on a hand-built two-robot batch.

Row 0 is franka_libero (7 active slots: 12-17 delta EEF, 18 gripper), row 1 agilex (14 active
slots: joints 0-11, grippers 18 and 19), chunk 4: 28 and 56 supervised elements. Each head's
prediction is fixed by the test; the flow heads draw zero noise at t = 0.5 and predict the
velocity whose one-step clean estimate x_t + (1 - t) v is the prediction P, so their velocity
error is (P - A) / (1 - t) = 2 (P - A) and their wrap term reads P. The expected numbers are the
equations written out (authors' code: starVLA/VLAct `flow_matching_loss.py` `masked_mean` and
`QwenHybrid_xrobot_padding._compute_action_loss`; docs/claims.md). FAST's elements are its
tokens, not the chunk's elements: its arithmetic is the last test.
"""

from __future__ import annotations

import math

import pytest
import torch
from factories import make_config
from test_losses import AGILEX, CONTINUOUS, DEG, FRANKA, mixture_batch, mixture_policy

from lerobot_vlact.policies.vlact.config_errors import VLActConfigError

T = 0.5  # the flow heads' time
EIGHT_TO_ONE = {"franka_libero": 8.0, "agilex": 1.0}  # the authors' single-arm : dual-arm weights


def element(head: str, offset: float) -> float:
    """The head's loss of one element whose prediction is `offset` from its target: OFT's L1, the
    flow heads' squared velocity error (offset / (1 - t))^2."""
    return abs(offset) if head == "oft" else (offset / (1 - T)) ** 2


def two_robots(franka: float = 0.0, agilex: float = 0.0, inactive: float = float("nan")) -> torch.Tensor:
    """(2, 4, 20) layout chunks: the value on each row's active slots, `inactive` on the others (NaN:
    a mixture's unsupervised slots; a prediction holds anything there)."""
    actions = torch.full((2, 4, 20), inactive)
    actions[0][:, FRANKA.dim_mask] = franka
    actions[1][:, AGILEX.dim_mask] = agilex
    return actions


def predict(monkeypatch, policy, head_name: str, prediction: torch.Tensor) -> None:
    """Fix the head's output: OFT returns `prediction`; a flow head draws zero noise at t = 0.5 and
    returns the velocity whose clean estimate is `prediction` (every noise draw alike)."""
    head = policy.heads[head_name]
    if head_name == "oft":
        monkeypatch.setattr(type(head), "forward", lambda self, z, inputs=None: prediction)
        return
    monkeypatch.setattr(torch, "randn_like", torch.zeros_like)
    monkeypatch.setattr(head, "sample_time", lambda n, device: torch.full((n,), T))

    def velocity(x_t, t, context):
        clean = prediction.repeat(x_t.shape[0] // prediction.shape[0], 1, 1)
        return (clean - x_t) / (1 - t[:, None, None])

    monkeypatch.setattr(head, "velocity", velocity)


def losses(tiny_vlm, monkeypatch, head_name, target, prediction, sample_weights=(1.0, 1.0), pad=None, **fields):
    """(loss, per-sample losses) of forward on the two-robot batch under `fields`."""
    policy, pre = mixture_policy(tiny_vlm, [head_name], embodiment_loss_weights=EIGHT_TO_ONE, **fields)
    predict(monkeypatch, policy, head_name, prediction)
    batch = mixture_batch(pre, [0, 1], list(sample_weights))
    batch["action"] = target
    if pad is not None:
        batch["action_is_pad"] = pad
    torch.manual_seed(0)
    loss, info = policy.forward(batch)
    torch.manual_seed(0)
    per_sample, _ = policy.forward(batch, reduction="none")
    assert per_sample.mean().item() == pytest.approx(loss.item(), rel=1e-5)
    assert info[f"loss_{head_name}"] == pytest.approx(loss.item(), rel=1e-5)
    return loss.item(), per_sample.tolist()


@pytest.mark.parametrize("head_name", CONTINUOUS)
def test_batch_elements_divides_by_the_batchs_supervised_elements_with_weights_in_the_numerator(
        tiny_vlm, monkeypatch, head_name):
    prediction = two_robots(0.1, 0.2, inactive=5.0)
    f, a = element(head_name, 0.1), element(head_name, 0.2)
    loss, per_sample = losses(tiny_vlm, monkeypatch, head_name, two_robots(), prediction, wrap_loss=False)
    assert loss == pytest.approx((8 * 28 * f + 1 * 56 * a) / (28 + 56), rel=1e-5)
    assert per_sample == pytest.approx([2 * 8 * 28 * f / 84, 2 * 1 * 56 * a / 84], rel=1e-5)
    monkeypatch.undo()
    loss, per_sample = losses(tiny_vlm, monkeypatch, head_name, two_robots(), prediction, wrap_loss=False,
                              loss_normalization="per_sample")
    assert loss == pytest.approx((8 * f + 1 * a) / 2, rel=1e-5)
    assert per_sample == pytest.approx([8 * f, 1 * a], rel=1e-5)


@pytest.mark.parametrize("head_name", CONTINUOUS)
def test_eight_to_one_is_four_to_one_per_sample_over_batch_elements_and_eight_to_one_per_sample(
        tiny_vlm, monkeypatch, head_name):
    equal = two_robots(0.3, 0.3, inactive=5.0)  # the same error on every supervised element of both robots
    _, (franka, agilex) = losses(tiny_vlm, monkeypatch, head_name, two_robots(), equal, wrap_loss=False)
    assert franka / agilex == pytest.approx((8 * 28) / (1 * 56), rel=1e-5)  # 4 : 1
    monkeypatch.undo()
    _, (franka, agilex) = losses(tiny_vlm, monkeypatch, head_name, two_robots(), equal, wrap_loss=False,
                                 loss_normalization="per_sample")
    assert franka / agilex == pytest.approx(8 / 1, rel=1e-5)


@pytest.mark.parametrize("head_name", CONTINUOUS)
def test_padded_steps_are_trained_on_the_repeated_last_action_or_left_out(tiny_vlm, monkeypatch, head_name):
    # agilex's episode ends after step 1: steps 2 and 3 repeat its last action, as LeRobot pads
    target = two_robots(0.0, 0.5)
    prediction = two_robots(0.1, 0.7, inactive=5.0)
    prediction[1, 2:][:, AGILEX.dim_mask] = 0.8  # 0.3 from the repeated last action
    pad = torch.tensor([[False] * 4, [False, False, True, True]])
    f, a, p = element(head_name, 0.1), element(head_name, 0.2), element(head_name, 0.3)
    common = dict(pad=pad, wrap_loss=False)
    loss, _ = losses(tiny_vlm, monkeypatch, head_name, target, prediction, **common)
    assert loss == pytest.approx((8 * 28 * f + 1 * (28 * a + 28 * p)) / (28 + 56), rel=1e-5)
    monkeypatch.undo()
    loss, _ = losses(tiny_vlm, monkeypatch, head_name, target, prediction, supervise_padded_steps=False, **common)
    assert loss == pytest.approx((8 * 28 * f + 1 * 28 * a) / (28 + 28), rel=1e-5)
    monkeypatch.undo()
    loss, _ = losses(tiny_vlm, monkeypatch, head_name, target, prediction, loss_normalization="per_sample", **common)
    assert loss == pytest.approx((8 * f + 1 * (a + p) / 2) / 2, rel=1e-5)
    monkeypatch.undo()
    loss, _ = losses(tiny_vlm, monkeypatch, head_name, target, prediction, loss_normalization="per_sample",
                     supervise_padded_steps=False, **common)
    assert loss == pytest.approx((8 * f + 1 * a) / 2, rel=1e-5)


def joint_near_pi():
    """Agilex's joint slot 3 predicts 179 deg against -179 deg (raw 358 deg, wrapped 2 deg); its other
    13 slots miss by 0.2, franka's by 0.1. Agilex's 12 joint slots are its periodic ones."""
    target, prediction = two_robots(0.0, 0.0), two_robots(0.1, 0.2, inactive=5.0)
    target[1, :, 3], prediction[1, :, 3] = -179 * DEG, 179 * DEG
    assert AGILEX.periodic_mask.nonzero().flatten().tolist() == list(range(12))
    return target, prediction


@pytest.mark.parametrize("head_name", CONTINUOUS)
def test_wrap_form_on_a_joint_near_pi(tiny_vlm, monkeypatch, head_name):
    target, prediction = joint_near_pi()
    w = (8.0, 3.0)  # embodiment weights 8 : 1 times mixture weights 1 and 3
    f, a, j = element(head_name, 0.1), element(head_name, 0.2), element(head_name, 358 * DEG)
    blend = 0.5 * 2 * DEG + 0.5 * 358 * DEG  # 180 deg: the authors' 0.5 |wrapped| + 0.5 |raw|
    joints = 4 * 12  # agilex's supervised joint elements, the wrap term's own denominator

    # the authors' form: on OFT the blend replaces the L1 of the joint elements; the flow heads
    # keep their velocity loss and add 0.5 x the blend, averaged over the joint elements
    loss, _ = losses(tiny_vlm, monkeypatch, head_name, target, prediction, sample_weights=(1.0, 3.0))
    if head_name == "oft":
        expected = (w[0] * 28 * f + w[1] * (4 * blend + 52 * a)) / 84
    else:
        expected = (w[0] * 28 * f + w[1] * (4 * j + 52 * a)) / 84 + 0.5 * w[1] * (4 * blend + 44 * 0.2) / joints
    assert loss == pytest.approx(expected, rel=1e-5)
    monkeypatch.undo()

    # the paper's L_total = L_action + |delta_wrap| for every head: weight 1, wrapped residual only,
    # set field by field and by --policy.recipe=paper
    expected = (w[0] * 28 * f + w[1] * (4 * j + 52 * a)) / 84 + 1.0 * w[1] * (4 * 2 * DEG + 44 * 0.2) / joints
    for fields in (dict(wrap_form="added", wrap_loss_weight=1.0, wrap_blend=1.0), dict(recipe="paper")):
        loss, _ = losses(tiny_vlm, monkeypatch, head_name, target, prediction, sample_weights=(1.0, 3.0), **fields)
        assert loss == pytest.approx(expected, rel=1e-5), fields
        monkeypatch.undo()

    # our previous arithmetic: 0.5 x the blend added to every head, each sample's own means
    loss, _ = losses(tiny_vlm, monkeypatch, head_name, target, prediction, sample_weights=(1.0, 3.0),
                     wrap_form="added", loss_normalization="per_sample")
    agilex = (4 * j + 52 * a) / 56 + 0.5 * (4 * blend + 44 * 0.2) / joints
    assert loss == pytest.approx((w[0] * f + w[1] * agilex) / 2, rel=1e-5)


@pytest.mark.parametrize(("field", "value"), [("loss_normalization", "per_element"), ("wrap_form", "paper"),
                                              ("supervise_padded_steps", "yes")])
def test_bad_loss_settings_name_the_flag(tiny_vlm, field, value):
    with pytest.raises(VLActConfigError, match=rf"--policy.{field}: expected .* found '{value}'"):
        make_config(tiny_vlm, **{field: value})


def test_fast_reduces_over_the_batchs_tokens_with_weights_in_the_numerator(tiny_vlm, monkeypatch):
    """Equal logits over FAST's n tokens: every token (and end token) costs log n. Over batch elements
    the loss is sum_i w_i m_i log n / sum_i m_i (m_i: sample i's tokens + 1); per sample, mean_i w_i log n."""
    expected = {}
    for normalization in ("batch_elements", "per_sample"):
        policy, pre = mixture_policy(tiny_vlm, ["fast"], embodiment_loss_weights=EIGHT_TO_ONE, wrap_loss=False,
                                     loss_normalization=normalization)
        head = policy.heads["fast"]
        n = head.token_embeddings.shape[0]
        monkeypatch.setattr(head, "logits", lambda states: torch.zeros(*states.shape[:-1], n))
        batch = mixture_batch(pre, [0, 1], [1.0, 3.0])
        tokens = [len(row) + 1 for row in head.token_ids(policy.layout.targets(batch, 4))]
        w = (8.0 * 1.0, 1.0 * 3.0)
        expected["batch_elements"] = (w[0] * tokens[0] + w[1] * tokens[1]) * math.log(n) / sum(tokens)
        expected["per_sample"] = (w[0] + w[1]) / 2 * math.log(n)
        loss, info = policy.forward(batch)
        assert loss.item() == pytest.approx(expected[normalization], rel=1e-5), normalization
        assert info["loss_fast"] == pytest.approx(loss.item(), rel=1e-5)
        monkeypatch.undo()
