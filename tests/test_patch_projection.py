"""The vision tower's patch embedding runs as a matrix product with the convolution's parameters:
the same outputs and gradients as Qwen3-VL's own nn.Conv3d, the same state-dict names."""

import pytest
import torch
import torch.nn.functional as F
from transformers import Qwen3VLForConditionalGeneration

from lerobot_vlact.policies.vlact.patch_projection import MatmulPatchProjection, use_matmul_patch_projection
from factories import make_policy


def test_product_equals_the_strided_convolution_and_its_gradients():
    torch.manual_seed(0)
    proj = torch.nn.Conv3d(3, 24, kernel_size=(2, 4, 4), stride=(2, 4, 4))
    blocks = torch.randn(10, 3, 2, 4, 4, requires_grad=True)
    weight = proj.weight.detach().clone().requires_grad_(True)
    bias = proj.bias.detach().clone().requires_grad_(True)
    expected = F.conv3d(blocks, weight, bias, stride=(2, 4, 4))  # (10, 24, 1, 1, 1)
    (expected * torch.arange(24.0).view(1, 24, 1, 1, 1)).sum().backward()
    expected_grads = (weight.grad, bias.grad, blocks.grad.clone())

    blocks.grad = None
    proj.__class__ = MatmulPatchProjection
    out = proj(blocks)
    (out * torch.arange(24.0).view(1, 24, 1, 1, 1)).sum().backward()
    assert out.shape == expected.shape
    torch.testing.assert_close(out, expected, atol=1e-5, rtol=1e-5)
    for got, want in zip((proj.weight.grad, proj.bias.grad, blocks.grad), expected_grads, strict=True):
        torch.testing.assert_close(got, want, atol=1e-4, rtol=1e-4)


def test_policy_vision_tower_matches_the_stock_one_with_the_same_weights(tiny_vlm):
    policy, _, _ = make_policy(tiny_vlm)
    vlm = policy.backbone.vlm
    assert type(vlm.model.visual.patch_embed.proj) is MatmulPatchProjection
    stock = Qwen3VLForConditionalGeneration.from_pretrained(tiny_vlm, dtype=torch.float32)
    stock.model.visual.load_state_dict(vlm.model.visual.state_dict())  # the same names: it loads strictly
    assert type(stock.model.visual.patch_embed.proj) is torch.nn.Conv3d
    vision = vlm.config.vision_config
    grid = torch.tensor([[1, 4, 4]])
    pixels = torch.randn(16, 3 * vision.temporal_patch_size * vision.patch_size ** 2)
    with torch.no_grad():
        ours = vlm.model.visual(pixels, grid_thw=grid)
        theirs = stock.model.visual(pixels, grid_thw=grid)
    torch.testing.assert_close(ours.pooler_output, theirs.pooler_output, atol=1e-5, rtol=1e-5)


def test_an_unexpected_patch_embedding_is_refused():
    class Tower(torch.nn.Module):
        pass

    vlm = Tower()
    vlm.model = Tower()
    vlm.model.visual = Tower()
    vlm.model.visual.patch_embed = Tower()
    vlm.model.visual.patch_embed.proj = torch.nn.Conv3d(3, 8, kernel_size=(2, 4, 4), stride=(1, 4, 4))
    with pytest.raises(TypeError, match="patch embedding: expected an nn.Conv3d with stride == kernel"):
        use_matmul_patch_projection(vlm)
