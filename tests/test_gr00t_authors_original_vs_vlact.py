"""The authors' GR00T network (`--policy.gr00t_network=authors`) against their own
`FlowmatchingActionHead` (starVLA's GR00T_ActionHeader.py, read from VLACT_STARVLA_SRC; skipped
with the reason where it is unset or their module does not import, e.g. without diffusers).

Their head is built tiny (a "tiny" entry in their DiT size table: 4 heads x 8, 2 blocks,
3 future tokens; interleaved without a block position code, and their DiT's defaults); ours through the policy with the
same sizes, then given their weights through `authors_state_dict_map`. The batch and masks are
test_parity_starvla's two robots (franka + agilex, a cleaned step, padded steps, a joint at
+-179 deg, weights 8 : 1); both draw the same noise and t, and both run in eval mode (their
dropout and ours draw different random numbers in training)."""

from __future__ import annotations

import pytest
import torch
from test_losses import mixture_policy
from test_parity_starvla import (T, authors_masks, config, flow_draws, framework,  # noqa: F401 (fixtures)
                                 framework_class, gr00t_module, loss_module, our_loss, two_robots)

from lerobot_vlact.policies.vlact.heads.base import HeadInputs
from lerobot_vlact.policies.vlact.heads.gr00t_authors import GR00TAuthorsHead, authors_state_dict_map

EIGHT_TO_ONE = {"franka_libero": 8.0, "agilex": 1.0}
SIZES = dict(gr00t_width=32, gr00t_depth=2, gr00t_heads=4, gr00t_hidden_size=16, gr00t_output_dim=24,
             gr00t_future_tokens=3, gr00t_max_positions=8)
# Their DiT settings (diffusion_model_cfg) and ours: GR00T N1.5's (interleaved self-attention, no
# position code in the blocks), and their DiT's defaults (cross-attention only, a 512-row code).
VARIANTS = {
    "interleaved": ({"interleave_self_attention": True, "positional_embeddings": None},
                    {"gr00t_interleave_self_attention": True, "gr00t_block_positions": 0}),
    "dit_defaults": ({}, {"gr00t_interleave_self_attention": False, "gr00t_block_positions": 512}),
}


@pytest.fixture(params=list(VARIANTS))
def pair(request, tiny_vlm, monkeypatch, gr00t_module):
    """(our policy, its preprocessor, their head) with the same weights, both in eval mode."""
    their_dit, our_dit = VARIANTS[request.param]
    policy, pre = mixture_policy(tiny_vlm, ["gr00t"], embodiment_loss_weights=EIGHT_TO_ONE, gr00t_network="authors",
                                 **SIZES, **our_dit)
    z_dim = policy.backbone.hidden_size
    monkeypatch.setitem(gr00t_module.DiTConfig, "tiny",
                        {"input_embedding_dim": 32, "attention_head_dim": 8, "num_attention_heads": 4})
    cfg = config(hidden_size=16, action_model_type="tiny", action_horizon=T, num_inference_timesteps=policy.config.flow_steps,
                 state_dim=None, num_target_vision_tokens=3, add_pos_embed=True, max_seq_len=8, noise_beta_alpha=1.5,
                 noise_beta_beta=1.0, noise_s=0.999, num_timestep_buckets=1000,
                 diffusion_model_cfg={"num_layers": 2, "output_dim": 24, "cross_attention_dim": z_dim, "dropout": 0.2,
                                      **their_dit})
    torch.manual_seed(3)
    theirs = gr00t_module.FlowmatchingActionHead(cfg)
    for p in theirs.parameters():  # away from their zero biases, so every tensor matters
        p.data.add_(0.05 * torch.randn_like(p))
    ours = policy.heads["gr00t"]
    assert isinstance(ours, GR00TAuthorsHead)
    missing, unexpected = ours.load_state_dict(authors_state_dict_map(theirs.state_dict()), strict=True)
    assert not missing and not unexpected
    return policy.eval(), pre, theirs.eval()


def captured_z(policy, pre, monkeypatch):
    """Our backbone's z for the two-robot batch, recorded where the head reads it."""
    target, _, pad, _ = two_robots()
    head, seen = policy.heads["gr00t"], {}
    context = head.context

    def recording(z, z_mask, inputs):
        seen["z"] = z.detach()
        return context(z, z_mask, inputs)

    with monkeypatch.context() as patch:
        patch.setattr(head, "context", recording)
        our_loss(policy, pre, target, pad)
    return seen["z"]


def test_same_weights_give_the_authors_velocity_and_loss(pair, monkeypatch, framework):
    policy, pre, theirs = pair
    target, _, pad, step_valid = two_robots()
    draws = policy.config.flow_noise_draws
    noise, t, _, _ = flow_draws(target, draws)
    z = captured_z(policy, pre, monkeypatch)
    head, velocities = policy.heads["gr00t"], {}
    velocity = head.velocity

    def recording(x_t, t_, context):
        velocities["ours"] = velocity(x_t, t_, context)
        return velocities["ours"]

    with monkeypatch.context() as patch:
        patch.setattr(torch, "randn_like", lambda x, **kw: noise.clone())
        patch.setattr(head, "sample_time", lambda n, device: t.clone())
        patch.setattr(head, "velocity", recording)
        ours = our_loss(policy, pre, target, pad)

    valid, dims, angular, weights = authors_masks(framework, step_valid, draws)
    actions = target.nan_to_num(0.0).repeat(draws, 1, 1)
    theirs.sample_time = lambda n, device, dtype: t.clone()
    hook = theirs.action_decoder.register_forward_hook(lambda m, i, out: velocities.update(theirs=out[:, -T:]))
    randn = torch.randn
    with monkeypatch.context() as patch:  # their noise: torch.randn(actions.shape, ...)
        patch.setattr(torch, "randn", lambda *size, **kw: noise.clone() if size == (noise.shape,) else randn(*size, **kw))
        their_loss = theirs(z.repeat(draws, 1, 1), actions, action_valid_mask=valid, action_dim_mask=dims,
                            angular_dim_mask=angular, action_loss_weights=weights).item()
    hook.remove()
    diff = (velocities["ours"] - velocities["theirs"]).abs().max().item()
    print(f"GR00T authors parity: velocity max abs diff {diff:.3g}, loss ours {ours:.8f} theirs {their_loss:.8f}")
    assert velocities["ours"].abs().max() > 0.1  # a real network output, not zeros
    assert diff < 1e-5
    assert ours == pytest.approx(their_loss, abs=1e-5, rel=1e-5)


def test_the_sampled_chunk_is_their_predict_action(pair, monkeypatch):
    """Euler from the same noise over the same z: their `predict_action`, our `sample`."""
    policy, pre, theirs = pair
    z = captured_z(policy, pre, monkeypatch)
    noise = torch.randn(2, T, 20, generator=torch.Generator().manual_seed(5))
    randn = torch.randn
    with monkeypatch.context() as patch:
        patch.setattr(torch, "randn", lambda *a, **kw: noise.clone() if kw.get("size") == noise.shape else randn(*a, **kw))
        expected = theirs.predict_action(z)
    with torch.no_grad():
        ours = policy.heads["gr00t"].sample(z, torch.ones(z.shape[:2]), HeadInputs(), noise=noise.clone())
    diff = (ours - expected).abs().max().item()
    print(f"GR00T authors parity: sampled chunk max abs diff {diff:.3g}")
    assert (expected - noise).abs().max() > 0.1
    assert diff < 1e-5

