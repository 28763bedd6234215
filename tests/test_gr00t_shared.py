"""The GR00T head's projections: shared by every embodiment (the authors' head, the default) or one per
embodiment (`gr00t_embodiment_conditioning=true`), and old checkpoints rebuilding the head they were trained with."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from factories import TINY_HEADS, adamw, make_batch, make_config, make_stats
from lerobot.configs.policies import PreTrainedConfig

from lerobot_vlact import VLActPolicy, make_vlact_pre_post_processors
from lerobot_vlact.embodiments import get_embodiment
from lerobot_vlact.policies.vlact.heads import HeadInputs

SO100 = str(Path(__file__).resolve().parents[1] / "configs/embodiments/so100_joints.yaml")
TABLE = ("franka_libero", "agilex", SO100)  # three embodiments: a leading dim of 3 marks a stacked weight
GRIPPER_SLOT = 18  # the single-arm gripper and AgileX's left gripper share it


def mixture_policy(tiny_vlm, seed=0, **overrides):
    torch.manual_seed(seed)
    layout_action = make_config(tiny_vlm).output_features["action"]
    config = make_config(tiny_vlm, heads=["gr00t"], mixture_embodiments=[get_embodiment(n).spec() for n in TABLE],
                         dataset_fps=10.0, output_features={"action": type(layout_action)(layout_action.type, (20,))},
                         **{**TINY_HEADS, **overrides})
    return VLActPolicy(config)


def stacked(head) -> list[str]:
    return sorted(name for name, p in head.named_parameters() if p.shape[0] == len(TABLE))


def test_default_head_is_shared_reads_no_state_and_records_it(tiny_vlm):
    policy = mixture_policy(tiny_vlm)
    head = policy.heads["gr00t"]
    assert stacked(head) == []
    assert head.state_in is None  # gr00t_use_state defaults to false (the authors pre-train without state)
    assert tuple(head.action_in.weight.shape) == (32, 20) and tuple(head.action_out.weight.shape) == (20, 32)
    assert policy.config.gr00t_embodiment_conditioning is False  # recorded, so its checkpoint says which
    conditioned = mixture_policy(tiny_vlm, gr00t_embodiment_conditioning=True, gr00t_use_state=True).heads["gr00t"]
    assert stacked(conditioned) == ["action_in.bias", "action_in.weight", "action_out.bias", "action_out.weight",
                                    "state_in.bias", "state_in.weight"]
    assert tuple(conditioned.action_in.weight.shape) == (3, 32, 20)


@pytest.mark.parametrize("conditioned", [False, True])
def test_two_embodiments_with_the_same_inputs_get_the_same_chunk_only_from_the_shared_head(tiny_vlm, conditioned):
    head = mixture_policy(tiny_vlm, gr00t_embodiment_conditioning=conditioned, gr00t_use_state=True).heads["gr00t"]
    g = torch.Generator().manual_seed(3)
    z = torch.randn(1, 6, 64, generator=g).expand(2, -1, -1)  # the same backbone features for both samples
    state = torch.randn(1, 8, generator=g).expand(2, -1)
    noise = torch.randn(1, 4, 20, generator=g).expand(2, -1, -1)
    inputs = HeadInputs(state=state, embodiment_id=torch.tensor([0, 1]))  # franka_libero, agilex
    with torch.no_grad():
        chunk = head.sample(z, torch.ones(2, 6), inputs, noise=noise)
    gap = (chunk[0, :, GRIPPER_SLOT] - chunk[1, :, GRIPPER_SLOT]).abs().max().item()
    if conditioned:
        assert gap > 1e-3  # each embodiment decodes the gripper slot with its own weights
    else:
        assert gap < 1e-6  # the same weights: equal up to float rounding across batch rows
        torch.testing.assert_close(chunk[0], chunk[1], atol=1e-6, rtol=0)


@pytest.mark.slow
def test_per_embodiment_head_overfits_a_batch_of_two_embodiments(tiny_vlm):
    """The head alone on the batch's fixed latent z (the policy's forward through it is covered in test_heads)."""
    policy = mixture_policy(tiny_vlm, gr00t_embodiment_conditioning=True, gr00t_use_state=True, flow_noise_draws=8)
    pre, _ = make_vlact_pre_post_processors(policy.config, make_stats())
    raw = make_batch()
    raw["action"] = torch.randn(2, 4, 20, generator=torch.Generator().manual_seed(5))
    raw["observation.vlact_embodiment"] = torch.tensor([[0.0], [1.0]])
    raw["observation.vlact_sample_weight"] = torch.ones(2, 1)
    batch = pre(raw)
    with torch.no_grad():
        z, z_mask = policy._encode(batch)
    targets = policy.layout.targets(batch, policy.config.chunk_size)
    inputs = policy._head_inputs(batch, targets.embodiment_id)
    head = policy.heads["gr00t"]
    optimizer = torch.optim.AdamW(head.parameters(), lr=2e-3)
    losses = []
    for _ in range(300):
        loss = head.loss(z, z_mask, targets, inputs).mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(loss.item())
    assert sum(losses[-10:]) / 10 < 0.1 * losses[0], (losses[0], losses[-10:])  # flow losses are noisy per step


def saved_checkpoint(tiny_vlm, tmp_path, drop_field: bool):
    """A per-embodiment GR00T checkpoint; `drop_field`: its config.json as written before the field existed."""
    policy = mixture_policy(tiny_vlm, gr00t_embodiment_conditioning=True, gr00t_use_state=True)
    policy.save_pretrained(tmp_path)
    stored = json.loads((tmp_path / "config.json").read_text())
    assert stored["gr00t_embodiment_conditioning"] is True
    if drop_field:
        del stored["gr00t_embodiment_conditioning"]
        (tmp_path / "config.json").write_text(json.dumps(stored))
    return policy


def test_a_checkpoint_older_than_the_field_rebuilds_its_per_embodiment_head(tiny_vlm, tmp_path):
    policy = saved_checkpoint(tiny_vlm, tmp_path, drop_field=True)
    assert PreTrainedConfig.from_pretrained(tmp_path).gr00t_embodiment_conditioning is None  # unset, not false
    restored = VLActPolicy.from_pretrained(tmp_path)
    assert restored.config.gr00t_embodiment_conditioning is True
    assert tuple(restored.heads["gr00t"].action_in.weight.shape) == (3, 32, 20)
    for key, value in policy.state_dict().items():
        assert torch.equal(value, restored.state_dict()[key]), key


def test_a_value_set_for_the_run_is_kept_and_a_mismatch_names_the_flag(tiny_vlm, tmp_path):
    saved_checkpoint(tiny_vlm, tmp_path, drop_field=True)
    config = PreTrainedConfig.from_pretrained(tmp_path, cli_overrides=["--gr00t_embodiment_conditioning=false"])
    with pytest.raises(RuntimeError, match=r"per-embodiment: pass --policy.gr00t_embodiment_conditioning=true.*"
                                           r"heads\.gr00t\.action_in\.weight: checkpoint \(3, 32, 20\), policy \(32, 20\)"):
        VLActPolicy.from_pretrained(tmp_path, config=config)
    config = PreTrainedConfig.from_pretrained(tmp_path, cli_overrides=["--gr00t_embodiment_conditioning=false",
                                                                       "--reset_heads=true"])
    fresh = VLActPolicy.from_pretrained(tmp_path, config=config)  # a fresh shared head on the kept backbone
    assert tuple(fresh.heads["gr00t"].action_in.weight.shape) == (32, 20)


def test_a_shared_checkpoint_reloads_shared(tiny_vlm, tmp_path):
    mixture_policy(tiny_vlm).save_pretrained(tmp_path)
    assert json.loads((tmp_path / "config.json").read_text())["gr00t_embodiment_conditioning"] is False
    assert VLActPolicy.from_pretrained(tmp_path).heads["gr00t"].conditioned is False


def test_the_flag_parses_from_the_command_line():
    import draccus

    from lerobot_vlact import VLActConfig

    on = draccus.parse(VLActConfig, args=["--gr00t_embodiment_conditioning=true", "--gr00t_use_state=true"])
    assert (on.gr00t_embodiment_conditioning, on.gr00t_use_state) == (True, True)
    unset = draccus.parse(VLActConfig, args=[])
    assert (unset.gr00t_embodiment_conditioning, unset.gr00t_use_state) == (None, False)
