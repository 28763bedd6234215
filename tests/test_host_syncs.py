"""Inference asks the host for nothing between the backbone pass and the returned chunk (FAST: one
read per decoded token, to stop at its end token).

Counted on CPU with `lerobot_vlact.testing.host_syncs.HostSyncs` (Tensor.item / tolist / cpu /
numpy and bool / int / float of a tensor); the backbone pass itself (Qwen3-VL's position ids and
vision grid in transformers) is reported, not asserted.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from factories import CAMERAS, TINY_HEADS, make_batch, make_config, make_policy, make_stats

from lerobot_vlact import VLActPolicy, make_vlact_pre_post_processors
from lerobot_vlact.embodiments import get_embodiment
from lerobot_vlact.policies.vlact.heads import CONTINUOUS_HEADS, HEAD_NAMES

CONTINUOUS = list(CONTINUOUS_HEADS)
from lerobot_vlact.testing.host_syncs import HostSyncs


def test_the_counter_sees_each_kind_of_sync_and_where_it_came_from():
    x = torch.ones(3)
    original = torch.Tensor.item
    with HostSyncs() as syncs:
        x.sum().item()
        x.tolist()
        bool(x[0])
        if x[1]:
            float(x[2])
        torch.stack([x, x]) + 1  # device work only
    assert [name for name, _ in syncs.calls] == ["item", "tolist", "__bool__", "__bool__", "__float__"]
    assert all(where.startswith(__file__) for _, where in syncs.calls)
    assert torch.Tensor.item is original  # restored on exit
    with HostSyncs() as syncs:
        pass
    assert syncs.count == 0


def syncs_after_the_backbone(policy, obs) -> tuple[int, list]:
    """(calls inside the backbone pass, calls after it) during one predict_action_chunk."""
    with HostSyncs() as syncs:
        forward = policy.backbone.forward
        marks = []

        def marked(*args, **kwargs):
            out = forward(*args, **kwargs)
            marks.append(syncs.mark())
            return out

        policy.backbone.forward = marked
        try:
            policy.predict_action_chunk(obs)
        finally:
            del policy.backbone.forward
    assert len(marks) == 1
    return marks[0], syncs.calls[marks[0]:]


SO100 = str(Path(__file__).resolve().parents[1] / "configs/embodiments/so100_joints.yaml")
TABLE = [get_embodiment(n).spec() for n in ("franka_libero", "agilex", SO100)]


@pytest.mark.parametrize("layout", [False, True], ids=["native", "layout"])
def test_predict_action_chunk_has_no_host_sync_after_the_backbone(tiny_vlm, layout):
    # layout: a pre-trained backbone's table of three embodiments, acting as LIBERO's Franka
    extra = {"mixture_embodiments": TABLE, "embodiment": "franka_libero", "dataset_fps": 20.0} if layout else {}
    policy, pre, _ = make_policy(tiny_vlm, heads=list(HEAD_NAMES), **TINY_HEADS, **extra)
    policy.eval()
    obs = pre(make_batch(with_action=False))
    for head in CONTINUOUS:
        policy.config.inference_head = head
        backbone_calls, after = syncs_after_the_backbone(policy, obs)
        assert after == [], (head, after)
        assert backbone_calls > 0  # the counter was live: transformers' Qwen3-VL pass does sync
    policy.config.inference_head = "fast"
    decoded = []
    sample = type(policy.heads["fast"]).sample
    policy.heads["fast"].sample = lambda *a, **k: decoded.append(1) or sample(policy.heads["fast"], *a, **k)
    _, after = syncs_after_the_backbone(policy, obs)
    ours = [(name, where) for name, where in after if "/lerobot_vlact/" in where]
    steps = len([1 for name, where in ours if name == "tolist"])
    assert decoded and {where.split(":")[0].rsplit("/", 1)[-1] for _, where in ours} == {"fast.py"}, ours
    bound = policy.config.chunk_size * policy.config.action_dim + 1  # every token is at least one coefficient
    assert 1 <= steps <= bound and len(ours) == steps, ours  # one read per decoded token


def two_robot_policy_and_batch(tiny_vlm, **overrides):
    """A training-mode policy of a two-robot mixture (the 20-dim layout) and a preprocessed batch
    with one sample of each robot; the preprocessor runs on the host, before the device step."""
    torch.manual_seed(0)
    config = make_config(tiny_vlm, mixture_embodiments=TABLE[:2], dataset_fps=20.0, **overrides)
    config.output_features["action"] = type(config.output_features["action"])(config.output_features["action"].type, (20,))
    policy = VLActPolicy(config).train()
    stats = {**make_stats(), "action": {"mean": torch.zeros(20), "std": torch.ones(20)}}
    pre, _ = make_vlact_pre_post_processors(config, stats)
    raw = make_batch()
    raw["action"] = torch.randn(2, 4, 20)
    raw["observation.vlact_embodiment"] = torch.tensor([[0.0], [1.0]])
    raw["observation.vlact_sample_weight"] = torch.ones(2, 1)
    return policy, pre(raw)


@pytest.mark.parametrize("mixture_cameras", [None, [list(CAMERAS), [CAMERAS[0]]]], ids=["all-cameras", "per-embodiment"])
def test_a_training_step_reads_the_host_once_for_logging(tiny_vlm, mixture_cameras):
    """Two embodiments, three heads, captions off: VLAct's own code asks the device for one read
    per step (the logged per-head losses); what transformers' Qwen3-VL reads is reported. With
    per-embodiment cameras (the second robot has one), which images a prompt holds is host work."""
    policy, batch = two_robot_policy_and_batch(tiny_vlm, heads=list(HEAD_NAMES), mixture_cameras=mixture_cameras,
                                               **TINY_HEADS)
    policy.forward(batch)[0].backward()  # warm-up
    with HostSyncs() as syncs:
        loss, info = policy.forward(batch)
        loss.backward()
    ours = [(name, where.split(":")[0].rsplit("/", 1)[-1]) for name, where in syncs.calls if "/lerobot_vlact/" in where]
    # the logged losses, and FAST's tokenizer: one copy of the (B, T, 20) targets to the host
    assert ours == [("cpu", "fast.py"), ("numpy", "fast.py"), ("tolist", "modeling_vlact.py")], ours
    # agilex's joints: each wrap-aware head also logs its wrap term, in the same read
    assert set(info) == {f"loss_{name}" for name in HEAD_NAMES} | {f"wrap_{name}" for name in ("oft", "pi", "gr00t")}
