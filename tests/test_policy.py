"""VLActPolicy with the OFT head: training signal, save/load round trip, action queue."""

from __future__ import annotations

import dataclasses
import shutil

import pytest
import torch
from transformers import Qwen3VLForConditionalGeneration

from lerobot_vlact import VLActPolicy
from lerobot_vlact.policies.vlact import backbone as backbone_module

from factories import CHUNK, adamw, make_batch, make_policy


@pytest.fixture()
def policy_and_processors(tiny_vlm):
    return make_policy(tiny_vlm)


@pytest.mark.slow
def test_oft_overfits_one_batch(policy_and_processors):
    policy, pre, _ = policy_and_processors
    batch = pre(make_batch())
    optimizer = adamw(policy, 1e-3)
    first = None
    for _ in range(300):
        loss, info = policy.forward(batch)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        first = first if first is not None else info["loss_oft"]
        if info["loss_oft"] < 0.1 * first:
            break
    assert info["loss_oft"] < 0.1 * first, (first, info["loss_oft"])


def test_padded_steps_do_not_count(tiny_vlm):
    policy, pre, _ = make_policy(tiny_vlm, supervise_padded_steps=False)
    batch = pre(make_batch())
    batch["action_is_pad"][:, -1] = True
    loss, _ = policy.forward(batch)
    changed = dict(batch, action=batch["action"].clone())
    changed["action"][:, -1] += 100.0
    loss_changed, _ = policy.forward(changed)
    assert torch.equal(loss, loss_changed)


def test_save_load_round_trip_is_exact(policy_and_processors, tmp_path, monkeypatch):
    policy, pre, _ = policy_and_processors
    policy.heads["oft"].mlp[-1].bias.data.normal_()  # make the prediction depend on trained-looking weights
    policy.save_pretrained(tmp_path / "ckpt")
    moved = tmp_path / "moved"
    shutil.move(tmp_path / "ckpt", moved)

    def no_download(*args, **kwargs):
        raise AssertionError("restoring must not load the base backbone weights")

    monkeypatch.setattr(Qwen3VLForConditionalGeneration, "from_pretrained", no_download)
    restored = VLActPolicy.from_pretrained(moved)
    before = policy.state_dict()
    after = restored.state_dict()
    assert before.keys() == after.keys()
    for key in before:
        assert torch.equal(before[key], after[key]), key
    policy.eval()
    obs = pre(make_batch(with_action=False))
    assert torch.equal(policy.predict_action_chunk(obs), restored.predict_action_chunk(obs))


def test_restore_rejects_a_checkpoint_that_does_not_match(policy_and_processors, tmp_path, tiny_vlm):
    policy, _, _ = policy_and_processors
    policy.save_pretrained(tmp_path / "ckpt")
    config = dataclasses.replace(policy.config, oft_num_blocks=3)
    with pytest.raises(RuntimeError, match=r"heads\.oft\.mlp"):
        VLActPolicy.from_pretrained(tmp_path / "ckpt", config=config)


def test_select_action_pops_a_chunk_with_one_backbone_call(policy_and_processors, monkeypatch):
    policy, pre, _ = policy_and_processors
    policy.config.n_action_steps = 3
    policy.reset()
    policy.eval()
    calls = []
    original = backbone_module.QwenVLBackbone.forward
    monkeypatch.setattr(
        backbone_module.QwenVLBackbone, "forward", lambda self, *a: calls.append(1) or original(self, *a)
    )
    obs = pre(make_batch(with_action=False))
    chunk = policy.predict_action_chunk(obs)
    assert chunk.shape == (2, CHUNK, 7)
    actions = [policy.select_action(obs) for _ in range(4)]
    assert len(calls) == 3  # one for predict_action_chunk, one per refill after 3 actions
    assert all(torch.equal(actions[i], chunk[:, i]) for i in range(3))
