"""The head contract: one registry entry per head, fields/compile targets/queries declared by the head,
and a third-party head (tests/heads_for_tests/mean_head.py) that trains through stock lerobot-train.
"""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import draccus
import pytest
import torch
from factories import BIN, ENV, make_config
from lerobot.configs.policies import PreTrainedConfig

from lerobot_vlact import VLActConfig, VLActPolicy
from lerobot_vlact.policies.vlact.config_errors import VLActConfigError
from lerobot_vlact.policies.vlact.heads import FLOW_HEADS, HEAD_NAMES, HEADS, HeadSpec, OFTHead, PIHead
from lerobot_vlact.policies.vlact.heads import registry
from lerobot_vlact.policies.vlact.heads.flow import FlowFields
from lerobot_vlact.policies.vlact.heads.queries import assign_query_positions, query_embeddings
from lerobot_vlact.policies.vlact.heads.spec import HeadFields

PACKAGE = Path(__file__).parents[1] / "lerobot_vlact"
TEST_HEADS = Path(__file__).parent / "heads_for_tests"


def test_registry_is_the_one_list_of_heads():
    assert HEAD_NAMES == ("oft", "pi", "gr00t", "fast")
    assert FLOW_HEADS == ("pi", "gr00t")
    assert [g.__name__ for g in registry.FIELD_GROUPS] == ["OFTFields", "PIFields", "FlowFields", "GR00TFields",
                                                           "FASTFields"]
    assert [name for name, spec in HEADS.items() if spec.head_class.emits_tokens] == ["fast"]
    assert HEADS["oft"].head_class.compile_targets == ("forward",)
    assert HEADS["pi"].head_class.compile_targets == HEADS["gr00t"].head_class.compile_targets == ("velocity",)


def test_head_fields_keep_their_flags_and_defaults():
    config = draccus.parse(VLActConfig, args=["--oft_hidden_dim=64", "--pi_width=32", "--gr00t_use_state=true",
                                              "--flow_steps=7", "--gr00t_depth=3"])
    assert (config.oft_hidden_dim, config.pi_width, config.gr00t_use_state, config.flow_steps) == (64, 32, True, 7)
    assert (config.oft_num_blocks, config.pi_depth, config.gr00t_depth, config.flow_noise_draws) == (2, 28, 3, 2)
    assert (config.pi_heads, config.pi_mlp_dim, config.gr00t_width, config.gr00t_heads) == (16, 3072, 768, 12)
    assert (config.flow_beta_alpha, config.flow_beta_beta, config.flow_time_scale) == (1.5, 1.0, 0.999)
    with pytest.raises(VLActConfigError, match=r"--policy.flow_noise_draws / --policy.flow_steps: expected >= 1, found 2 / 0"):
        VLActConfig(flow_steps=0)


def test_a_config_json_with_the_head_fields_loads(tmp_path):
    """The keys a checkpoint of 6173a1b (before the field groups) wrote for its heads."""
    saved = {"type": "vlact", "heads": ["oft", "pi"], "oft_hidden_dim": 96, "oft_num_blocks": 1, "pi_width": 48,
             "pi_depth": 3, "pi_heads": 4, "pi_mlp_dim": 80, "gr00t_width": 40, "gr00t_depth": 5,
             "gr00t_heads": 2, "gr00t_use_state": True, "flow_noise_draws": 3, "flow_steps": 6,
             "flow_beta_alpha": 2.0, "flow_beta_beta": 1.5, "flow_time_scale": 0.99}
    (tmp_path / "config.json").write_text(json.dumps(saved))
    config = PreTrainedConfig.from_pretrained(tmp_path)
    assert isinstance(config, VLActConfig)
    assert {key: getattr(config, key) for key in saved if key != "type"} == {k: v for k, v in saved.items() if k != "type"}


def test_spec_refuses_what_the_contract_does_not_allow():
    with pytest.raises(ValueError, match=r"head name: expected a Python identifier .* found 'my-head'"):
        HeadSpec("my-head", OFTHead, lambda *a: None)
    with pytest.raises(TypeError, match=r"head 'x': expected head_class to subclass ActionHead, found <class 'int'>"):
        HeadSpec("x", int, lambda *a: None)
    with pytest.raises(TypeError, match=r"head 'x': expected each field group to be a dataclass deriving from HeadFields"):
        HeadSpec("x", OFTHead, lambda *a: None, (HeadFields,))


class FakePoint:
    def __init__(self, name, value, loaded):
        self.name, self.value, self.loaded = name, value, loaded

    def load(self):
        return self.loaded


def test_a_bad_entry_point_is_named(monkeypatch):
    def points(found):
        monkeypatch.setattr(registry, "entry_points", lambda group: [found] if group == "lerobot_vlact.heads" else [])

    points(FakePoint("mean", "pkg:SPEC", object()))
    with pytest.raises(TypeError, match=r"entry point 'mean' = 'pkg:SPEC' of group 'lerobot_vlact.heads': expected a HeadSpec, found object"):
        registry._plugin_specs()
    points(FakePoint("mean", "pkg:SPEC", HEADS["oft"]))
    with pytest.raises(ValueError, match=r"expected the spec's name to be the entry point's, found 'oft'"):
        registry._plugin_specs()
    with pytest.raises(ValueError, match=r"head 'oft': registered twice"):
        registry._collect([*registry.BUILT_IN, HEADS["oft"]])


def test_a_head_field_that_would_shadow_another_is_refused():
    from dataclasses import make_dataclass

    shadow = make_dataclass("ShadowFields", [("chunk_size", int, 3)], bases=(HeadFields,))
    heads = {"shadow": HeadSpec("shadow", OFTHead, lambda *a: None, (shadow,))}
    with pytest.raises(TypeError, match=r"head 'shadow': field 'chunk_size' of ShadowFields is already a field of VLActConfig"):
        registry.check_field_names(heads, ["chunk_size", "heads"])
    twin = make_dataclass("TwinFields", [("oft_hidden_dim", int, 3)], bases=(HeadFields,))
    heads = {**HEADS, "twin": HeadSpec("twin", OFTHead, lambda *a: None, (twin,))}
    with pytest.raises(TypeError, match=r"field 'oft_hidden_dim' of TwinFields is already declared by OFTFields"):
        registry.check_field_names(heads, [])
    registry.check_field_names(HEADS, ["chunk_size"])  # the built-ins: FlowFields is shared, not repeated


def test_two_query_owning_heads_get_their_own_positions():
    flow = PIHead(8, 8, 1, 2, 8, chunk_size=3, action_dim=2, flow=FlowFields())
    heads = torch.nn.ModuleDict({"a": OFTHead(8, 16, 0, 3, 2), "flow": flow, "b": OFTHead(8, 16, 0, 2, 2)})
    assert assign_query_positions(heads) == 5
    assert heads["a"].query_positions == slice(-5, -2) and heads["b"].query_positions == slice(-2, None)
    z = torch.arange(9.0)[None, :, None].expand(1, 9, 8)  # position i holds the value i
    assert z[:, heads["a"].query_positions, 0].tolist() == [[4.0, 5.0, 6.0]]
    assert z[:, heads["b"].query_positions, 0].tolist() == [[7.0, 8.0]]
    stacked = query_embeddings(heads)
    assert torch.equal(stacked, torch.cat([heads["a"].query_embeddings, heads["b"].query_embeddings]))


def test_a_single_owner_keeps_todays_queries_and_names(tiny_vlm):
    policy = VLActPolicy(make_config(tiny_vlm, heads=["pi", "oft"], pi_width=16, pi_depth=1, pi_heads=2, pi_mlp_dim=16,
                                       pi_kv_heads=1, pi_head_dim=8))
    assert policy.n_queries == 4 and policy.heads["oft"].query_positions == slice(-4, None)
    assert query_embeddings(policy.heads) is policy.heads["oft"].query_embeddings
    ids, _ = policy.backbone.tokenize(["franka: pick"], 2, policy.n_queries)
    assert ids[0, -4:].tolist() == [policy.backbone.action_query_id] * 4
    assert (ids == policy.backbone.action_query_id).sum().item() == 4
    assert "heads.oft.query_embeddings" in policy.state_dict()


def test_no_package_file_names_the_test_head():
    for path in PACKAGE.rglob("*.py"):
        text = path.read_text()
        assert "mean_scale" not in text and "heads_for_tests" not in text, path


def install_test_head(site: Path) -> dict:
    """A `.dist-info` folder whose entry point registers tests/heads_for_tests/mean_head.py; the env to use it."""
    info = site / "vlact_test_heads-0.0.0.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: vlact-test-heads\nVersion: 0.0.0\n")
    (info / "entry_points.txt").write_text("[lerobot_vlact.heads]\nmean = mean_head:SPEC\n")
    path = os.pathsep.join(p for p in (str(site), str(TEST_HEADS), str(Path(__file__).parent), ENV.get("PYTHONPATH")) if p)
    return {**ENV, "PYTHONPATH": path}


def run_with(env: dict, cmd: list[str]) -> subprocess.CompletedProcess:
    result = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    output = result.stdout + result.stderr
    assert result.returncode == 0, f"{' '.join(cmd)}\nexit {result.returncode}\n{output[-6000:]}"
    return result


ACT = """
import json, sys
from factories import make_batch
from lerobot.configs.policies import PreTrainedConfig
from lerobot.policies.factory import make_pre_post_processors
from lerobot_vlact import VLActPolicy
from lerobot_vlact.policies.vlact.heads import HeadInputs

config = PreTrainedConfig.from_pretrained(sys.argv[1], cli_overrides=["--inference_head=mean"])
policy = VLActPolicy.from_pretrained(sys.argv[1], config=config).eval()
pre, post = make_pre_post_processors(config, pretrained_path=sys.argv[1])
batch = pre(make_batch(batch_size=1, with_action=False))
chunk = policy.predict_action_chunk(batch)
z, z_mask = policy._encode(batch)
mean, oft = (policy.heads[name].sample(z, z_mask, HeadInputs()) for name in ("mean", "oft"))
action = post(policy.select_action(batch))
print(json.dumps({"scale": policy.heads["mean"].scale, "head": config.active_inference_head,
                  "from_mean": (chunk - mean).abs().max().item(), "from_oft": (chunk - oft).abs().max().item(),
                  "action_shape": list(action.shape)}))
"""


@pytest.mark.subprocess
def test_a_plugin_head_trains_through_lerobot_train_and_acts_after_reload(tiny_vlm, tmp_path):
    from lerobot_vlact.testing.datasets_like import libero_like

    data = libero_like(tmp_path / "libero_like", steps=12)
    env = install_test_head(tmp_path / "site")
    out = tmp_path / "run"
    trained = run_with(env, [
        str(BIN / "lerobot-train"), "--policy.type=vlact", f"--policy.vlm_name_or_path={tiny_vlm}",
        "--policy.dtype=float32", "--policy.device=cpu", "--policy.push_to_hub=false", "--policy.chunk_size=4",
        "--policy.n_action_steps=4", "--policy.oft_hidden_dim=32", "--policy.image_size=[64,64]",
        '--policy.heads=["oft","mean"]', "--policy.mean_scale=0.5",
        "--dataset.repo_id=local/libero_like", f"--dataset.root={data}", f"--output_dir={out}", "--steps=2",
        "--batch_size=2", "--num_workers=0", "--save_freq=2", "--log_freq=1", "--wandb.enable=false"])
    log = trained.stdout + trained.stderr
    assert "loss_mean:" in log and "loss_oft:" in log
    model = out / "checkpoints" / "last" / "pretrained_model"
    saved = json.loads((model / "config.json").read_text())
    assert saved["heads"] == ["oft", "mean"] and saved["mean_scale"] == 0.5
    acted = json.loads(run_with(env, [str(BIN / "python"), "-c", ACT, str(model)]).stdout.splitlines()[-1])
    assert acted["scale"] == 0.5 and acted["head"] == "mean" and acted["action_shape"] == [1, 7]
    assert acted["from_mean"] == 0.0 and acted["from_oft"] > 1e-3
