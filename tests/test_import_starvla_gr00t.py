"""`vlact-import-starvla` carries the authors' GR00T head: their `FlowmatchingActionHead` built from
their own module (VLACT_STARVLA_SRC; skipped with the reason where it is unset or does not import)
with random weights, saved in their format (`torch.save` of the framework's state dict, the head
under `gr00t_action_model.`, config.yaml beside the run); the imported head is the authors'
network (`gr00t_network=authors`) with their sizes, and samples their chunk from the same noise."""

from __future__ import annotations

import json

import pytest
import torch
import yaml
from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.types import FeatureType, PolicyFeature
from safetensors.torch import load_file
from test_parity_starvla import config, gr00t_module  # noqa: F401 (fixture)
from transformers import Qwen3VLForConditionalGeneration

from lerobot_vlact.policies.vlact.heads.base import HeadInputs
from lerobot_vlact.policies.vlact.heads.gr00t import build_gr00t
from lerobot_vlact.tools.import_starvla import import_starvla

CHUNK = 4
ACTION_MODEL = dict(action_model_type="tiny", hidden_size=16, num_inference_timesteps=3, state_dim=None,
                    num_target_vision_tokens=3, add_pos_embed=True, max_seq_len=8, noise_beta_alpha=1.5,
                    noise_beta_beta=1.0, noise_s=0.999, num_timestep_buckets=1000, repeated_diffusion_steps=2,
                    action_horizon=CHUNK)


def test_their_gr00t_head_is_imported_as_the_authors_network(tiny_vlm, gr00t_module, monkeypatch, tmp_path):
    vlm = Qwen3VLForConditionalGeneration.from_pretrained(tiny_vlm)
    z_dim = vlm.config.text_config.hidden_size
    dit = {"num_layers": 2, "output_dim": 24, "cross_attention_dim": z_dim, "dropout": 0.2,
           "interleave_self_attention": True, "positional_embeddings": None, "num_attention_heads": 4,
           "attention_head_dim": 8}
    monkeypatch.setitem(gr00t_module.DiTConfig, "tiny", {"input_embedding_dim": 32, "attention_head_dim": 8,
                                                         "num_attention_heads": 4})
    torch.manual_seed(7)
    theirs = gr00t_module.FlowmatchingActionHead(config(**ACTION_MODEL, diffusion_model_cfg=dit)).eval()
    for p in theirs.parameters():
        p.data.add_(0.05 * torch.randn_like(p))
    state = {f"qwen_vl_interface.model.{k}": v for k, v in vlm.state_dict().items()}
    state.update({f"gr00t_action_model.{k}": v for k, v in theirs.state_dict().items()})
    run_dir = tmp_path / "pretrain_vlact"
    (run_dir / "checkpoints").mkdir(parents=True)
    torch.save(state, run_dir / "checkpoints" / "steps_100_pytorch_model.pt")
    action_model = dict(ACTION_MODEL, action_dim=20, future_action_window_size=CHUNK - 1, diffusion_model_cfg=dit)
    (run_dir / "config.yaml").write_text(yaml.safe_dump({"framework": {
        "name": "QwenHybrid_xrobot_padding", "heads": "gr00t", "qwenvl": {"base_vlm": tiny_vlm},
        "action_model": action_model}}))

    out = tmp_path / "imported"
    report = import_starvla(run_dir / "checkpoints" / "steps_100_pytorch_model.pt", out)
    assert report["gr00t_head"] == len(theirs.state_dict()) and report["unmapped"] == []
    stored = json.loads((out / "config.json").read_text())
    assert {k: stored[k] for k in ("heads", "gr00t_network", "gr00t_width", "gr00t_depth", "gr00t_heads",
                                   "gr00t_hidden_size", "gr00t_output_dim", "gr00t_future_tokens",
                                   "gr00t_max_positions", "gr00t_interleave_self_attention", "gr00t_block_positions",
                                   "gr00t_dropout", "gr00t_use_state", "chunk_size", "flow_steps",
                                   "flow_noise_draws", "reset_heads")} == {
        "heads": ["gr00t"], "gr00t_network": "authors", "gr00t_width": 32, "gr00t_depth": 2, "gr00t_heads": 4,
        "gr00t_hidden_size": 16, "gr00t_output_dim": 24, "gr00t_future_tokens": 3, "gr00t_max_positions": 8,
        "gr00t_interleave_self_attention": True, "gr00t_block_positions": 0, "gr00t_dropout": 0.2,
        "gr00t_use_state": False, "chunk_size": CHUNK, "flow_steps": 3, "flow_noise_draws": 2, "reset_heads": True}

    restored = PreTrainedConfig.from_pretrained(out)
    restored.output_features = {"action": PolicyFeature(FeatureType.ACTION, (20,))}
    ours = build_gr00t(restored, z_dim, 0, 1).eval()
    weights = load_file(str(out / "model.safetensors"))
    ours.load_state_dict({k[len("heads.gr00t."):]: v for k, v in weights.items() if k.startswith("heads.gr00t.")},
                         strict=True)
    z = torch.randn(2, 5, z_dim)
    noise = torch.randn(2, CHUNK, 20)
    randn = torch.randn
    with monkeypatch.context() as patch:  # their start: torch.randn(size=(B, horizon, action_dim))
        patch.setattr(torch, "randn", lambda *a, **kw: noise.clone() if kw.get("size") == noise.shape else randn(*a, **kw))
        expected = theirs.predict_action(z)
    with torch.no_grad():
        chunk = ours.sample(z, torch.ones(2, 5), HeadInputs(), noise=noise.clone())
    assert (expected - noise).abs().max() > 0.1
    assert (chunk - expected).abs().max() < 1e-5


def test_a_gr00t_head_without_its_chunk_in_config_yaml_is_refused(tmp_path):
    from lerobot_vlact.tools.starvla_gr00t import gr00t_head

    state = {"gr00t_action_model.future_tokens.weight": torch.zeros(3, 32),
             "gr00t_action_model.position_embedding.weight": torch.zeros(8, 32)}
    with pytest.raises(ValueError, match="expected framework.action_model.future_action_window_size in config.yaml"):
        gr00t_head(state, "gr00t_action_model.", {}, "run/config.yaml")
