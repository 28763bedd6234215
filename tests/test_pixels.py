"""Our on-device patch layout must equal the Qwen2-VL image processor's, value for value; image sizes
follow the backbone's own patch geometry."""

import shutil

import numpy as np
import pytest
import torch
from factories import make_batch, make_config, make_stats
from transformers import AutoImageProcessor, Qwen3VLConfig, Qwen3VLForConditionalGeneration

from lerobot_vlact import VLActPolicy, make_vlact_pre_post_processors
from lerobot_vlact.policies.vlact.pixels import images_to_patches, tokens_per_image


def test_patches_match_the_reference_image_processor(tiny_vlm):
    processor = AutoImageProcessor.from_pretrained(tiny_vlm)
    images = torch.rand(2, 3, 64, 96, generator=torch.Generator().manual_seed(0))
    reference = processor(
        images=[(img.permute(1, 2, 0).numpy() * 255).round().astype(np.uint8) for img in images],
        do_resize=False,
        return_tensors="pt",
    )
    quantised = (images * 255).round() / 255
    mean, std = torch.tensor(processor.image_mean), torch.tensor(processor.image_std)
    pixel_values, grid = images_to_patches(quantised, mean, std, 16, 2, 2)
    assert torch.equal(grid, reference["image_grid_thw"])
    torch.testing.assert_close(pixel_values, reference["pixel_values"].float(), atol=1e-5, rtol=0)


def test_tokens_per_image_at_the_papers_size():
    assert tokens_per_image((224, 224), 16, 2) == 49
    assert tokens_per_image((64, 96), 16, 2) == 6


def test_host_rotary_positions_give_exactly_the_models_own_hidden_states(tiny_vlm):
    """The backbone computes the multimodal rotary positions on the host; the model, left alone,
    computes them from the device tensors: z must be identical (left padding included)."""
    import torch
    from factories import make_config

    from lerobot_vlact import VLActPolicy
    from lerobot_vlact.policies.vlact.backbone import to_device

    torch.manual_seed(0)
    backbone = VLActPolicy(make_config(tiny_vlm)).backbone.eval()
    images = [torch.rand(2, 3, 64, 64), torch.rand(2, 3, 64, 64)]
    prompts = ["Robot: franka. Task: pick up the bowl", "Robot: franka. Task: open the top drawer of the cabinet now"]
    with torch.no_grad():
        z, mask = backbone(images, prompts, 3)
        input_ids, host_mask = backbone.tokenize(prompts, 2, 3)
        stacked = torch.stack(images, dim=1).flatten(0, 1)
        reference = backbone.run(to_device(input_ids, z.device), to_device(host_mask, z.device), stacked)
    assert (mask == 0).any()  # the shorter prompt is padded
    assert torch.equal(z, reference)


def backbone_with_patch(tiny_vlm: str, folder, patch_size: int) -> str:
    """The tiny backbone with another vision patch size (random weights of the new shapes)."""
    shutil.copytree(tiny_vlm, folder)
    config = Qwen3VLConfig.from_pretrained(folder)
    config.vision_config.patch_size = patch_size
    Qwen3VLForConditionalGeneration._from_config(config).save_pretrained(folder)
    return str(folder)


def test_image_size_follows_the_backbones_patch_geometry(tiny_vlm, tmp_path):
    """Patch 8 x merge 2: 48 x 48 images (not a multiple of Qwen's 32) train; 40 x 40 are refused,
    naming the flag and the backbone's numbers, before the weights are read."""
    patch8 = backbone_with_patch(tiny_vlm, tmp_path / "patch8", 8)
    config = make_config(patch8, image_size=(48, 48))
    policy = VLActPolicy(config)
    assert policy.backbone.n_image_tokens == 9  # (48 / 8)^2 patches / (2 x 2) merged
    pre, _ = make_vlact_pre_post_processors(config, make_stats())
    loss, _ = policy.forward(pre(make_batch()))
    assert torch.isfinite(loss)
    with pytest.raises(ValueError, match=r"--policy.image_size: expected \(height, width\), each a multiple of 16 "
                                         r"\(the backbone's patch 8 x merge 2\), found \(40, 40\)"):
        VLActPolicy(make_config(patch8, image_size=(40, 40)))
    with pytest.raises(ValueError, match=r"--policy.image_size: expected \(height, width\), each a multiple of 32 "
                                         r"\(the backbone's patch 16 x merge 2\), found \(48, 48\)"):
        VLActPolicy(make_config(tiny_vlm, image_size=(48, 48)))
