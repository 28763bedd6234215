"""Real-time chunking (RTC) for the flow heads, through LeRobot's `RTCProcessor`.

While a robot executes the current chunk, the next one is predicted; its first `inference_delay`
actions will already be executed by the time it is ready, so each Euler step is steered towards
the previous chunk's unexecuted actions (prefix weights: 1 on the delay, decaying to 0 at the
execution horizon).

Conventions: LeRobot's RTC code follows pi0 (time 1 = noise, 0 = data, velocity noise - action,
Euler from 1 to 0); VLAct's flow heads the opposite (t = 0 noise, t = 1 data, velocity
action - noise, Euler from 0 to 1). `PrefixGuidance` hands LeRobot time 1 - t and minus our
velocity, so its clean-action estimate x - time * v' is ours, x + (1 - t) * v, and its guidance
weight sees RTC's own tau = t; the guided velocity is negated back.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from lerobot.policies.rtc.modeling_rtc import RTCProcessor
from torch import Tensor

from .configuration_vlact import VLActConfig
from .heads.registry import FLOW_HEADS


def rtc_processor_for(config: VLActConfig) -> RTCProcessor | None:
    """LeRobot's processor for `config.rtc_config`, None when RTC is off; an error for OFT."""
    if config.rtc_config is None or not config.rtc_config.enabled:
        return None
    config.check_deployment()
    return RTCProcessor(config.rtc_config)


@dataclass
class PrefixGuidance:
    """One chunk's RTC guidance. prefix: (B, chunk_size, action_dim) in the head's action space,
    zero past the previous chunk's end; steps beyond `execution_horizon` are not steered."""

    processor: RTCProcessor
    prefix: Tensor
    inference_delay: int
    execution_horizon: int

    def velocity(self, x: Tensor, t: float, velocity: Callable[[Tensor], Tensor]) -> Tensor:
        """The guided velocity at flow time t (VLAct convention) for x (B, chunk_size, action_dim)."""
        guided = self.processor.denoise_step(
            x_t=x,
            prev_chunk_left_over=self.prefix,
            inference_delay=self.inference_delay,
            time=1.0 - t,
            original_denoise_step_partial=lambda x_t: -velocity(x_t),
            execution_horizon=self.execution_horizon,
        )
        return -guided


def prefix_guidance(
    config: VLActConfig,
    processor: RTCProcessor | None,
    prev_chunk_left_over: Tensor,
    inference_delay: int | None,
    execution_horizon: int | None,
    batch_size: int,
    to_head_space: Callable[[Tensor], Tensor],
) -> PrefixGuidance:
    """Checks an RTC request and shapes the previous chunk for the head.

    prev_chunk_left_over: (T, A) or (B, T, A), the unexecuted actions of the previous chunk as
    `predict_action_chunk` returned them (native action dims A); `to_head_space` maps them to what
    the head predicts (the 20-dim layout in layout mode, else unchanged).
    """
    head = config.active_inference_head
    if head not in FLOW_HEADS:
        raise ValueError(
            f"prev_chunk_left_over: real-time chunking needs a flow inference head {list(FLOW_HEADS)} and "
            f"--policy.rtc_config; the inference head is {head!r}, which has no Euler steps to steer"
        )
    if processor is None:
        raise ValueError(
            "prev_chunk_left_over given but --policy.rtc_config is unset or disabled: set it (lerobot-rollout "
            "--inference.type=rtc does) or call predict_action_chunk without prev_chunk_left_over"
        )
    if not isinstance(inference_delay, int) or inference_delay < 0:
        raise ValueError(f"inference_delay: expected an int >= 0 with prev_chunk_left_over, found {inference_delay!r}")
    native_dim = config.output_features["action"].shape[0]
    prev = prev_chunk_left_over
    batched_ok = prev.ndim == 2 or (prev.ndim == 3 and prev.shape[0] in (1, batch_size))
    if not batched_ok or prev.shape[-1] != native_dim:
        raise ValueError(
            f"prev_chunk_left_over: expected (T, {native_dim}) or ({batch_size}, T, {native_dim}), "
            f"found {tuple(prev.shape)}"
        )
    prev = to_head_space(prev.float()).expand(batch_size, *prev.shape[-2:-1], -1)
    steps = min(prev.shape[1], config.chunk_size)
    prefix = prev.new_zeros(batch_size, config.chunk_size, prev.shape[-1])  # on the device: no host copy
    prefix[:, :steps] = prev[:, :steps]
    horizon = execution_horizon if execution_horizon is not None else processor.rtc_config.execution_horizon
    return PrefixGuidance(processor, prefix, inference_delay, max(0, min(horizon, steps)))
