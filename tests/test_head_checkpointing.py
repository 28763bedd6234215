"""`--policy.gradient_checkpointing` also recomputes the PI layers and GR00T blocks, with the same
loss and gradients as without it."""

from __future__ import annotations

import torch
from factories import TINY_HEADS, make_batch, make_policy

from lerobot_vlact.policies.vlact.heads import FLOW_HEADS, checkpointing


def loss_and_grads(tiny_vlm, enabled: bool):
    policy, pre, _ = make_policy(tiny_vlm, heads=list(FLOW_HEADS), gradient_checkpointing=enabled, **TINY_HEADS)
    policy.train()
    batch = pre(make_batch())
    torch.manual_seed(1)  # the same noise and flow times in both runs
    loss, info = policy.forward(batch)
    loss.backward()
    return loss.detach(), {n: p.grad for n, p in policy.named_parameters() if p.grad is not None}


def test_head_checkpointing_gives_the_same_loss_and_gradients(tiny_vlm, monkeypatch):
    recomputed = []
    original = checkpointing.checkpoint
    def counting(block, *args, **kwargs):
        recomputed.append(type(block).__name__)
        return original(block, *args, **kwargs)

    monkeypatch.setattr(checkpointing, "checkpoint", counting)
    loss, grads = loss_and_grads(tiny_vlm, enabled=False)
    assert recomputed == []
    loss_ckpt, grads_ckpt = loss_and_grads(tiny_vlm, enabled=True)
    assert sorted(set(recomputed)) == ["DiTBlock", "Qwen3ExpertLayer"] and len(recomputed) == 2 + 2  # depth 2 each
    torch.testing.assert_close(loss_ckpt, loss, rtol=1e-6, atol=1e-7)
    assert grads.keys() == grads_ckpt.keys()
    heads = [n for n in grads if n.startswith("heads.")]
    assert len(heads) > 20
    for name, grad in grads.items():
        torch.testing.assert_close(grads_ckpt[name], grad, rtol=1e-5, atol=1e-7, msg=name)


def test_no_recomputation_without_grad(tiny_vlm, monkeypatch):
    calls = []
    monkeypatch.setattr(checkpointing, "checkpoint", lambda *a, **kw: calls.append(1))
    policy, pre, _ = make_policy(tiny_vlm, heads=["pi"], gradient_checkpointing=True, **TINY_HEADS)
    policy.eval()
    assert policy.predict_action_chunk(pre(make_batch(with_action=False))).shape == (2, 4, 7)
    assert calls == []
