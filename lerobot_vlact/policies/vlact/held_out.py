"""Held-out metrics of LeRobot's `--dataset.eval_split` / `--eval_steps`.

LeRobot's training loop evaluates by calling `policy.forward` in eval mode on every held-out batch
and logs only the mean loss (`eval_loss`). During those calls VLAct also samples each head's chunk
from the same backbone pass and accumulates, per head, the held-out loss and the L1 error of the
predicted chunk against the recorded one, in the units of the dataset's `action` column: the
robot's own units (unnormalised with the run's statistics) for a single robot, the 20-dim layout's
for a mixture. Padded steps (`action_is_pad`), non-finite targets and, in a mixture, the slots a
robot does not have are left out. `policy.train()`, which LeRobot calls when the evaluation ends,
logs the sums of the evaluation as one line and starts the next one afresh.
"""

from __future__ import annotations

import logging

import torch
from lerobot.processor import TransitionKey, UnnormalizerProcessorStep
from lerobot.processor.converters import create_transition
from lerobot.utils.constants import ACTION
from torch import Tensor

logger = logging.getLogger(__name__)


class HeldOutMetrics:
    """Per-head sums over one evaluation; `layout` is the policy's ActionLayout."""

    def __init__(self, config, dataset_stats: dict | None, layout) -> None:
        self.layout = layout
        self.units = "layout" if layout.mode == "mixture" else "native"
        features = {ACTION: config.output_features[ACTION]}
        self.unnormalize = UnnormalizerProcessorStep(features=features, norm_map=config.normalization_mapping,
                                                     stats=dataset_stats or {})
        self.reset()

    def reset(self) -> None:
        self.frames = 0
        self.loss_sums: dict[str, Tensor] = {}
        self.error_sums: dict[str, Tensor] = {}
        self.element_counts: dict[str, Tensor] = {}

    def _actions(self, actions: Tensor) -> Tensor:
        """(B, T, A) normalised actions -> the dataset's units."""
        transition = self.unnormalize(create_transition(action=actions))
        return transition[TransitionKey.ACTION]

    def add(self, batch: dict, targets, losses: dict[str, Tensor], chunks: dict[str, Tensor],
            raw_state: Tensor | None) -> None:
        """One held-out batch: `losses` (B,) per head, `chunks` (B, T, D) each head's prediction."""
        recorded = batch[ACTION].float()
        valid = targets.valid.bool() if self.units == "layout" else torch.isfinite(recorded)
        if f"{ACTION}_is_pad" in batch:  # left out even where --policy.supervise_padded_steps trains on them
            valid = valid & ~batch[f"{ACTION}_is_pad"][..., None]
        self.unnormalize.to(recorded.device)
        truth = torch.nan_to_num(self._actions(recorded))
        self.frames += recorded.shape[0]
        for name, chunk in chunks.items():
            predicted = chunk if self.units == "layout" else self.layout.to_native(chunk, raw_state)
            error = torch.where(valid, (self._actions(predicted) - truth).abs(), 0.0)
            self._sum(self.error_sums, name, error.sum())
            self._sum(self.element_counts, name, valid.sum())
            self._sum(self.loss_sums, name, losses[name].detach().float().sum())

    @staticmethod
    def _sum(sums: dict[str, Tensor], name: str, value: Tensor) -> None:
        sums[name] = sums[name] + value if name in sums else value

    def summary(self) -> dict[str, float]:
        """{"loss_<head>": mean per-sample loss, "l1_<head>": mean absolute error per action element}."""
        names = list(self.loss_sums)
        values = torch.stack([*(self.loss_sums[n] for n in names), *(self.error_sums[n] for n in names),
                              *(self.element_counts[n].float() for n in names)]).tolist()  # one host read
        k = len(names)
        out = {}
        for i, name in enumerate(names):
            out[f"loss_{name}"] = values[i] / self.frames
            out[f"l1_{name}"] = values[k + i] / max(values[2 * k + i], 1.0)
        return out

    def log_and_reset(self) -> None:
        """Logs the evaluation just ended (if any batch was seen) and starts a new one."""
        if self.frames:
            metrics = " ".join(f"{key}={value:.6g}" for key, value in self.summary().items())
            logger.info("held-out: %d frames, %s (l1 in %s action units)", self.frames, metrics, self.units)
        self.reset()
