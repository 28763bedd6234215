"""Flow matching shared by the PI and GR00T heads (t = 1 is data, t = 0 is noise).

Training: t = scale * (1 - s), s ~ Beta(alpha, beta); x_t = (1 - t) * noise + t * action;
the head regresses the velocity action - noise (squared error over the supervised elements of
the R noise draws of every sample, reduced by `ActionTargets.reduce`, then averaged over the
draws). R noise draws per sample reuse one backbone pass: the head's context (keys/values
derived from z) is computed once and repeated. The wrap-aware term, added in either
`wrap_form`, compares the one-step estimate of the clean action, x_t + (1 - t) v, with the
target on joint elements, where t >= min_t (authors' code; the paper says "the final action
prediction"), and is reduced over those elements on its own (the authors' second masked mean).
Inference: Euler integration from noise at t = 0 to t = 1 in `steps` steps, same context,
optionally steered by real-time chunking guidance (policies/vlact/rtc.py).
"""

from __future__ import annotations

from abc import abstractmethod
from dataclasses import dataclass

import torch
from torch import Tensor

from .base import ActionHead, HeadInputs
from .spec import HeadFields
from .wrap import WrapLoss, wrap_loss_from, wrap_term


@dataclass
class FlowFields(HeadFields):
    """Shared by the flow heads (PI, GR00T).
    flow_noise_draws: noise draws per sample per training step (R), reusing one backbone pass.
    flow_steps: Euler integration steps at inference.
    flow_beta_alpha, flow_beta_beta, flow_time_scale: t = scale * (1 - s), s ~ Beta(alpha, beta)."""

    flow_noise_draws: int = 2
    flow_steps: int = 4
    flow_beta_alpha: float = 1.5
    flow_beta_beta: float = 1.0
    flow_time_scale: float = 0.999

    def check(self) -> None:
        if self.flow_noise_draws < 1 or self.flow_steps < 1:
            raise ValueError(
                "--policy.flow_noise_draws / --policy.flow_steps: expected >= 1, "
                f"found {self.flow_noise_draws} / {self.flow_steps}"
            )


def flow_args(config) -> dict:
    """The `FlowHead` keyword arguments from the policy config (its FlowFields, chunk, action width, wrap)."""
    return dict(chunk_size=config.chunk_size, action_dim=config.action_dim, flow=config, wrap=wrap_loss_from(config))


def repeat_batch(value, times: int):
    """Repeat every tensor in a (nested) context along its batch dimension."""
    if isinstance(value, Tensor):
        return value.repeat(times, *([1] * (value.ndim - 1)))
    if isinstance(value, (list, tuple)):
        return type(value)(repeat_batch(v, times) for v in value)
    if isinstance(value, dict):
        return {k: repeat_batch(v, times) for k, v in value.items()}
    return value


class FlowHead(ActionHead):
    """A head that predicts velocities; subclasses define `context` and `velocity`."""

    is_flow = True
    compile_targets = ("velocity",)

    def __init__(self, chunk_size: int, action_dim: int, flow: FlowFields, wrap: WrapLoss | None = None):
        super().__init__()
        self.wrap = wrap
        self.chunk_size = chunk_size
        self.action_dim = action_dim
        self.noise_draws = flow.flow_noise_draws
        self.steps = flow.flow_steps
        self.time_scale = flow.flow_time_scale
        self.beta_alpha = flow.flow_beta_alpha
        self.beta_beta = flow.flow_beta_beta

    @abstractmethod
    def context(self, z: Tensor, z_mask: Tensor, inputs: HeadInputs) -> dict:
        """Everything derived from z (and state) once per backbone pass: batch-first tensors."""

    @abstractmethod
    def velocity(self, x_t: Tensor, t: Tensor, context: dict) -> Tensor:
        """(B, chunk, action_dim) noisy actions and (B,) times -> (B, chunk, action_dim) velocity."""

    def sample_time(self, n: int, device) -> Tensor:
        alpha = torch.full((n,), self.beta_alpha, device=device)
        s = torch.distributions.Beta(alpha, torch.full_like(alpha, self.beta_beta), validate_args=False).sample()
        return self.time_scale * (1.0 - s)

    def loss(self, z: Tensor, z_mask: Tensor, targets, inputs: HeadInputs) -> Tensor:
        draws, batch = self.noise_draws, targets.actions.shape[0]
        context = repeat_batch(self.context(z, z_mask, inputs), draws)
        actions = targets.actions.repeat(draws, 1, 1)
        valid = targets.valid.repeat(draws, 1, 1)
        noise = torch.randn_like(actions)
        t = self.sample_time(actions.shape[0], actions.device)
        x_t = (1 - t[:, None, None]) * noise + t[:, None, None] * actions
        v = self.velocity(x_t, t, context).float()
        loss = targets.reduce((v - (actions - noise)) ** 2, valid)
        self.last_wrap = None
        if self.wrap is not None and targets.periodic is not None:
            clean = x_t + (1 - t[:, None, None]) * v  # one-step estimate of the clean action
            late = (t >= self.wrap.min_t).to(valid.dtype)[:, None, None]
            on_joints = valid * targets.periodic.repeat(draws, 1)[:, None, :] * late
            term = wrap_term(self.wrap, clean, actions, on_joints, targets.reduce)
            self.last_wrap = term.detach().view(draws, batch).mean(0)
            loss = loss + term
        return loss.view(draws, batch).mean(0)

    def sample(self, z: Tensor, z_mask: Tensor, inputs: HeadInputs, noise: Tensor | None = None,
               guidance=None) -> Tensor:
        """Euler from noise (t = 0) to actions (t = 1). `guidance` (`rtc.PrefixGuidance`): real-time
        chunking steers every step's velocity towards the previous chunk's actions."""
        context = self.context(z, z_mask, inputs)
        x = noise if noise is not None else torch.randn(
            z.shape[0], self.chunk_size, self.action_dim, device=z.device
        )
        dt = 1.0 / self.steps
        for i in range(self.steps):
            t = torch.full((x.shape[0],), i * dt, device=x.device)

            def velocity(x_t: Tensor, t: Tensor = t) -> Tensor:
                return self.velocity(x_t, t, context).float()

            x = x + dt * (velocity(x) if guidance is None else guidance.velocity(x, i * dt, velocity))
        return x
