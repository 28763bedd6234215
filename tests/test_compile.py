"""`--policy.compile_model=true` (torch.compile, inductor on CPU) gives eager's losses and chunks.

A tiny policy with the three heads, compiled, against an eager twin with the same weights: each
head's training loss (train mode, with grad) and each inference head's chunk. Tolerance: 1e-5
absolute and relative in float32 (inductor fuses and reorders the arithmetic; the differences
measured are around 2e-7). Every call has the same shapes, so each compiled block compiles once
per test. Inductor's C++ compilation dominates the time: 40-65 s per test on a loaded 2-core CPU
with a cold cache (/tmp/torchinductor_<user>), 5-30 s warm.
"""

from __future__ import annotations

import pytest
import torch
from factories import TINY_HEADS, make_batch, make_config, make_stats

from lerobot_vlact import VLActPolicy, make_vlact_pre_post_processors
from lerobot_vlact.policies.vlact.heads import HEAD_NAMES

pytestmark = pytest.mark.slow  # torch.compile (inductor) builds kernels: minutes on 2 cores

HEADS = list(HEAD_NAMES)
TOLERANCE = dict(rtol=1e-5, atol=1e-5)


def twins(tiny_vlm) -> tuple[VLActPolicy, VLActPolicy, dict]:
    def build(compile_model: bool) -> VLActPolicy:
        torch.manual_seed(0)
        config = make_config(tiny_vlm, heads=HEADS, flow_noise_draws=1, compile_model=compile_model, **TINY_HEADS)
        return VLActPolicy(config)

    eager, compiled = build(False), build(True)
    assert compiled.state_dict().keys() == eager.state_dict().keys()  # no _orig_mod prefixes
    assert all(torch.equal(a, b) for a, b in zip(eager.state_dict().values(), compiled.state_dict().values()))
    pre, _ = make_vlact_pre_post_processors(eager.config, make_stats())
    return eager, compiled, pre(make_batch())


def test_compiled_training_losses_match_eager(tiny_vlm):
    eager, compiled, batch = twins(tiny_vlm)
    losses = {}
    for name, policy in (("eager", eager), ("compiled", compiled)):
        policy.train()
        torch.manual_seed(1)  # the same flow noise and times for both
        losses[name] = policy.forward(batch)[1]
    for head in HEADS:
        expected = losses["eager"][f"loss_{head}"]
        assert losses["compiled"][f"loss_{head}"] == pytest.approx(expected, rel=1e-5, abs=1e-5), head
    assert torch._dynamo.utils.counters["stats"]["unique_graphs"] > 0  # dynamo did compile


def test_compiled_chunks_match_eager_for_every_inference_head(tiny_vlm):
    eager, compiled, batch = twins(tiny_vlm)
    noise = torch.randn(2, 4, 7, generator=torch.Generator().manual_seed(2))
    for head in HEADS:
        chunks = []
        for policy in (eager, compiled):
            policy.eval().config.inference_head = head
            chunks.append(policy.predict_action_chunk(batch, noise=noise))
        torch.testing.assert_close(chunks[1], chunks[0], **TOLERANCE, msg=head)
