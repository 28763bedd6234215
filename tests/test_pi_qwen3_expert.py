"""The PI head's Qwen3 expert (the authors'): a Qwen3 language model's layers load into it, each
reported; at initialisation a layer computes exactly transformers' Qwen3 decoder layer; its
self-attention is causal by default; checkpoints restore without the language model; checkpoints
older than `pi_expert` rebuild the GELU expert."""

from __future__ import annotations

import json
import shutil

import pytest
import torch
from factories import TINY_HEADS, make_batch, make_config, make_policy, make_tiny_qwen3_lm
from lerobot.configs.policies import PreTrainedConfig
from test_pretraining import train_steps
from transformers import Qwen3ForCausalLM

from lerobot_vlact import VLActPolicy
from lerobot_vlact.policies.vlact.config_errors import VLActConfigError
from lerobot_vlact.policies.vlact.heads import PIHead, PIQwen3Head

# Per decoder layer, the tensors of a Qwen3 layer (transformers' names).
QWEN3_LAYER = ["input_layernorm.weight", "mlp.down_proj.weight", "mlp.gate_proj.weight", "mlp.up_proj.weight",
               "post_attention_layernorm.weight", "self_attn.k_norm.weight", "self_attn.k_proj.weight",
               "self_attn.o_proj.weight", "self_attn.q_norm.weight", "self_attn.q_proj.weight", "self_attn.v_proj.weight"]
NOT_PI = {k: v for k, v in TINY_HEADS.items() if not k.startswith("pi_")}  # pi sizes left at their defaults


@pytest.fixture
def qwen3_lm(tmp_path):
    folder = tmp_path / "qwen3_lm"
    return folder, make_tiny_qwen3_lm(folder)


def qwen3_policy(tiny_vlm, folder, **overrides):
    policy, pre, _ = make_policy(tiny_vlm, heads=["pi"], pi_expert_name_or_path=str(folder), **{**NOT_PI, **overrides})
    return policy, pre


def test_a_qwen3_lm_loads_into_the_expert_and_every_tensor_is_reported(tiny_vlm, qwen3_lm):
    folder, source = qwen3_lm
    policy, _ = qwen3_policy(tiny_vlm, folder)
    head = policy.heads["pi"]
    assert isinstance(head, PIQwen3Head)
    c = policy.config
    assert (c.pi_width, c.pi_depth, c.pi_heads, c.pi_kv_heads, c.pi_head_dim, c.pi_mlp_dim) == (32, 2, 4, 2, 8, 48)
    state = head.state_dict()
    for i in range(2):
        for name in QWEN3_LAYER:
            assert torch.equal(state[f"layers.{i}.{name}"], source[f"model.layers.{i}.{name}"]), (i, name)
    assert torch.equal(state["final_norm.weight"], source["model.norm.weight"])
    report = policy.head_init_report["pi"]
    expected = sorted([f"layers.{i}.{name}" for i in range(2) for name in QWEN3_LAYER] + ["final_norm.weight"])
    assert report["loaded"] == expected and len(expected) == 2 * 11 + 1
    assert report["unused"] == ["model.embed_tokens.weight"]  # lm_head is tied to it
    assert report["initialised"] == sorted(set(state) - set(expected))
    assert "layers.1.cross_attn.o_proj.weight" in report["initialised"]
    assert "layers.0.input_layernorm.modulation.weight" in report["initialised"]
    assert policy.config.pi_qwen3_config["num_key_value_heads"] == 2


def test_at_initialisation_an_expert_layer_is_the_qwen3_decoder_layer(tiny_vlm, qwen3_lm):
    folder, _ = qwen3_lm
    policy, _ = qwen3_policy(tiny_vlm, folder)
    head = policy.heads["pi"]
    reference = Qwen3ForCausalLM.from_pretrained(folder, attn_implementation="sdpa").model  # as the authors load it
    g = torch.Generator().manual_seed(0)
    x, cond = torch.randn(2, 4, 32, generator=g), torch.randn(2, 32, generator=g)
    z = torch.randn(2, 6, policy.backbone.hidden_size, generator=g)
    z_mask = torch.ones(2, 6, dtype=torch.long)
    positions = torch.arange(4).expand(2, -1)
    cos, sin = reference.rotary_emb(x, positions)
    assert all(torch.equal(a, b) for a, b in zip(head.rotary(x, positions), (cos, sin)))
    context = head.context(z, z_mask, None)
    with torch.no_grad():
        for i in range(2):
            ours = head.layers[i](x, cond, context["kv"][i], z_mask, cos, sin)
            theirs = reference.layers[i](x, attention_mask=None, position_embeddings=(cos, sin))
            torch.testing.assert_close(ours, theirs, rtol=0, atol=0)
        ours = head.final_norm(x, cond)
        torch.testing.assert_close(ours, reference.norm(x), rtol=0, atol=0)


def perturbed_velocities(policy, j: int):
    """The head's velocity for a chunk and for the same chunk with action token j changed."""
    head = policy.heads["pi"]
    g = torch.Generator().manual_seed(0)
    for param in head.parameters():  # as after training: zero-initialised outputs open
        param.data = 0.1 * torch.randn(param.shape, generator=g)
    z = torch.randn(2, 6, policy.backbone.hidden_size, generator=g)
    context = head.context(z, torch.ones(2, 6), None)
    x_t, t = torch.randn(2, 4, 7, generator=g), torch.tensor([0.3, 0.8])
    changed = x_t.clone()
    changed[:, j] += 1.0
    with torch.no_grad():
        return head.velocity(x_t, t, context), head.velocity(changed, t, context)


def test_self_attention_is_causal_by_default_and_bidirectional_without(tiny_vlm):
    policy, _, _ = make_policy(tiny_vlm, heads=["pi"], **TINY_HEADS)
    assert policy.config.pi_expert == "qwen3" and policy.config.pi_causal is True
    before, after = perturbed_velocities(policy, j=2)
    assert torch.equal(before[:, :2], after[:, :2])  # tokens 0 and 1 never see token 2
    assert (before[:, 2:] - after[:, 2:]).abs().amin(dim=-1).gt(0).all()
    policy, _, _ = make_policy(tiny_vlm, heads=["pi"], pi_causal=False, **TINY_HEADS)
    before, after = perturbed_velocities(policy, j=2)
    assert (before[:, :2] - after[:, :2]).abs().amin(dim=-1).gt(0).all()


def test_a_restored_checkpoint_needs_no_language_model_and_acts_the_same(tiny_vlm, qwen3_lm, tmp_path):
    folder, _ = qwen3_lm
    policy, pre = qwen3_policy(tiny_vlm, folder)
    policy.save_pretrained(tmp_path / "ckpt")
    shutil.rmtree(folder)
    restored = VLActPolicy.from_pretrained(tmp_path / "ckpt")
    assert restored.head_init_report == {}  # nothing was read from pi_expert_name_or_path
    assert restored.config.pi_qwen3_config == policy.config.pi_qwen3_config
    for key, value in policy.state_dict().items():
        assert torch.equal(value, restored.state_dict()[key]), key
    policy.eval()
    obs = pre(make_batch(with_action=False))
    noise = torch.randn(2, 4, 7)
    assert torch.equal(policy.predict_action_chunk(obs, noise=noise), restored.predict_action_chunk(obs, noise=noise))


def test_a_fresh_pi_head_on_a_pretrained_backbone_takes_the_language_model(tiny_vlm, qwen3_lm, tmp_path):
    folder, source = qwen3_lm
    pretrained, _, _ = make_policy(tiny_vlm, heads=["oft"], **TINY_HEADS)
    pretrained.save_pretrained(tmp_path / "ckpt")
    config = make_config(tiny_vlm, heads=["pi"], reset_heads=True, pi_expert_name_or_path=str(folder),
                         vlm_config=pretrained.config.vlm_config, vlm_image_mean=[0.5] * 3, vlm_image_std=[0.5] * 3,
                         **NOT_PI)
    tuned = VLActPolicy.from_pretrained(tmp_path / "ckpt", config=config)
    assert len(tuned.head_init_report["pi"]["loaded"]) == 2 * 11 + 1
    assert torch.equal(tuned.heads["pi"].layers[1].mlp.up_proj.weight, source["model.layers.1.mlp.up_proj.weight"])


def gelu_checkpoint(tiny_vlm, path, drop_fields: bool):
    """A GELU-expert checkpoint; `drop_fields`: its config.json as written before the Qwen3 expert existed."""
    policy, _, _ = make_policy(tiny_vlm, heads=["pi"], pi_expert="gelu", **TINY_HEADS)
    policy.save_pretrained(path)
    stored = json.loads((path / "config.json").read_text())
    assert stored["pi_expert"] == "gelu"
    if drop_fields:
        for key in ("pi_expert", "pi_kv_heads", "pi_head_dim", "pi_expert_name_or_path", "pi_causal", "pi_qwen3_config"):
            del stored[key]
        (path / "config.json").write_text(json.dumps(stored))
    return policy


def test_a_checkpoint_older_than_the_field_rebuilds_its_gelu_expert(tiny_vlm, tmp_path):
    policy = gelu_checkpoint(tiny_vlm, tmp_path, drop_fields=True)
    assert PreTrainedConfig.from_pretrained(tmp_path).pi_expert is None  # unset, not "qwen3"
    restored = VLActPolicy.from_pretrained(tmp_path)
    assert restored.config.pi_expert == "gelu" and type(restored.heads["pi"]) is PIHead
    for key, value in policy.state_dict().items():
        assert torch.equal(value, restored.state_dict()[key]), key


def test_a_gelu_checkpoint_with_the_field_reloads_gelu(tiny_vlm, tmp_path):
    gelu_checkpoint(tiny_vlm, tmp_path, drop_fields=False)
    assert type(VLActPolicy.from_pretrained(tmp_path).heads["pi"]) is PIHead


def test_bad_expert_settings_name_the_flag(tiny_vlm, tmp_path):
    with pytest.raises(VLActConfigError, match=r"--policy.pi_expert: expected one of \['qwen3', 'gelu'\], found 'gemma'"):
        make_config(tiny_vlm, pi_expert="gemma")
    with pytest.raises(ValueError, match=r"--policy.pi_kv_heads: expected a divisor of --policy.pi_heads=4, found 3"):
        make_policy(tiny_vlm, heads=["pi"], **{**TINY_HEADS, "pi_kv_heads": 3})
    with pytest.raises(FileNotFoundError, match=r"--policy.pi_expert_name_or_path: expected a Qwen3 model folder or hub id, found '/no/such/qwen3'"):
        make_policy(tiny_vlm, heads=["pi"], pi_expert_name_or_path="/no/such/qwen3", **NOT_PI)
    (tmp_path / "config.json").write_text(json.dumps({"model_type": "gemma3_text"}))
    with pytest.raises(ValueError, match=r"--policy.pi_expert_name_or_path: expected a Qwen3 language model .* found 'gemma3_text'"):
        make_policy(tiny_vlm, heads=["pi"], pi_expert_name_or_path=str(tmp_path), **NOT_PI)
    with pytest.raises(ValueError, match=r"--policy.pi_expert_name_or_path: the gelu expert has no pretrained layers"):
        make_policy(tiny_vlm, heads=["pi"], pi_expert="gelu", pi_expert_name_or_path=str(tmp_path), **TINY_HEADS)
    policy, _, _ = make_policy(tiny_vlm, heads=["pi"], **TINY_HEADS)
    with pytest.raises(ValueError, match=r"--policy.pi_depth: expected 2, the num_hidden_layers of the expert .* found 3"):
        VLActPolicy(make_config(tiny_vlm, heads=["pi"], pi_qwen3_config=policy.config.pi_qwen3_config,
                                **{**TINY_HEADS, "pi_depth": 3}))


def test_the_qwen3_pi_head_fits_one_batch(tiny_vlm):
    policy, pre, _ = make_policy(tiny_vlm, heads=["pi"], flow_noise_draws=8, **TINY_HEADS)
    losses = [info["loss_pi"] for info in train_steps(policy, pre(make_batch()), 100, lr=2e-3)]
    first, last = losses[0], sum(losses[-10:]) / 10  # flow losses are noisy per step
    assert last < 0.2 * first, (first, last)
