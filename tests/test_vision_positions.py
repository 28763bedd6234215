"""The vision tower's position embeddings from gather tables kept per grid equal transformers' own
`fast_pos_embed_interpolate`, values and gradients, for any grid; the policy's tower uses them."""

import pytest
import torch
from transformers import Qwen3VLForConditionalGeneration

from lerobot_vlact.policies.vlact import vision_positions
from lerobot_vlact.policies.vlact.vision_positions import CachedPositionTables, use_cached_position_tables
from factories import make_policy

GRIDS = ([[1, 14, 14]] * 8, [[1, 8, 12], [2, 14, 6], [1, 4, 4]], [[1, 40, 60]], [[3, 2, 2]])


@pytest.fixture(scope="module")
def stock_tower(tiny_vlm):
    torch.manual_seed(0)
    visual = Qwen3VLForConditionalGeneration.from_pretrained(tiny_vlm, dtype=torch.float32).model.visual
    with torch.no_grad():
        visual.pos_embed.weight.normal_()  # a trained-looking table, not the checkpoint's
    return visual


@pytest.mark.parametrize("grid", GRIDS, ids=["8_images", "mixed_sizes_and_frames", "large", "tiny_video"])
def test_values_and_gradients_equal_the_stock_interpolation(stock_tower, grid):
    grid = torch.tensor(grid)
    weight = stock_tower.pos_embed.weight
    probe = torch.randn(int((grid[:, 0] * grid[:, 1] * grid[:, 2]).sum()), weight.shape[1])
    expected = stock_tower.fast_pos_embed_interpolate(grid)
    (expected * probe).sum().backward()
    expected_grad, weight.grad = weight.grad.clone(), None
    cached = CachedPositionTables(stock_tower)
    for _ in range(2):  # the first pass builds the tables, the second reads them
        got = cached(grid)
        assert got.shape == expected.shape
        torch.testing.assert_close(got, expected, atol=1e-6, rtol=1e-6)
    (got * probe).sum().backward()
    torch.testing.assert_close(weight.grad, expected_grad, atol=1e-5, rtol=1e-5)  # through the kept tables
    weight.grad = None


def test_the_tables_kept_are_bounded(stock_tower, monkeypatch):
    monkeypatch.setattr(vision_positions, "MAX_GRIDS", 2)
    cached = CachedPositionTables(stock_tower)
    for side in (2, 4, 6):
        cached(torch.tensor([[1, side, side]]))
    assert [key[0] for key in cached.tables] == [(1, 4, 4), (1, 6, 6)]


def test_the_policy_tower_uses_the_tables_and_a_foreign_tower_is_refused(tiny_vlm):
    policy, _, _ = make_policy(tiny_vlm)
    assert isinstance(policy.backbone.vlm.model.visual.fast_pos_embed_interpolate, CachedPositionTables)

    class Tower(torch.nn.Module):
        pass

    vlm = Tower()
    vlm.model = Tower()
    vlm.model.visual = Tower()
    with pytest.raises(TypeError, match="vision tower: expected Qwen3-VL's interpolated position embeddings"):
        use_cached_position_tables(vlm)


def test_a_grid_from_the_patcher_is_identified_by_its_host_rows(stock_tower):
    from lerobot_vlact.policies.vlact.pixels import HOST_GRID, images_to_patches

    _, grid = images_to_patches(torch.rand(3, 3, 64, 96), torch.full((3,), 0.5), torch.full((3,), 0.5), 16, 2, 2)
    assert getattr(grid, HOST_GRID) == ((1, 4, 6),) * 3
    cached = CachedPositionTables(stock_tower)
    torch.testing.assert_close(cached(grid), stock_tower.fast_pos_embed_interpolate(grid))
    assert [key[0] for key in cached.tables] == [(1, 4, 6)]  # one table for the three images
