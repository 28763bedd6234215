"""OFT action queries: placeholders through every LLM layer ("observed", the paper's and the authors'
appended query tokens) against learned vectors injected at the first trainable layer (older checkpoints)."""

from __future__ import annotations

import json

import pytest
import torch
from factories import make_batch, make_policy

from lerobot_vlact import VLActPolicy
from lerobot_vlact.policies.vlact import modeling_vlact
from lerobot_vlact.policies.vlact.config_errors import VLActConfigError


def first_trainable_inputs(policy, batch) -> torch.Tensor:
    """The query positions of the first trainable LLM layer's input, after the queries are placed."""
    layer = policy.backbone.vlm.model.language_model.layers[policy.backbone.query_layer]
    seen = {}
    handle = layer.register_forward_pre_hook(lambda module, args: seen.__setitem__("h", args[0]))
    try:
        with torch.no_grad():
            policy._encode(batch)
    finally:
        handle.remove()
    return seen["h"][:, -policy.n_queries:]


def two_images(pre):
    batch = pre(make_batch())
    other = dict(batch)
    other["observation.images.image"] = 1.0 - batch["observation.images.image"]
    return batch, other


@pytest.mark.parametrize("mode", ["observed", "injected"])
def test_query_states_at_the_first_trainable_layer_see_the_image_only_when_observed(tiny_vlm, mode):
    policy, pre, _ = make_policy(tiny_vlm, freeze_vision_encoder=True, freeze_llm_layers=1, oft_query_mode=mode)
    assert policy.backbone.query_layer == 1
    batch, other = two_images(pre)
    states, other_states = first_trainable_inputs(policy, batch), first_trainable_inputs(policy, other)
    if mode == "observed":
        assert (states - other_states).abs().amax() > 1e-4  # 1 frozen layer over the images already
    else:
        queries = policy.heads["oft"].query_embeddings.detach()
        assert torch.equal(states, other_states) and torch.equal(states[0], queries)


def test_observed_queries_start_as_the_bare_placeholders(tiny_vlm, monkeypatch):
    """Zero learned vectors at init: z is bit-identical to the pass over the placeholders alone."""
    policy, pre, _ = make_policy(tiny_vlm, freeze_llm_layers=1)
    assert policy.config.oft_query_mode == "observed"
    assert torch.count_nonzero(policy.heads["oft"].query_embeddings) == 0
    batch = pre(make_batch())
    with torch.no_grad():
        z, _ = policy._encode(batch)
        with monkeypatch.context() as patch:
            patch.setattr(modeling_vlact, "query_embeddings", lambda heads: None)
            bare, _ = policy._encode(batch)
        policy.heads["oft"].query_embeddings.add_(0.5)
        moved, _ = policy._encode(batch)
    assert torch.equal(z, bare)
    k = policy.n_queries
    assert not torch.allclose(moved[:, -k:], z[:, -k:])
    assert torch.equal(moved[:, :-k], z[:, :-k])  # causal: no prompt position reads the queries


class SavedForBackward:
    """Counts the tensors autograd saves for backward while a module runs (pack hooks)."""

    def __init__(self, module):
        self.count = 0
        self._context = None
        module.register_forward_pre_hook(self._enter)
        module.register_forward_hook(self._exit)

    def _pack(self, tensor):
        self.count += 1
        return tensor

    def _enter(self, module, args):
        self._context = torch.autograd.graph.saved_tensors_hooks(self._pack, lambda tensor: tensor)
        self._context.__enter__()

    def _exit(self, module, args, output):
        self._context.__exit__(None, None, None)


@pytest.mark.parametrize("freeze_embeddings", [True, False])
def test_frozen_layers_save_nothing_for_backward_unless_something_below_trains(tiny_vlm, freeze_embeddings):
    policy, pre, _ = make_policy(tiny_vlm, freeze_vision_encoder=True, freeze_llm_layers=1,
                                 freeze_embeddings=freeze_embeddings)
    layers = policy.backbone.vlm.model.language_model.layers
    frozen, trainable = SavedForBackward(layers[0]), SavedForBackward(layers[1])
    vision = SavedForBackward(policy.backbone.vlm.model.visual)
    policy.train()
    loss, _ = policy.forward(pre(make_batch()))
    loss.backward()
    assert policy.heads["oft"].query_embeddings.grad.abs().sum() > 0
    assert trainable.count > 0 and vision.count == 0
    if freeze_embeddings:
        assert frozen.count == 0
    else:  # the embedding table trains: backward must run through the frozen layer
        assert frozen.count > 0


def test_a_checkpoint_older_than_the_field_keeps_its_injected_queries(tiny_vlm, tmp_path):
    policy, pre, _ = make_policy(tiny_vlm, oft_query_mode="injected")
    policy.save_pretrained(tmp_path)
    stored = json.loads((tmp_path / "config.json").read_text())
    assert stored["oft_query_mode"] == "injected"
    del stored["oft_query_mode"]
    (tmp_path / "config.json").write_text(json.dumps(stored))
    restored = VLActPolicy.from_pretrained(tmp_path)
    assert restored.config.oft_query_mode == "injected" and restored.query_mode == "injected"
    batch = pre(make_batch(with_action=False))
    policy.eval(), restored.eval()
    with torch.no_grad():
        torch.testing.assert_close(restored.predict_action_chunk(batch), policy.predict_action_chunk(batch))


def test_a_new_checkpoint_records_observed_and_reloads_it(tiny_vlm, tmp_path):
    policy, _, _ = make_policy(tiny_vlm)
    policy.save_pretrained(tmp_path)
    assert json.loads((tmp_path / "config.json").read_text())["oft_query_mode"] == "observed"
    assert VLActPolicy.from_pretrained(tmp_path).query_mode == "observed"


def test_an_unknown_query_mode_names_the_flag(tiny_vlm):
    with pytest.raises(VLActConfigError, match=r"--policy.oft_query_mode: expected one of \['observed', 'injected'\], "
                                         r"found 'learned'"):
        make_policy(tiny_vlm, oft_query_mode="learned")
