"""The OFT head's readout of the image tokens (`--policy.oft_image_readout`): what it reads, how it
adds to the queries, a camera a robot lacks, the checkpoint round trip and the flag's errors."""

from __future__ import annotations

import pytest
import torch
from factories import CAMERAS, make_batch, make_config, make_stats
from test_host_syncs import two_robot_policy_and_batch

from lerobot_vlact import VLActConfig, VLActPolicy, make_vlact_pre_post_processors
from lerobot_vlact.policies.vlact.config_errors import VLActConfigError
from lerobot_vlact.policies.vlact.heads import HeadInputs
from lerobot_vlact.policies.vlact.image_states import image_token_states
from lerobot_vlact.prompt_text import format_prompt
from lerobot_vlact.testing.host_syncs import HostSyncs

RANK = 3
TOKENS = 4  # a 64 x 64 image: 4 x 4 patches of 16 px, merged 2 x 2


def readout_policy(tiny_vlm, **overrides):
    torch.manual_seed(0)
    config = make_config(tiny_vlm, heads=["oft"], oft_image_readout=RANK, **overrides)
    policy = VLActPolicy(config)
    pre, _ = make_vlact_pre_post_processors(config, make_stats())
    return policy, pre


def test_the_readout_reads_each_cameras_image_tokens_and_adds_to_every_query(tiny_vlm):
    policy, pre = readout_policy(tiny_vlm)
    head = policy.heads["oft"]
    assert head.image_in.weight.shape == (RANK, 64) and head.image_out.weight.shape == (64, 2 * TOKENS * RANK)
    batch = pre(make_batch())
    inputs = policy._head_inputs(batch, torch.zeros(2, dtype=torch.long))
    with torch.no_grad():
        z, z_mask, inputs = policy._encode_inputs(batch, inputs)
        # by hand: the image-pad positions of each row's token ids, in prompt order (camera by camera)
        prompts = [format_prompt(policy.layout.names[0], task) for task in batch["task"]]
        ids, _ = policy.backbone.tokenize(prompts, len(CAMERAS), policy.n_queries)
        image_pad = policy.backbone.vlm.config.image_token_id
        expected = torch.stack([z[row][ids[row] == image_pad].view(2, TOKENS, -1) for row in range(2)])
        torch.testing.assert_close(inputs.image_states, expected, rtol=0, atol=0)
        chunk = head.sample(z, z_mask, inputs)
        readout = head.image_out(head.image_in(expected).flatten(1))  # (B, D): r features per token, concatenated
        torch.testing.assert_close(chunk, head.mlp(z[:, head.query_positions] + readout[:, None]))
        moved = expected.clone()
        moved[:, 1, 2] += 1.0  # one token of the second camera
        assert (head.sample(z, z_mask, HeadInputs(image_states=moved)) - chunk).abs().max() > 1e-4
        with pytest.raises(KeyError, match="oft_image_readout.*image-token states"):
            head.sample(z, z_mask, HeadInputs())
    loss, _ = policy.forward(batch)
    loss.backward()
    assert head.image_in.weight.grad.abs().sum() > 0 and head.image_out.weight.grad.abs().sum() > 0


def test_image_token_states_put_each_camera_in_its_slot_and_zero_an_absent_one():
    z = torch.arange(2 * 9 * 2, dtype=torch.float32).view(2, 9, 2)  # (B, L, D)
    # the batch read cam2 then cam0 (of the policy's cam0, cam1, cam2), two tokens each; row 1 lacks cam2
    index = torch.tensor([[[1, 2], [5, 6]], [[-1, -1], [3, 4]]])
    states = image_token_states(z, index, ["cam2", "cam0"], ["cam0", "cam1", "cam2"])
    assert states.shape == (2, 3, 2, 2)
    torch.testing.assert_close(states[0, 2], z[0, [1, 2]])
    torch.testing.assert_close(states[0, 0], z[0, [5, 6]])
    torch.testing.assert_close(states[1, 0], z[1, [3, 4]])
    assert not states[:, 1].any() and not states[1, 2].any()  # cam1 never read; row 1 has no cam2


def test_a_robot_without_a_camera_reads_zeros_in_its_slot_with_no_extra_host_sync(tiny_vlm):
    """A two-robot mixture whose second robot has one camera: its prompt holds one image and its
    second slot is zero; gathering the tokens adds no host read to a training step."""
    policy, batch = two_robot_policy_and_batch(tiny_vlm, heads=["oft"], oft_image_readout=RANK,
                                               mixture_cameras=[list(CAMERAS), [CAMERAS[0]]])
    targets = policy.layout.targets(batch, policy.config.chunk_size)
    with torch.no_grad():
        _, _, inputs = policy._encode_inputs(batch, policy._head_inputs(batch, targets.embodiment_id))
    assert inputs.image_states[0].abs().amin(-1).gt(0).all()  # robot 0: both cameras' tokens
    assert inputs.image_states[1, 0].abs().amin(-1).gt(0).all() and not inputs.image_states[1, 1].any()
    policy.forward(batch)[0].backward()  # warm-up
    with HostSyncs() as syncs:
        loss, _ = policy.forward(batch)
        loss.backward()
    ours = [(name, where.split(":")[0].rsplit("/", 1)[-1]) for name, where in syncs.calls if "/lerobot_vlact/" in where]
    assert ours == [("tolist", "modeling_vlact.py")], ours  # the logged losses alone


def test_a_readout_policy_comes_back_from_its_checkpoint_with_the_same_chunks(tiny_vlm, tmp_path):
    policy, pre = readout_policy(tiny_vlm)
    policy.eval()
    batch = pre(make_batch(with_action=False))
    chunk = policy.predict_action_chunk(batch)
    policy.save_pretrained(tmp_path / "ckpt")
    restored = VLActPolicy.from_pretrained(tmp_path / "ckpt").eval()
    assert restored.config.oft_image_readout == RANK
    torch.testing.assert_close(restored.predict_action_chunk(batch), chunk)
    plain = VLActPolicy(make_config(tiny_vlm, heads=["oft"]))
    assert not plain.reads_image_tokens and not hasattr(plain.heads["oft"], "image_in")  # the paper's OFT


def test_a_negative_rank_is_refused_naming_the_flag(tiny_vlm):
    with pytest.raises(VLActConfigError, match=r"--policy.oft_image_readout: expected a rank >= 0 .*found -2"):
        VLActConfig(vlm_name_or_path=tiny_vlm, oft_image_readout=-2)


def test_a_readout_added_to_a_checkpoints_head_asks_for_fresh_heads_and_gets_them(tiny_vlm, tmp_path):
    plain = VLActPolicy(make_config(tiny_vlm, heads=["oft"]))
    with torch.no_grad():
        plain.backbone.vlm.model.language_model.norm.weight.add_(0.5)  # trained: not the backbone folder's
    plain.save_pretrained(tmp_path / "plain")
    config = VLActConfig.from_pretrained(tmp_path / "plain")
    config.oft_image_readout = RANK
    with pytest.raises(RuntimeError, match=r"missing 4 keys \['heads.oft.image_in.bias'.*--policy.reset_heads=true"):
        VLActPolicy.from_pretrained(tmp_path / "plain", config=config)
    config.reset_heads = True
    policy = VLActPolicy.from_pretrained(tmp_path / "plain", config=config)
    assert policy.heads["oft"].reads_image_tokens
    backbone = dict(policy.backbone.named_parameters())
    for name, weight in plain.backbone.named_parameters():  # the backbone comes from the checkpoint
        torch.testing.assert_close(backbone[name], weight, rtol=0, atol=0)
