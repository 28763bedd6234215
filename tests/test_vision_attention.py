"""The vision tower's attention over equal-size images in one call equals transformers' image-by-image
attention, values and gradients, and the tower only takes that path when every image has one grid."""

from contextlib import contextmanager

import pytest
import torch
from transformers import Qwen3VLForConditionalGeneration
from transformers.models.qwen3_vl.modeling_qwen3_vl import Qwen3VLVisionAttention

from lerobot_vlact.policies.vlact.pixels import HOST_GRID, images_to_patches
from lerobot_vlact.policies.vlact.vision_attention import (
    IMAGES_KWARG,
    BatchedVisionAttention,
    use_batched_vision_attention,
)
from factories import make_policy

HALF = torch.full((3,), 0.5)


def towers(tiny_vlm):
    """transformers' vision tower and the same weights with batched attention."""
    torch.manual_seed(0)
    stock = Qwen3VLForConditionalGeneration.from_pretrained(tiny_vlm, dtype=torch.float32)
    batched = Qwen3VLForConditionalGeneration.from_pretrained(tiny_vlm, dtype=torch.float32)
    with torch.no_grad():
        for a, b in zip(stock.model.visual.parameters(), batched.model.visual.parameters()):
            b.copy_(a.normal_(std=0.2))  # trained-looking weights, the same in both
    use_batched_vision_attention(batched)
    return stock.model.visual, batched.model.visual


@contextmanager
def images_kwargs():
    """The `IMAGES_KWARG` value each `BatchedVisionAttention` call receives in the block (None: stock path)."""
    calls, attention = [], BatchedVisionAttention.forward

    def counted(self, *args, **kwargs):
        calls.append(kwargs.get(IMAGES_KWARG))
        return attention(self, *args, **kwargs)

    BatchedVisionAttention.forward = counted
    try:
        yield calls
    finally:
        BatchedVisionAttention.forward = attention


def run_tower(visual, pixels, grid, probe):
    visual.zero_grad(set_to_none=True)
    out = visual(pixels, grid_thw=grid).pooler_output
    (out * probe).sum().backward()
    return out.detach(), {name: p.grad.clone() for name, p in visual.named_parameters() if p.grad is not None}


@pytest.mark.parametrize("images", [(6, 64, 96), (1, 64, 64)], ids=["six_images", "one_image"])
def test_values_and_gradients_equal_the_stock_attention(tiny_vlm, images):
    stock, batched = towers(tiny_vlm)
    count, height, width = images
    pixels, grid = images_to_patches(torch.rand(count, 3, height, width), HALF, HALF, 16, 2, 2)
    probe = torch.randn(count * height * width // 32 // 32, stock.config.out_hidden_size)
    with images_kwargs() as calls:
        got, got_grads = run_tower(batched, pixels, grid, probe)
    expected, expected_grads = run_tower(stock, pixels, grid, probe)
    assert calls == [(count, height * width // 16 // 16)] * len(stock.blocks)  # every layer: one batched call
    torch.testing.assert_close(got, expected, atol=1e-5, rtol=1e-5)
    assert got_grads.keys() == expected_grads.keys()
    for name in expected_grads:
        torch.testing.assert_close(got_grads[name], expected_grads[name], atol=1e-4, rtol=1e-4, msg=name)


def test_images_of_several_sizes_or_a_grid_without_host_rows_take_the_stock_path(tiny_vlm):
    stock, batched = towers(tiny_vlm)
    small, grid_small = images_to_patches(torch.rand(2, 3, 64, 64), HALF, HALF, 16, 2, 2)
    large, grid_large = images_to_patches(torch.rand(1, 3, 64, 96), HALF, HALF, 16, 2, 2)
    mixed_pixels, mixed_grid = torch.cat([small, large]), torch.cat([grid_small, grid_large])
    setattr(mixed_grid, HOST_GRID, getattr(grid_small, HOST_GRID) + getattr(grid_large, HOST_GRID))
    plain_grid = grid_small.clone()  # no host rows
    with images_kwargs() as calls, torch.no_grad():
        got = [batched(mixed_pixels, grid_thw=mixed_grid).pooler_output, batched(small, grid_thw=plain_grid).pooler_output]
    assert set(calls) == {None}
    with torch.no_grad():
        torch.testing.assert_close(got[0], stock(mixed_pixels, grid_thw=mixed_grid).pooler_output)
        torch.testing.assert_close(got[1], stock(small, grid_thw=plain_grid).pooler_output)


def test_a_length_that_does_not_fill_the_sequence_is_refused(tiny_vlm):
    _, batched = towers(tiny_vlm)
    attn = batched.blocks[0].attn
    hidden = torch.randn(10, attn.dim)
    cos = sin = torch.zeros(10, attn.head_dim)
    with pytest.raises(ValueError, match="vision attention: expected 2 images of 4 patches, found a sequence of 10"):
        attn(hidden, torch.tensor([0, 5, 10]), position_embeddings=(cos, sin), **{IMAGES_KWARG: (2, 4)})


def test_the_policy_tower_uses_it_and_a_foreign_attention_is_refused(tiny_vlm):
    policy, _, _ = make_policy(tiny_vlm)
    visual = policy.backbone.vlm.model.visual
    assert all(type(block.attn) is BatchedVisionAttention for block in visual.blocks)
    stock = Qwen3VLForConditionalGeneration.from_pretrained(tiny_vlm, dtype=torch.float32)
    stock.model.visual.blocks[0].attn.__class__ = type("OtherAttention", (Qwen3VLVisionAttention,), {})
    with pytest.raises(TypeError, match="vision attention: expected Qwen3-VL's, found OtherAttention"):
        use_batched_vision_attention(stock)


def test_the_batched_pass_reads_no_image_lengths_back_from_the_device(tiny_vlm):
    """transformers' split reads the lengths back in every layer, once for each of q, k and v (host
    syncs on a GPU); the batched pass reads none of them."""
    from lerobot_vlact.testing.host_syncs import HostSyncs

    stock, batched = towers(tiny_vlm)
    pixels, grid = images_to_patches(torch.rand(4, 3, 64, 64), HALF, HALF, 16, 2, 2)
    counts = []
    for visual in (stock, batched):
        with torch.no_grad(), HostSyncs() as syncs:
            visual(pixels, grid_thw=grid)
        counts.append(syncs.count)
    assert counts[0] - counts[1] == 3 * len(stock.blocks) > 0


def test_activation_checkpointing_recomputes_through_the_batched_path(tiny_vlm):
    stock, batched = towers(tiny_vlm)
    for visual in (stock, batched):
        visual.gradient_checkpointing_enable(gradient_checkpointing_kwargs={"use_reentrant": False})
        visual.train()
    pixels, grid = images_to_patches(torch.rand(4, 3, 64, 64), HALF, HALF, 16, 2, 2)
    probe = torch.randn(16, stock.config.out_hidden_size)
    with images_kwargs() as calls:
        got, got_grads = run_tower(batched, pixels, grid, probe)
    expected, expected_grads = run_tower(stock, pixels, grid, probe)
    assert calls == [(4, 16)] * (2 * len(stock.blocks))  # the forward, then the recomputation in backward
    torch.testing.assert_close(got, expected, atol=1e-5, rtol=1e-5)
    for name in expected_grads:
        torch.testing.assert_close(got_grads[name], expected_grads[name], atol=1e-4, rtol=1e-4, msg=name)
