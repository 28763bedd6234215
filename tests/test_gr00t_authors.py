"""The authors' GR00T network (`--policy.gr00t_network=authors`): the weight map's shapes, the
per-embodiment and state variants, the error without diffusers, and stock lerobot-train with it
(a checkpoint that restores the same network and weights). Parity with their own module:
test_gr00t_authors_original_vs_vlact.py."""

from __future__ import annotations

import importlib.util
import json

import pytest
import torch
import test_gr00t_shared as shared_test
from factories import TINY_HEADS, make_config, train_command
from safetensors.torch import load_file
from test_hub import train_in_process

from lerobot_vlact import VLActPolicy
from lerobot_vlact.policies.vlact.config_errors import VLActConfigError
from lerobot_vlact.policies.vlact.heads.base import HeadInputs
from lerobot_vlact.policies.vlact.heads.gr00t_authors import GR00TAuthorsHead, authors_state_dict_map

pytest.importorskip("diffusers", reason="the authors' GR00T network is built on LeRobot's diffusers-backed blocks")
AUTHORS = dict(TINY_HEADS, gr00t_network="authors", gr00t_hidden_size=16, gr00t_output_dim=24, gr00t_future_tokens=3,
               gr00t_max_positions=8)
FLAGS = [f"--policy.{name}={value}" for name, value in AUTHORS.items()]


def test_the_map_turns_their_linears_into_lerobots_category_weights():
    theirs = {"action_encoder.layer1.weight": torch.randn(5, 3), "action_encoder.layer1.bias": torch.randn(5),
              "action_decoder.layer2.weight": torch.randn(3, 4), "future_tokens.weight": torch.randn(2, 5),
              "model.proj_out_2.weight": torch.randn(4, 5)}
    ours = authors_state_dict_map(theirs, categories=2)
    assert sorted(ours) == ["action_decoder.layer2.W", "action_encoder.W1.W", "action_encoder.W1.b",
                            "future_tokens.weight", "model.proj_out_2.weight"]
    assert ours["action_encoder.W1.W"].shape == (2, 3, 5)
    assert torch.equal(ours["action_encoder.W1.W"][1], theirs["action_encoder.layer1.weight"].t())
    assert torch.equal(ours["action_encoder.W1.b"][0], theirs["action_encoder.layer1.bias"])
    assert ours["future_tokens.weight"] is theirs["future_tokens.weight"]
    with pytest.raises(KeyError, match="'vlln.weight': not a tensor of the authors' GR00T head"):
        authors_state_dict_map({"vlln.weight": torch.zeros(1)})


def test_per_embodiment_and_state_variants_read_the_embodiment_and_the_state(tiny_vlm):
    """`gr00t_embodiment_conditioning=true`: one category of LeRobot's blocks per embodiment;
    `gr00t_use_state=true`: their state encoder's token. Same z, noise and state: the same
    chunk for the same embodiment, another for another embodiment or another state."""
    torch.manual_seed(0)
    policy = shared_test.mixture_policy(tiny_vlm, gr00t_use_state=True, gr00t_embodiment_conditioning=True, **AUTHORS)
    head = policy.eval().heads["gr00t"]
    assert isinstance(head, GR00TAuthorsHead) and head.state_encoder is not None
    assert head.action_encoder.W1.W.shape[0] == head.action_decoder.layer2.W.shape[0] == len(shared_test.TABLE)
    for p in head.parameters():  # away from the small initial weights, so that each input shows
        p.data.add_(0.2 * torch.randn_like(p))
    z = torch.randn(1, 6, policy.backbone.hidden_size).repeat(3, 1, 1)
    noise = torch.randn(1, 4, 20).repeat(3, 1, 1)
    state = torch.randn(1, policy.config.input_features["observation.state"].shape[0]).repeat(3, 1)

    def chunk(ids, state):
        with torch.no_grad():
            return head.sample(z, torch.ones(3, 6), HeadInputs(state=state, embodiment_id=torch.tensor(ids)), noise=noise)

    same = chunk([1, 1, 0], state)
    assert torch.equal(same[0], same[1]) and (same[0] - same[2]).abs().max() > 1e-2
    moved = chunk([1, 1, 1], state + torch.tensor([[0.0], [1.0], [0.0]]))
    assert (moved[0] - moved[1]).abs().max() > 1e-2
    with pytest.raises(KeyError, match="expected 'observation.state' in the batch"):
        head.context(z, torch.ones(3, 6), HeadInputs())


def test_without_diffusers_the_error_names_the_head_and_the_fix(tiny_vlm, monkeypatch):
    find_spec = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "diffusers" else find_spec(name, *a))
    with pytest.raises(ImportError, match=r"gr00t_network=authors.*need diffusers.*lerobot_policy_vlact\[bench\]"):
        VLActPolicy(make_config(tiny_vlm, heads=["gr00t"], **AUTHORS))


@pytest.mark.libero
def test_stock_lerobot_train_with_the_authors_network_saves_a_checkpoint_that_restores_it(
        tiny_vlm, libero_demo, tmp_path, monkeypatch):
    out = tmp_path / "run"
    command = train_command(tiny_vlm, libero_demo, out, "--policy.heads=[gr00t]", *FLAGS, steps=2)
    train_in_process(command[1:], monkeypatch)
    saved = out / "checkpoints" / "last" / "pretrained_model"
    assert json.loads((saved / "config.json").read_text())["gr00t_network"] == "authors"
    weights = load_file(str(saved / "model.safetensors"))
    assert {"heads.gr00t.future_tokens.weight", "heads.gr00t.action_encoder.W2.W", "heads.gr00t.action_decoder.layer1.W",
            "heads.gr00t.model.transformer_blocks.1.attn1.to_q.weight"} <= set(weights)
    restored = VLActPolicy.from_pretrained(saved)
    head = restored.heads["gr00t"]
    assert isinstance(head, GR00TAuthorsHead)
    for name, tensor in head.state_dict().items():
        assert torch.equal(tensor, weights[f"heads.gr00t.{name}"]), name


def test_an_unknown_network_is_refused_naming_the_field(tiny_vlm):
    with pytest.raises(VLActConfigError, match=r"--policy.gr00t_network: expected one of \['vlact', 'authors'\], found 'theirs'"):
        make_config(tiny_vlm, heads=["gr00t"], gr00t_network="theirs")
