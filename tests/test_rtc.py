"""Real-time chunking with the flow heads: LeRobot's RTCProcessor in VLAct's Euler steps, its
refusal for OFT, and one step of lerobot-rollout's RTC inference engine without a robot."""

from __future__ import annotations

import time
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from lerobot_vlact.policies.vlact.config_errors import VLActConfigError
from factories import ACTION_DIM, CAMERAS, STATE_DIM, TINY_HEADS, make_batch, make_config, make_policy
from lerobot.policies.rtc.configuration_rtc import RTCConfig
from lerobot.rollout.inference.rtc import RTCInferenceEngine, supports_rtc_inference

from lerobot_vlact.policies.vlact.heads import FLOW_HEADS

CHUNK = 8


def build(tiny_vlm, head, rtc=True, **overrides):
    fields = dict(heads=[head], chunk_size=CHUNK, n_action_steps=CHUNK, **TINY_HEADS)
    fields.update(overrides)
    if rtc:
        fields["rtc_config"] = RTCConfig(execution_horizon=CHUNK)
    policy, pre, post = make_policy(tiny_vlm, **fields)
    policy.eval()
    g = torch.Generator().manual_seed(1)
    for param in policy.heads.parameters():  # as after training: zero-initialised gates are open
        param.data = 0.1 * torch.randn(param.shape, generator=g)
    return policy, pre, post


@pytest.mark.parametrize("head", FLOW_HEADS)
def test_without_a_previous_chunk_the_rtc_chunk_is_the_plain_chunk(tiny_vlm, head):
    policy, pre, _ = build(tiny_vlm, head)
    plain, _, _ = build(tiny_vlm, head, rtc=False)
    obs = pre(make_batch(with_action=False))
    noise = torch.randn(2, CHUNK, ACTION_DIM, generator=torch.Generator().manual_seed(2))
    expected = plain.predict_action_chunk(obs, noise=noise)
    rtc = policy.predict_action_chunk(obs, noise=noise, inference_delay=0, prev_chunk_left_over=None)
    assert torch.equal(rtc, expected)


@pytest.mark.parametrize(("head", "layout"), [("pi", False), ("gr00t", False), ("pi", True)])
def test_the_first_delay_actions_follow_the_previous_chunk(tiny_vlm, head, layout):
    overrides = {"action_layout": True, "dataset_fps": 20.0} if layout else {}
    policy, pre, _ = build(tiny_vlm, head, **overrides)
    obs = pre(make_batch(with_action=False))
    noise = torch.randn(2, CHUNK, ACTION_DIM if not layout else 20, generator=torch.Generator().manual_seed(2))
    plain = policy.predict_action_chunk(obs, noise=noise)
    g = torch.Generator().manual_seed(3)
    prev = plain[0, :6] + torch.randn(6, ACTION_DIM, generator=g)  # (T, A) as lerobot-rollout passes it
    if layout:  # franka's gripper slot is min-max scaled; keep the prefix inside its range
        prev[:, -1] = prev[:, -1].clamp(-1, 1)
    delay = 3
    guided = policy.predict_action_chunk(obs, noise=noise, inference_delay=delay, prev_chunk_left_over=prev)
    plain_gap = (plain[:, :delay] - prev[:delay]).abs().mean()
    guided_gap = (guided[:, :delay] - prev[:delay]).abs().mean()
    # 4 Euler steps with LeRobot's guidance weight leave about 1/6 of the last step's gap.
    assert guided_gap < 0.1 * plain_gap, (guided_gap, plain_gap)
    assert guided.shape == plain.shape


def test_lerobot_rollout_accepts_the_flow_heads_and_not_oft(tiny_vlm):
    for head in FLOW_HEADS:
        assert supports_rtc_inference(build(tiny_vlm, head, rtc=False)[0])
    assert not supports_rtc_inference(build(tiny_vlm, "oft", rtc=False)[0])


def test_oft_with_rtc_requested_names_rtc_config(tiny_vlm):
    with pytest.raises(VLActConfigError, match=r"--policy.rtc_config: .* found 'oft'"):
        make_config(tiny_vlm, rtc_config=RTCConfig())
    policy, pre, _ = build(tiny_vlm, "oft", rtc=False)
    obs = pre(make_batch(with_action=False))
    with pytest.raises(ValueError, match=r"rtc_config.*'oft'"):
        policy.predict_action_chunk(obs, inference_delay=1, prev_chunk_left_over=torch.zeros(4, ACTION_DIM))
    policy.config.rtc_config = RTCConfig()  # what lerobot-rollout does before calling init_rtc_processor
    with pytest.raises(ValueError, match=r"--policy.rtc_config: .* found 'oft'"):
        policy.init_rtc_processor()


def test_a_previous_chunk_without_rtc_config_or_of_the_wrong_shape_is_refused(tiny_vlm):
    policy, pre, _ = build(tiny_vlm, "pi", rtc=False)
    obs = pre(make_batch(with_action=False))
    with pytest.raises(ValueError, match=r"prev_chunk_left_over given but --policy.rtc_config is unset"):
        policy.predict_action_chunk(obs, inference_delay=1, prev_chunk_left_over=torch.zeros(4, ACTION_DIM))
    policy, pre, _ = build(tiny_vlm, "pi")
    with pytest.raises(ValueError, match=r"prev_chunk_left_over: expected \(T, 7\) or \(2, T, 7\), found \(4, 20\)"):
        policy.predict_action_chunk(obs, inference_delay=1, prev_chunk_left_over=torch.zeros(4, 20))
    with pytest.raises(ValueError, match=r"inference_delay: expected an int >= 0 .* found None"):
        policy.predict_action_chunk(obs, prev_chunk_left_over=torch.zeros(4, ACTION_DIM))


def test_one_rtc_engine_step_of_lerobot_rollout_produces_actions(tiny_vlm):
    """The RTC backend of `lerobot-rollout --inference.type=rtc`, driven without a robot."""
    policy, pre, post = build(tiny_vlm, "gr00t", rtc=False)
    rtc = RTCConfig(execution_horizon=CHUNK)
    policy.config.rtc_config = rtc  # as lerobot-rollout's build_rollout_context does
    policy.init_rtc_processor()
    calls = []
    predict = policy.predict_action_chunk
    policy.predict_action_chunk = lambda batch, **kw: calls.append(kw) or predict(batch, **kw)
    hw_features = {f"observation.images.{cam.split('.')[-1]}": {"dtype": "image", "shape": (48, 48, 3),
                                                               "names": ["height", "width", "channels"]}
                   for cam in CAMERAS}
    names = [f"joint_{i}" for i in range(STATE_DIM)]
    hw_features["observation.state"] = {"dtype": "float32", "shape": (STATE_DIM,), "names": names}
    rng = np.random.default_rng(0)
    obs = {cam.split(".")[-1]: rng.integers(0, 255, (48, 48, 3), dtype=np.uint8) for cam in CAMERAS}
    obs.update({name: float(v) for name, v in zip(names, rng.normal(size=STATE_DIM))})
    engine = RTCInferenceEngine(policy, pre, post, SimpleNamespace(robot_type="franka", action_features={}),
                                rtc, hw_features, task="pick up the black bowl", fps=30.0, device="cpu",
                                rtc_queue_threshold=CHUNK - 2)
    engine.start()
    try:
        engine.resume()
        engine.notify_observation(obs)
        deadline = time.monotonic() + 60
        actions = []
        while time.monotonic() < deadline and not engine.failed and len(actions) < 4:
            action = engine.get_action(None)
            if action is None:
                time.sleep(0.01)
            else:
                actions.append(action)
        while time.monotonic() < deadline and not engine.failed and len(calls) < 2:
            time.sleep(0.01)  # the next chunk is guided by what is left of the first
    finally:
        engine.stop()
    assert not engine.failed
    assert len(actions) == 4 and all(a.shape == (ACTION_DIM,) and torch.isfinite(a).all() for a in actions)
    assert calls[0]["prev_chunk_left_over"] is None
    assert calls[1]["prev_chunk_left_over"].shape == (CHUNK, ACTION_DIM)
