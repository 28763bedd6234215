"""Loss weights mean what they say, for every head.

Paper: each sample is supervised only on its embodiment's active dims; L_total = L_action + L_wrap
for every head (appendix "Unified Joint Space and Wrap-Aware Loss"). The tests that assert the
per-sample arithmetic set it (`loss_normalization="per_sample"`, `wrap_form="added"`,
`supervise_padded_steps=False`): each sample's loss is the mean over its own supervised elements
(+ the wrap term on its joints), and the batch loss is the mean over samples of (mixture weight x
embodiment loss weight x sample loss). The authors' arithmetic (the defaults) is in
tests/test_loss_arithmetic.py.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from factories import TINY_HEADS, make_batch, make_config, make_stats

from lerobot_vlact import VLActPolicy, make_vlact_pre_post_processors
from lerobot_vlact.embodiments import get_embodiment
from lerobot_vlact.policies.vlact.heads import CONTINUOUS_HEADS, HEAD_NAMES

DEG = math.pi / 180
HEADS = list(HEAD_NAMES)
CONTINUOUS = list(CONTINUOUS_HEADS)  # the wrap term applies
FRANKA, AGILEX = get_embodiment("franka_libero"), get_embodiment("agilex")


def mixture_policy(tiny_vlm, heads, **overrides):
    torch.manual_seed(0)
    config = make_config(tiny_vlm, heads=list(heads), mixture_embodiments=[FRANKA.spec(), AGILEX.spec()],
                         dataset_fps=20.0, **{**TINY_HEADS, **overrides})
    config.output_features["action"] = type(config.output_features["action"])(config.output_features["action"].type, (20,))
    policy = VLActPolicy(config)
    pre, _ = make_vlact_pre_post_processors(config, {**make_stats(), "action": {"mean": torch.zeros(20), "std": torch.ones(20)}})
    return policy, pre


def mixture_batch(pre, ids: list[int], weights: list[float], seed=0, ones=False):
    """A preprocessed mixture batch: layout actions NaN outside each embodiment's slots."""
    g = torch.Generator().manual_seed(seed)
    raw = make_batch(len(ids), seed)
    actions = torch.ones(len(ids), 4, 20) if ones else torch.randn(len(ids), 4, 20, generator=g)
    for row, eid in enumerate(ids):
        actions[row, :, ~(FRANKA, AGILEX)[eid].dim_mask] = float("nan")
    raw["action"] = actions
    raw["observation.vlact_embodiment"] = torch.tensor(ids, dtype=torch.float32)[:, None]
    raw["observation.vlact_sample_weight"] = torch.tensor(weights)[:, None]
    return pre(raw)


def constant_error(monkeypatch, policy, head_name) -> float:
    """With targets 1 on every active slot, the head predicts 2 everywhere: each element's error is 1
    (L1 for OFT; for the flow heads the noise is 0, so the target velocity is 1 and v = 2). FAST's
    logits are made equal over its n tokens: each token's cross-entropy is log(n). Returns that
    per-element error."""
    head = policy.heads[head_name]
    if head_name == "fast":
        monkeypatch.setattr(head, "logits", lambda states: torch.zeros(*states.shape[:-1], head.token_embeddings.shape[0]))
        return math.log(head.token_embeddings.shape[0])
    if head_name == "oft":
        monkeypatch.setattr(type(head), "forward", lambda self, z, inputs=None: torch.full((z.shape[0], 4, 20), 2.0))
    else:
        monkeypatch.setattr(torch, "randn_like", torch.zeros_like)
        monkeypatch.setattr(head, "velocity", lambda x_t, t, ctx: torch.full_like(x_t, 2.0))
    return 1.0


@pytest.mark.parametrize("head_name", HEADS)
def test_each_embodiment_gets_its_weight_whatever_its_dims_and_the_batch_mix(tiny_vlm, monkeypatch, head_name):
    policy, pre = mixture_policy(tiny_vlm, [head_name], wrap_loss=False, loss_normalization="per_sample")
    unit = constant_error(monkeypatch, policy, head_name)
    # Per-frame weights as vlact-build-mixture writes them for sources of weight 2 : 1 and
    # 300 : 100 kept frames (w / sum(w) * N / n), under LeRobot's uniform sampling.
    n_franka, n_agilex = 300, 100
    w_franka, w_agilex = 2 / 3 * 400 / n_franka, 1 / 3 * 400 / n_agilex
    rng = np.random.default_rng(0)
    contributions = {0: [], 1: []}
    for draw in range(6):  # batches of every mix, drawn as LeRobot's uniform sampler would
        ids = (rng.integers(0, n_franka + n_agilex, 8) >= n_franka).astype(int).tolist()
        weights = [w_agilex if i else w_franka for i in ids]
        per_sample, _ = policy.forward(mixture_batch(pre, ids, weights, seed=draw, ones=True), reduction="none")
        for eid in (0, 1):
            contributions[eid] += (per_sample[torch.tensor(ids) == eid] / unit).tolist()
    # a 14-dim sample counts as much as a 7-dim one: its contribution is its weight
    assert np.allclose(contributions[0], w_franka) and np.allclose(contributions[1], w_agilex)
    # so in expectation over uniform draws the embodiments' shares of the loss are 2 : 1
    expected_share = (n_franka * np.mean(contributions[0])) / (n_agilex * np.mean(contributions[1]))
    assert expected_share == pytest.approx(2.0, rel=0.05)
    # a batch of one embodiment: its loss is its weight, not normalised away
    only_agilex, _ = policy.forward(mixture_batch(pre, [1, 1], [w_agilex, w_agilex], ones=True))
    assert only_agilex.item() == pytest.approx(w_agilex * unit, rel=1e-5)


@pytest.mark.parametrize("head_name", HEADS)
def test_embodiment_loss_weights_scale_a_one_embodiment_batch(tiny_vlm, monkeypatch, head_name):
    losses = {}
    for weights in ({}, {"franka_libero": 8.0, "agilex": 1.0}):
        policy, pre = mixture_policy(tiny_vlm, [head_name], wrap_loss=False, embodiment_loss_weights=weights)
        constant_error(monkeypatch, policy, head_name)
        losses[bool(weights)] = policy.forward(mixture_batch(pre, [0, 0], [1.0, 1.0], ones=True))[0].item()
        monkeypatch.undo()
    assert losses[True] == pytest.approx(8.0 * losses[False], rel=1e-5)


@pytest.mark.parametrize("head_name", HEADS)
def test_reduction_none_gives_weighted_per_sample_losses_whose_mean_is_the_loss(tiny_vlm, head_name):
    policy, pre = mixture_policy(tiny_vlm, [head_name])
    batch = mixture_batch(pre, [0, 1, 1], [2.0, 0.5, 1.0])
    torch.manual_seed(1)
    loss, info = policy.forward(batch)
    torch.manual_seed(1)
    per_sample, _ = policy.forward(batch, reduction="none")
    assert per_sample.shape == (3,)
    assert per_sample.mean().item() == pytest.approx(loss.item(), rel=1e-6)
    assert info[f"loss_{head_name}"] == pytest.approx(loss.item(), rel=1e-6)


def wrap_loss(tiny_vlm, monkeypatch, head_name, slot, weight, blend, sample_weight=1.0) -> float:
    """The head's loss for one sample predicting 179 deg against a -179 deg target on `slot` only,
    minus the head's base loss (for OFT the base is |raw| = 358 deg, computed here separately)."""
    policy, pre = mixture_policy(tiny_vlm, [head_name], flow_noise_draws=1, wrap_loss_weight=weight,
                                 wrap_blend=blend, wrap_min_t=0.0, wrap_form="added", loss_normalization="per_sample")
    head = policy.heads[head_name]
    target = torch.full((1, 4, 20), float("nan"))
    target[..., slot] = -179 * DEG
    prediction = torch.zeros(1, 4, 20)
    prediction[..., slot] = 179 * DEG
    batch = mixture_batch(pre, [1], [sample_weight])
    batch["action"] = target
    if head_name == "oft":
        monkeypatch.setattr(type(head), "forward", lambda self, z, inputs=None: prediction)
        total = policy.forward(batch)[0].item()
        return total - sample_weight * 358 * DEG
    monkeypatch.setattr(head, "sample_time", lambda n, device: torch.full((n,), 0.5))
    # v such that the one-step clean estimate x_t + (1 - t) v equals the prediction
    monkeypatch.setattr(head, "velocity", lambda x_t, t, ctx: (prediction - x_t) / (1 - t[:, None, None]))
    torch.manual_seed(0)
    total = policy.forward(batch)[0].item()
    head.wrap = None
    torch.manual_seed(0)
    return total - policy.forward(batch)[0].item()


@pytest.mark.parametrize("head_name", CONTINUOUS)
def test_wrap_term_is_the_papers_equation_on_top_of_the_base_loss(tiny_vlm, monkeypatch, head_name):
    # weight 1, blend 1: L_total = L_action + |((a_hat - a) + pi) mod 2pi - pi|: 2 degrees
    assert wrap_loss(tiny_vlm, monkeypatch, head_name, 3, 1.0, 1.0) == pytest.approx(2 * DEG, rel=1e-3)
    monkeypatch.undo()
    # the authors' defaults: 0.5 * (0.5 |wrapped| + 0.5 |raw|)
    assert wrap_loss(tiny_vlm, monkeypatch, head_name, 3, 0.5, 0.5) == pytest.approx(0.5 * (DEG + 179 * DEG), rel=1e-3)
    monkeypatch.undo()
    # it scales with the sample's weight
    assert wrap_loss(tiny_vlm, monkeypatch, head_name, 3, 1.0, 1.0, sample_weight=3.0) == pytest.approx(6 * DEG, rel=1e-3)


def test_wrap_term_is_absent_on_non_periodic_dims(tiny_vlm, monkeypatch):
    assert wrap_loss(tiny_vlm, monkeypatch, "oft", 18, 1.0, 1.0) == pytest.approx(0.0, abs=1e-6)


def test_inactive_slots_and_cleaned_steps_give_zero_loss_and_zero_gradient(tiny_vlm):
    policy, pre = mixture_policy(tiny_vlm, ["oft"], supervise_padded_steps=False)
    batch = mixture_batch(pre, [0, 1], [1.0, 1.0])
    batch["action"][1, 2, :] = float("nan")  # an agilex step removed by cleaning
    loss, _ = policy.forward(batch)
    assert torch.isfinite(loss)
    changed = dict(batch, action=batch["action"].clone())
    changed["action"][0, :, :12] = 50.0  # the franka sample's unused slots hold anything
    assert torch.equal(policy.forward(changed)[0], loss)
    out = policy.heads["oft"].mlp[-1]
    only_franka = dict(batch, action_is_pad=torch.tensor([[False] * 4, [True] * 4]))
    policy.zero_grad()
    policy.forward(only_franka)[0].backward()
    inactive = ~FRANKA.dim_mask
    assert torch.count_nonzero(out.weight.grad[inactive]) == 0 and torch.count_nonzero(out.bias.grad[inactive]) == 0
    assert torch.count_nonzero(out.weight.grad[FRANKA.dim_mask]) > 0
    all_padded = dict(batch, action_is_pad=torch.ones_like(batch["action_is_pad"]))
    zero, _ = policy.forward(all_padded)
    assert torch.isfinite(zero) and zero.item() == 0.0


@pytest.mark.subprocess
@pytest.mark.libero
def test_lerobot_sample_weighting_trains_vlact(tiny_vlm, libero_demo, tmp_path):
    """Stock lerobot-train with --sample_weighting calls forward(batch, reduction="none")."""
    from factories import run, train_command

    log = run(train_command(tiny_vlm, libero_demo, tmp_path / "run", "--sample_weighting.type=uniform", steps=3,
                            hidden=32))
    steps = [line for line in log.splitlines() if " loss:" in line and "loss_oft:" in line]
    assert len(steps) == 3 and "sample_weight_" in log
