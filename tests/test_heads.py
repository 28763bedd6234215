"""Multi-head co-supervision: OFT, PI and GR00T on one backbone pass, and fresh-head fine-tuning."""

from __future__ import annotations

import pytest
import torch
from factories import TINY_HEADS, adamw, make_batch, make_config, make_stats

from lerobot_vlact import VLActPolicy, make_vlact_pre_post_processors
from lerobot_vlact.policies.vlact.config_errors import VLActConfigError
from lerobot_vlact.policies.vlact import backbone as backbone_module
from lerobot_vlact.policies.vlact.heads import FLOW_HEADS, HEAD_NAMES, HeadInputs

HEAD_SETS = [[name] for name in HEAD_NAMES] + [list(HEAD_NAMES)]


def build(tiny_vlm, heads, seed=0, **overrides):
    torch.manual_seed(seed)
    config = make_config(tiny_vlm, heads=heads, **{**TINY_HEADS, **overrides})
    policy = VLActPolicy(config)
    pre, _ = make_vlact_pre_post_processors(config, make_stats())
    return policy, pre


def sample_error(policy, batch, noise) -> dict[str, float]:
    z, z_mask = policy._encode(batch)
    inputs = policy._head_inputs(batch, policy.layout.targets(batch, policy.config.chunk_size).embodiment_id)
    return {
        name: (policy._sample(head, batch, z, z_mask, inputs, noise=noise) - batch["action"]).abs().mean().item()
        for name, head in policy.heads.items()
    }


@pytest.mark.slow
@pytest.mark.parametrize("heads", HEAD_SETS, ids="+".join)
def test_heads_overfit_one_batch_and_flow_samples_approach_targets(tiny_vlm, heads):
    policy, pre = build(tiny_vlm, heads, flow_noise_draws=8)
    batch = pre(make_batch())
    noise = torch.randn(2, 4, 7, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        error_before = sample_error(policy, batch, noise)
    optimizer = adamw(policy, 2e-3)
    history = []
    for _ in range(500):
        loss, info = policy.forward(batch)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        history.append(info)
    for name in heads:
        first = history[0][f"loss_{name}"]
        last = sum(h[f"loss_{name}"] for h in history[-10:]) / 10  # flow losses are noisy per step
        assert last < 0.1 * first, (name, first, last)
    with torch.no_grad():
        error_after = sample_error(policy, batch, noise)
    for name in set(heads) & set(FLOW_HEADS):
        assert error_after[name] < 0.2 * error_before[name], (name, error_before[name], error_after[name])


def count_backbone_calls(monkeypatch) -> list:
    calls = []
    original = backbone_module.QwenVLBackbone.forward
    monkeypatch.setattr(
        backbone_module.QwenVLBackbone, "forward", lambda self, *a: calls.append(1) or original(self, *a)
    )
    return calls


def test_backbone_runs_once_per_step_and_once_per_chunk(tiny_vlm, monkeypatch):
    policy, pre = build(tiny_vlm, list(HEAD_NAMES), flow_noise_draws=3, flow_steps=10)
    batch = pre(make_batch())
    calls = count_backbone_calls(monkeypatch)
    loss, info = policy.forward(batch)
    loss.backward()
    assert len(calls) == 1
    assert set(info) == {f"loss_{name}" for name in HEAD_NAMES}
    for head in HEAD_NAMES:  # FAST: its prompt pass once, then its decoding steps through the KV cache
        policy.config.inference_head = head
        calls.clear()
        policy.predict_action_chunk(batch)
        assert len(calls) == 1


def test_total_loss_is_the_weighted_sum(tiny_vlm):
    policy, pre = build(tiny_vlm, ["oft", "pi"], head_loss_weights={"pi": 0.5})
    batch = pre(make_batch())
    torch.manual_seed(3)
    total, info = policy.forward(batch)
    assert total.item() == pytest.approx(info["loss_oft"] + 0.5 * info["loss_pi"], rel=1e-6)


@pytest.mark.parametrize("head", HEAD_NAMES)
def test_each_head_alone_sends_gradient_into_the_backbone(tiny_vlm, head):
    policy, pre = build(tiny_vlm, [head])
    batch = pre(make_batch())
    optimizer = torch.optim.SGD(policy.get_optim_params(), lr=0.1)
    for _ in range(2):  # zero-initialised cross-attention outputs open up after one update
        optimizer.zero_grad()
        policy.forward(batch)[0].backward()
        optimizer.step()
    top_layer = policy.backbone.vlm.model.language_model.layers[-1]
    grads = [p.grad for p in top_layer.parameters()]
    assert all(g is not None for g in grads) and sum(g.abs().sum() for g in grads) > 0


@pytest.mark.parametrize("head", FLOW_HEADS)
def test_padded_latent_positions_do_not_change_flow_heads(tiny_vlm, head):
    policy, _ = build(tiny_vlm, [head])
    flow = policy.heads[head]
    g = torch.Generator().manual_seed(0)
    for param in flow.parameters():  # as after training: zero-initialised gates and outputs open
        param.data = 0.1 * torch.randn(param.shape, generator=g)
    z = torch.randn(2, 9, policy.backbone.hidden_size, generator=g)
    z_mask = torch.ones(2, 9, dtype=torch.long)
    z_mask[0, :4] = 0  # left padding of the shorter prompt
    inputs = HeadInputs(state=torch.randn(2, 8, generator=g))
    x_t, t = torch.randn(2, 4, 7, generator=g), torch.tensor([0.3, 0.7])
    reference = flow.velocity(x_t, t, flow.context(z, z_mask, inputs))
    z_changed = z.clone()
    z_changed[0, :4] = 1e3 * torch.randn(4, z.shape[-1], generator=g)
    changed = flow.velocity(x_t, t, flow.context(z_changed, z_mask, inputs))
    assert torch.equal(reference, changed)
    z_changed[0, 5] += 1.0  # a real token does matter
    assert not torch.equal(reference, flow.velocity(x_t, t, flow.context(z_changed, z_mask, inputs)))


@pytest.mark.parametrize("heads", HEAD_SETS, ids="+".join)
def test_save_load_round_trip_is_exact_for_every_head_set(tiny_vlm, heads, tmp_path):
    policy, pre = build(tiny_vlm, heads)
    policy.save_pretrained(tmp_path)
    restored = VLActPolicy.from_pretrained(tmp_path)
    for key, value in policy.state_dict().items():
        assert torch.equal(value, restored.state_dict()[key]), key
    policy.eval()
    obs = pre(make_batch(with_action=False))
    noise = torch.randn(2, 4, 7)
    for head in heads:
        policy.config.inference_head = restored.config.inference_head = head
        assert torch.equal(policy.predict_action_chunk(obs, noise=noise), restored.predict_action_chunk(obs, noise=noise))


def test_head_swap_keeps_the_backbone_and_reports_every_dropped_key(tiny_vlm, tmp_path):
    pretrained, _ = build(tiny_vlm, list(HEAD_NAMES))
    pretrained.save_pretrained(tmp_path)
    config = make_config(tiny_vlm, heads=["pi"], reset_heads=True, vlm_config=pretrained.config.vlm_config,
                         vlm_image_mean=[0.5] * 3, vlm_image_std=[0.5] * 3, **TINY_HEADS)
    # A new robot: 14-dim actions instead of 7.
    config.output_features["action"] = type(config.output_features["action"])(
        config.output_features["action"].type, (14,)
    )
    torch.manual_seed(123)
    tuned = VLActPolicy.from_pretrained(tmp_path, config=config)
    torch.manual_seed(123)
    fresh = VLActPolicy(make_config(tiny_vlm, heads=["pi"], **TINY_HEADS, output_features=config.output_features))

    report = tuned.load_report
    saved_head_keys = sorted(k for k in pretrained.state_dict() if k.startswith("heads."))
    assert report["dropped"] == saved_head_keys
    assert report["initialised"] == sorted(k for k in tuned.state_dict() if k.startswith("heads."))
    for key, value in pretrained.state_dict().items():
        if key.startswith("backbone."):
            assert torch.equal(value, tuned.state_dict()[key]), key
    for key, value in tuned.state_dict().items():
        if key.startswith("heads."):
            assert torch.equal(value, fresh.state_dict()[key]), key
    assert tuned.heads["pi"].action_out.out_features == 14
    assert tuned.config.reset_heads is False  # this run's own checkpoints reload their heads


def test_loading_a_head_of_another_shape_suggests_reset_heads(tiny_vlm, tmp_path):
    pretrained, _ = build(tiny_vlm, ["oft"])
    pretrained.save_pretrained(tmp_path)
    config = make_config(tiny_vlm, vlm_config=pretrained.config.vlm_config,
                         vlm_image_mean=[0.5] * 3, vlm_image_std=[0.5] * 3, **TINY_HEADS)
    config.output_features["action"] = type(config.output_features["action"])(
        config.output_features["action"].type, (14,)
    )
    with pytest.raises(RuntimeError, match=r"--policy.reset_heads=true.*heads\.oft\.mlp\.6\.weight: checkpoint \(7, 64\), policy \(14, 64\)"):
        VLActPolicy.from_pretrained(tmp_path, config=config)


def test_head_config_errors(tiny_vlm):
    with pytest.raises(VLActConfigError, match=r"--policy.heads: expected a non-empty subset .* found \['oft', 'diffusion'\]"):
        make_config(tiny_vlm, heads=["oft", "diffusion"])
    with pytest.raises(VLActConfigError, match=r"--policy.inference_head: expected one of \['oft'\], found 'pi'"):
        make_config(tiny_vlm, inference_head="pi")
    with pytest.raises(VLActConfigError, match=r"--policy.head_loss_weights: expected keys among heads"):
        make_config(tiny_vlm, head_loss_weights={"gr00t": 1.0})


def routed_by_masks(layer, x, ids):
    """The former routing, as reference: each embodiment present runs its own Linear on its rows."""
    out = x.new_zeros(*x.shape[:-1], layer.out_features)
    for eid in ids.unique().tolist():
        rows = ids == eid
        out[rows] = torch.nn.functional.linear(x[rows], layer.weight[eid], layer.bias[eid])
    return out


def test_gathered_embodiment_projections_equal_per_embodiment_routing():
    from lerobot_vlact.policies.vlact.heads.embodiment_linear import EmbodimentLinear

    torch.manual_seed(0)
    layer = EmbodimentLinear(4, 7, 16)
    layer.bias.data.normal_()
    ids = torch.tensor([3, 0, 3, 1, 0])
    for x in (torch.randn(5, 9, 7), torch.randn(5, 7)):  # action tokens (B, T, in), state (B, in)
        torch.testing.assert_close(layer(x, ids), routed_by_masks(layer, x, ids), atol=1e-6, rtol=1e-6)


def test_conditioned_gr00t_projections_route_per_sample_and_absent_ones_get_zero_gradient(tiny_vlm):
    from pathlib import Path

    from lerobot_vlact.embodiments import get_embodiment

    so100 = str(Path(__file__).resolve().parents[1] / "configs/embodiments/so100_joints.yaml")
    table = [get_embodiment(n) for n in ("franka_libero", "agilex", so100)]
    policy, pre = build(tiny_vlm, ["gr00t"], mixture_embodiments=[e.spec() for e in table], dataset_fps=10.0,
                        gr00t_embodiment_conditioning=True, gr00t_use_state=True,
                        output_features={"action": make_config(tiny_vlm).output_features["action"].__class__(
                            make_config(tiny_vlm).output_features["action"].type, (20,))})
    assert policy.heads["gr00t"].action_in.weight.shape[0] == 3  # one projection per embodiment of the table
    raw = make_batch()
    raw["action"] = torch.randn(2, 4, 20)
    raw["observation.vlact_embodiment"] = torch.tensor([[0.0], [2.0]])
    raw["observation.vlact_sample_weight"] = torch.ones(2, 1)
    batch = pre(raw)
    loss, _ = policy.forward(batch)
    loss.backward()
    head = policy.heads["gr00t"]
    for layer in (head.action_in, head.state_in, head.action_out):
        grad = layer.weight.grad
        assert grad[0].abs().sum() > 0 and grad[2].abs().sum() > 0
        assert torch.count_nonzero(grad[1]) == 0 and torch.count_nonzero(layer.bias.grad[1]) == 0
    z, z_mask = policy._encode(batch)
    noise = torch.randn(2, 4, 20)
    routed = head.sample(z, z_mask, policy._head_inputs(batch, torch.tensor([0, 2])), noise=noise)
    same_first = head.sample(z, z_mask, policy._head_inputs(batch, torch.tensor([0, 0])), noise=noise)
    torch.testing.assert_close(routed[0], same_first[0], atol=1e-5, rtol=0)  # row 0 kept its projection
    assert (routed[1] - same_first[1]).abs().max() > 1e-3  # row 1 switched projections


def test_oft_reads_the_state_only_when_asked_and_names_a_missing_state(tiny_vlm):
    plain, pre = build(tiny_vlm, ["oft"])
    assert plain.heads["oft"].state_in is None  # the paper's OFT: queries only
    policy, pre = build(tiny_vlm, ["oft"], oft_use_state=True)
    assert policy.heads["oft"].state_in.weight.shape == (1, 64, 8)  # (embodiments, backbone width, state dim)
    batch = pre(make_batch())
    with torch.no_grad():
        z, z_mask = policy._encode(batch)
        ids = torch.zeros(2, dtype=torch.long)
        head = policy.heads["oft"]
        chunk = head.sample(z, z_mask, HeadInputs(state=batch["observation.state"], embodiment_id=ids))
        moved = head.sample(z, z_mask, HeadInputs(state=batch["observation.state"] + 1.0, embodiment_id=ids))
        assert (chunk - moved).abs().max() > 1e-4  # the prediction depends on the state
        by_hand = head.mlp(z[:, head.query_positions] + head.state_in(batch["observation.state"], ids)[:, None])
        torch.testing.assert_close(chunk, by_hand)  # state projected and added to every query state
        with pytest.raises(KeyError, match="oft_use_state.*'observation.state'"):
            head.sample(z, z_mask, HeadInputs(state=None, embodiment_id=ids))
    loss, _ = policy.forward(batch)
    loss.backward()
    assert policy.heads["oft"].state_in.weight.grad.abs().sum() > 0
