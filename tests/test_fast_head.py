"""The FAST head: action tokens as new vocabulary ids, their cross-entropy in the shared backbone pass,
greedy decoding through the KV cache, the undecodable fallback, and its tokenizer in the checkpoint."""

from __future__ import annotations

import json
import logging
import math

import numpy as np
import pytest
import torch
from factories import TINY_HEADS, adamw, make_batch, make_config, make_policy

from lerobot_vlact import VLActPolicy
from lerobot_vlact.policies.vlact.heads.fast_tokenizer import UNDECODABLE

ALL = ["oft", "pi", "gr00t", "fast"]


def training_pass(policy, batch):
    """(z, z_mask, inputs, appended ids) of the policy's training pass of `batch`."""
    targets = policy.layout.targets(batch, policy.config.chunk_size)
    inputs = policy._head_inputs(batch, targets.embodiment_id)
    z, z_mask, inputs = policy._encode_for_training(batch, targets, inputs)
    return z, z_mask, inputs, policy.heads["fast"].token_ids(targets), targets


def rows_of(batch: dict, rows: slice) -> dict:
    """The samples `rows` of a preprocessed batch (tensors and per-sample lists; the rest as is)."""
    size = len(batch["task"])
    return {k: v[rows] if isinstance(v, (torch.Tensor, list, tuple)) and len(v) == size else v for k, v in batch.items()}


@pytest.mark.parametrize("attention", ["eager", "sdpa"])
def test_the_other_heads_read_the_same_features_with_and_without_the_fast_tokens(tiny_vlm, attention):
    """Causal attention: no position before the appended tokens reads them. With eager attention every
    position a head reads (mask 1) is bit-identical; PyTorch's SDPA kernel reduces over key blocks
    whose length changes with the appended (masked) keys, so there it is equal up to float32 rounding."""
    policy, pre, _ = make_policy(tiny_vlm, heads=ALL, attn_implementation=attention, **TINY_HEADS)
    batch = pre(make_batch())
    z_plain, mask_plain = policy._encode(batch)
    z, z_mask, inputs, appended, _ = training_pass(policy, batch)
    assert inputs.token_states.shape[1] == max(len(row) for row in appended) + 1
    assert torch.equal(z_mask, mask_plain)
    read = mask_plain.bool()
    if attention == "eager":
        assert torch.equal(z[read], z_plain[read])
    else:
        torch.testing.assert_close(z[read], z_plain[read], rtol=0, atol=1e-6)
    # and the continuous heads' losses are those of the same policy without FAST
    without, pre_without, _ = make_policy(tiny_vlm, heads=ALL[:3], attn_implementation=attention, **TINY_HEADS)
    without.load_state_dict({k: v for k, v in policy.state_dict().items() if not k.startswith("heads.fast.")})
    torch.manual_seed(1)
    _, info = policy.forward(batch)
    torch.manual_seed(1)
    _, info_without = without.forward(pre_without(make_batch()))
    for name, value in info_without.items():
        assert info[name] == (value if attention == "eager" else pytest.approx(value, rel=1e-5)), name


def test_the_loss_is_next_token_cross_entropy_on_the_action_tokens_only(tiny_vlm):
    policy, pre, _ = make_policy(tiny_vlm, heads=["oft", "fast"], loss_normalization="per_sample", **TINY_HEADS)
    head = policy.heads["fast"]
    batch = pre(make_batch())
    _, info = policy.forward(batch)
    # by hand: the tokens are the tokenizer's ids of the normalised target chunk, shifted past the vocabulary
    targets = policy.layout.targets(batch, policy.config.chunk_size)
    local = head.tokenizer.encode(targets.actions.numpy())
    vocabulary = policy.backbone.vlm.get_input_embeddings().num_embeddings
    assert head.first_token_id == vocabulary
    # one full pass of prompt + queries + tokens, sample by sample (no padding inside a sample's row)
    rows = []
    for i, tokens in enumerate(local):
        one = rows_of(batch, slice(i, i + 1))
        z, _ = policy._encode(one, [[vocabulary + t for t in tokens]])
        hidden = z[0, -len(tokens) - 1:]  # the last prompt position, then each token's
        logits = hidden @ head.token_embeddings.T
        wanted = tokens + [head.end_token]
        nll = [torch.logsumexp(logits[j], 0) - logits[j, wanted[j]] for j in range(len(wanted))]
        rows.append(torch.stack(nll).mean())
    assert info["loss_fast"] == pytest.approx(torch.stack(rows).mean().item(), rel=1e-5)
    assert head.end_token == len(head.tokenizer.bpe) and head.token_embeddings.shape[0] == head.end_token + 1


def test_greedy_decoding_through_the_kv_cache_equals_the_full_pass_of_its_tokens(tiny_vlm):
    policy, pre, _ = make_policy(tiny_vlm, heads=["oft", "fast"], inference_head="fast", **TINY_HEADS)
    policy.eval()
    head = policy.heads["fast"]
    obs = pre(make_batch(with_action=False))
    decoded_states, decoded_tokens = [], []
    original = head.logits

    def recording(states):
        decoded_states.append(states)
        out = original(states)
        decoded_tokens.append(out.argmax(-1))
        return out

    head.logits = recording
    with torch.no_grad():
        policy.predict_action_chunk(obs)
    steps = torch.stack(decoded_tokens, 1)  # (B, k): the greedy token of each of the k states
    fed = [head.first_token_id + t for t in steps[0, :-1].tolist()]  # what the cache was fed, end tokens included
    one = rows_of(obs, slice(0, 1))
    with torch.no_grad():
        z, _ = policy._encode(one, [fed]) if fed else policy._encode(one)
    full = z[0, -len(fed) - 1:]
    cached = torch.stack([s[0] for s in decoded_states])
    assert len(decoded_states) <= policy.config.chunk_size * policy.config.action_dim + 1
    torch.testing.assert_close(cached, full, rtol=1e-4, atol=1e-5)


def test_an_undecodable_sequence_takes_the_fallback_and_is_logged_not_raised(tiny_vlm, caplog):
    policy, pre, post = make_policy(tiny_vlm, heads=["fast"], **TINY_HEADS)
    policy.eval()
    head = policy.heads["fast"]
    with torch.no_grad():  # the end token first: an empty sequence
        head.token_embeddings[head.end_token] = 0
    head.logits = lambda states: torch.nn.functional.one_hot(
        torch.full(states.shape[:-1], head.end_token), head.token_embeddings.shape[0]).float()
    with caplog.at_level(logging.WARNING):
        action = post(policy.select_action(pre(make_batch(with_action=False))))
    assert f"{UNDECODABLE}: sequence 0 of 0 tokens decodes to 0 coefficients" in caplog.text
    # the fallback of an empty sequence: the normalised mean action, so the dataset's mean in native units
    torch.testing.assert_close(action, torch.full((2, 7), 0.1))


def test_save_and_reload_give_identical_actions_and_carry_the_tokenizer(tiny_vlm, tmp_path):
    policy, pre, _ = make_policy(tiny_vlm, heads=["oft", "fast"], inference_head="fast", **TINY_HEADS)
    optimizer = adamw(policy, 1e-3)
    batch = pre(make_batch())
    for _ in range(3):
        optimizer.zero_grad()
        policy.forward(batch)[0].backward()
        optimizer.step()
    policy.eval()
    obs = pre(make_batch(with_action=False))
    before = policy.predict_action_chunk(obs)
    policy.save_pretrained(tmp_path / "ckpt")
    saved = sorted(p.relative_to(tmp_path / "ckpt").as_posix() for p in (tmp_path / "ckpt" / "fast_tokenizer").rglob("*.*"))
    assert saved == ["fast_tokenizer/bpe_tokenizer/tokenizer.json", "fast_tokenizer/bpe_tokenizer/tokenizer_config.json",
                     "fast_tokenizer/processor_config.json"]  # JSON only: LeRobot's Hub push uploads these
    assert json.loads((tmp_path / "ckpt" / "config.json").read_text())["fast_tokenizer_path"] is None
    restored = VLActPolicy.from_pretrained(tmp_path / "ckpt")
    restored.eval()
    assert torch.equal(restored.predict_action_chunk(obs), before)


def test_a_tokenizer_given_for_a_restored_fast_head_is_refused_and_a_fresh_head_takes_it(tiny_vlm, tmp_path):
    policy, _, _ = make_policy(tiny_vlm, heads=["oft", "fast"], **TINY_HEADS)
    policy.save_pretrained(tmp_path / "ckpt")
    other = make_config(tiny_vlm, heads=["fast"], chunk_size=4).fast_tokenizer_path
    with pytest.raises(ValueError, match=r"--policy.fast_tokenizer_path: the checkpoint's 'fast' head was trained"):
        VLActPolicy.from_pretrained(tmp_path / "ckpt", config=_restored_config(tmp_path / "ckpt", other))
    fresh = VLActPolicy.from_pretrained(tmp_path / "ckpt", config=_restored_config(tmp_path / "ckpt", other,
                                                                                    reset_heads=True))
    assert "heads.fast.token_embeddings" in fresh.load_report["initialised"]


def _restored_config(folder, tokenizer, **overrides):
    from lerobot.configs.policies import PreTrainedConfig

    config = PreTrainedConfig.from_pretrained(folder)
    config.fast_tokenizer_path = str(tokenizer)
    for key, value in overrides.items():
        setattr(config, key, value)
    return config


def test_a_fresh_fast_head_needs_a_tokenizer_of_its_chunk_shape(tiny_vlm):
    with pytest.raises(ValueError, match=r"--policy.fast_tokenizer_path: expected a FAST tokenizer folder .*"
                                         r"vlact-fit-fast-tokenizer"):
        config = make_config(tiny_vlm, heads=["fast"])
        config.fast_tokenizer_path = None
        VLActPolicy(config)
    wrong = make_config(tiny_vlm, heads=["fast"], chunk_size=5, n_action_steps=5).fast_tokenizer_path
    with pytest.raises(ValueError, match=r"expected a tokenizer of \(4, 7\) chunks .* found \(5, 7\)"):
        VLActPolicy(make_config(tiny_vlm, heads=["fast"], fast_tokenizer_path=wrong))


def test_the_token_rows_are_head_parameters_and_train_with_the_embeddings_frozen(tiny_vlm):
    policy, _, _ = make_policy(tiny_vlm, heads=["fast"], freeze_llm_layers=0.5, freeze_embeddings=True, **TINY_HEADS)
    rows = policy.heads["fast"].token_embeddings
    assert not policy.backbone.vlm.get_input_embeddings().weight.requires_grad and rows.requires_grad
    head_group = policy.get_optim_params()[-1]
    assert any(p is rows for p in head_group["params"]) and head_group["lr"] == policy.config.optimizer_lr
    assert "heads.fast.token_embeddings" in policy.state_dict()
    assert not any(k.startswith("backbone.") and "token_embeddings" in k for k in policy.state_dict())


def test_fast_fits_one_batch_and_decodes_its_chunk(tiny_vlm):
    policy, pre, _ = make_policy(tiny_vlm, heads=["fast"], **TINY_HEADS)
    batch = pre(make_batch())
    optimizer = adamw(policy, 3e-3)
    first = None
    for _ in range(120):
        loss, info = policy.forward(batch)
        first = first or info["loss_fast"]
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    assert info["loss_fast"] < 0.05 * first, (first, info["loss_fast"])
    policy.eval()
    head = policy.heads["fast"]
    target = policy.layout.targets(batch, policy.config.chunk_size).actions.numpy()
    expected, whole = head.tokenizer.decode(head.tokenizer.encode(target))  # the quantised chunk
    assert whole.all()
    chunk = policy.predict_action_chunk({k: v for k, v in batch.items() if not k.startswith("action")})
    np.testing.assert_allclose(chunk.numpy(), expected, atol=1e-5)
    assert math.isfinite(info["loss_fast"])


def test_a_tokenizer_folder_that_leaves_the_chunk_shape_open_takes_the_policys(tiny_vlm, tmp_path):
    """The Hub's universal FAST tokenizer (physical-intelligence/fast, the authors') stores
    time_horizon and action_dim as null, its BPE files beside the config."""
    from lerobot_vlact.policies.vlact.heads.fast_tokenizer import FastTokenizer

    fitted = FastTokenizer.load(make_config(tiny_vlm, heads=["fast"]).fast_tokenizer_path)
    universal = tmp_path / "universal"
    fitted.bpe.save_pretrained(universal)
    (universal / "processor_config.json").write_text(json.dumps(
        {"scale": fitted.scale, "vocab_size": fitted.vocab_size, "min_token": fitted.min_token, "time_horizon": None,
         "action_dim": None}))
    policy, _, _ = make_policy(tiny_vlm, heads=["fast"], fast_tokenizer_path=str(universal), **TINY_HEADS)
    assert (policy.heads["fast"].tokenizer.time_horizon, policy.heads["fast"].tokenizer.action_dim) == (4, 7)
    policy.save_pretrained(tmp_path / "ckpt")
    saved = json.loads((tmp_path / "ckpt" / "fast_tokenizer" / "processor_config.json").read_text())
    assert (saved["time_horizon"], saved["action_dim"]) == (4, 7)


def test_under_lora_the_trained_copy_of_the_head_feeds_its_rows_into_the_backbone(tiny_vlm, tmp_path):
    """PEFT trains a copy of each head (`modules_to_save`): the appended tokens' input rows are that
    copy's, the ones its logits use, not the frozen original's."""
    base, pre, _ = make_policy(tiny_vlm, heads=["fast"], **TINY_HEADS)
    base.save_pretrained(tmp_path / "base")
    policy = VLActPolicy.from_pretrained(tmp_path / "base")
    model = policy.wrap_with_peft(peft_cli_overrides={"method_type": "LORA", "r": 4})
    trained = policy.heads["fast"].modules_to_save["default"].token_embeddings
    assert trained.requires_grad and trained is policy.heads["fast"].token_embeddings
    optimizer = torch.optim.SGD([p for p in model.parameters() if p.requires_grad], lr=1.0)
    batch = pre(make_batch())
    optimizer.zero_grad()
    model.forward(batch)[0].backward()
    optimizer.step()
    ids = torch.tensor([[policy.heads["fast"].first_token_id + 3]])
    torch.testing.assert_close(policy.backbone.vlm.get_input_embeddings()(ids)[0, 0], trained[3])
    assert not torch.equal(trained, policy.heads["fast"].original_module.token_embeddings)
