"""The memory plan of the paper's configuration (bench/memory_plan.py): the plugin's own 4B policy built
on the meta device, its size against the architecture's published one, and the plan's byte arithmetic."""

import re
import sys
from pathlib import Path

import pytest
import torch
from transformers import AutoTokenizer

from factories import TINY_HEADS, make_batch, make_policy

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "bench"))
import memory_plan  # noqa: E402

# One Qwen3-VL-4B decoder layer, from its published dimensions (hidden 2560, 32 query heads and 8
# key/value heads of 128, MLP 9728): q, k, v, o, gate, up, down, two RMSNorms and the q/k norms.
LAYER = 2560 * 4096 + 2 * 2560 * 1024 + 4096 * 2560 + 3 * 2560 * 9728 + 2 * 2560 + 2 * 128
HALF = 18 * LAYER  # freeze_llm_layers 0.5 of 36 layers


@pytest.fixture(scope="module")
def built(tiny_vlm):
    policy = memory_plan.build_policy(memory_plan.recipe_fields(), AutoTokenizer.from_pretrained(tiny_vlm))
    return policy, {row.label: row for row in memory_plan.module_rows(policy)}


def test_the_backbone_has_the_published_size_of_qwen3_vl_4b(built):
    policy, rows = built
    counts = memory_plan.backbone_counts(policy)
    # The model card: 4.438B parameters in all (the Hub: "4.44B"), 415.3M of them the vision tower.
    assert abs(counts["total"] / 4.438e9 - 1) < 0.01
    assert abs(counts["vision"] / 415.3e6 - 1) < 0.01
    assert rows["LLM layers 0-17"].params == HALF and rows["LLM layers 18-35"].params == HALF
    assert rows["token embeddings (= lm_head, tied)"].params == 151936 * 2560  # counted once: lm_head is tied
    assert "lm_head" not in rows


def test_the_split_is_the_recipes_freezing_and_what_the_optimizer_gets(built):
    policy, rows = built
    frozen = {label for label, row in rows.items() if not row.trainable}
    assert frozen == {"vision patch + position embedding", "vision blocks 0-23", "vision mergers (final + deepstack)",
                      "LLM layers 0-17"}  # the authors' recipe trains the embeddings
    optimised = sum(p.numel() for group in policy.get_optim_params() for p in group["params"])
    assert optimised == sum(row.params for row in rows.values() if row.trainable)
    assert sum(p.numel() for p in policy.parameters() if not p.requires_grad) == sum(
        rows[label].params for label in frozen)


def test_fsdp_on_8_gpus_holds_an_eighth_of_ddps_weights_gradients_and_adamw(built):
    _, rows = built
    model = memory_plan.BYTE_MODELS["recipe"]
    trained = memory_plan.row_bytes(rows["LLM layers 18-35"], model, (8, 16))
    # fp32: 4 B weights + 4 B gradients + 8 B AdamW moments; DDP adds a 4 B bucket per trainable parameter.
    assert (trained["weights"], trained["grads"], trained["optimizer"], trained["ddp_buckets"]) == (
        4 * HALF, 4 * HALF, 8 * HALF, 4 * HALF)
    assert trained["ddp_total"] == 20 * HALF
    assert trained["fsdp_8"] == (4 * HALF + 4 * HALF + 8 * HALF) / 8 == 2 * HALF
    assert trained["fsdp_16"] == HALF
    frozen = memory_plan.row_bytes(rows["LLM layers 0-17"], model, (8,))
    assert frozen["fsdp_8"] == 4 * HALF / 8


def test_frozen_parameters_carry_no_gradient_or_optimizer_bytes(built):
    _, rows = built
    for model in memory_plan.BYTE_MODELS.values():
        for row in rows.values():
            if not row.trainable:
                b = memory_plan.row_bytes(row, model, (8,))
                assert (b["grads"], b["optimizer"], b["ddp_buckets"]) == (0, 0, 0), row.label
                assert b["ddp_total"] == b["weights"] == row.params * model.frozen_weight


def test_the_byte_model_is_what_autograd_and_lerobots_adamw_allocate(tiny_vlm):
    """The recipe's byte model on a tiny policy trained one step under bf16 autocast, the recipe's freezing."""
    policy, pre, _ = make_policy(tiny_vlm, dtype="bfloat16", heads=["oft", "pi", "gr00t"], freeze_vision_encoder=True,
                                 freeze_llm_layers=0.5, **TINY_HEADS)
    optimizer = policy.config.get_optimizer_preset().build(policy.get_optim_params())  # what lerobot-train builds
    with torch.autocast("cpu", dtype=torch.bfloat16):
        loss, _ = policy.forward(pre(make_batch()))
    loss.backward()
    optimizer.step()
    params = list(policy.parameters())
    trainable = [p for p in params if p.requires_grad]
    assert {p.dtype for p in params} == {torch.float32}  # --policy.dtype=bfloat16 leaves the weights fp32
    assert all(p.grad is None for p in params if not p.requires_grad) and any(not p.requires_grad for p in params)
    assert sum(p.grad.nbytes for p in trainable) == 4 * sum(p.numel() for p in trainable)
    moments = [t for state in optimizer.state.values() for key, t in state.items() if key != "step"]
    assert sum(t.nbytes for t in moments) == 8 * sum(p.numel() for p in trainable)


def test_ddp_keeps_a_bucket_of_4_bytes_per_trainable_parameter_beside_the_gradients(tiny_vlm, tmp_path):
    """DDP as lerobot-train wraps the policy (accelerate's DistributedDataParallelKwargs with LeRobot's
    find_unused_parameters=True): one process over gloo."""
    import torch.distributed as dist
    from accelerate.utils import DistributedDataParallelKwargs

    policy, _, _ = make_policy(tiny_vlm, heads=["oft", "pi", "gr00t"], freeze_vision_encoder=True,
                               freeze_llm_layers=0.5, **TINY_HEADS)
    dist.init_process_group("gloo", store=dist.FileStore(str(tmp_path / "store"), 1), rank=0, world_size=1)
    try:
        kwargs = DistributedDataParallelKwargs(find_unused_parameters=True).to_kwargs()
        logged = torch.nn.parallel.DistributedDataParallel(policy, **kwargs)._get_ddp_logging_data()
    finally:
        dist.destroy_process_group()
    trainable = sum(p.numel() for p in policy.parameters() if p.requires_grad)
    assert logged["gradient_as_bucket_view"] == 0  # the buckets are not the gradients' storage
    assert sum(map(int, re.findall(r"\d+", str(logged["bucket_sizes"])))) == 4 * trainable
    assert memory_plan.BYTE_MODELS["recipe"].ddp_bucket == 4


def test_a_config_file_without_a_vlact_policy_is_refused(tmp_path):
    path = tmp_path / "act.yaml"
    path.write_text("policy:\n  type: act\n")
    with pytest.raises(ValueError, match=r"act.yaml: expected a `policy:` section with type: vlact, found .*'act'"):
        memory_plan.recipe_fields(path)
