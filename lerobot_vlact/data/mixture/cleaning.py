"""The paper's data-cleaning rules (appendix "Details of Data Cleaning"): which steps and samples to drop.

The transforms into the layout (fps rescale, / 0.5 and / 1.0, wrapping, gripper min-max) are the
embodiment's `LayoutTransform` (`lerobot_vlact.embodiments`), the one the policy uses; this module
only decides validity and counts it:
- a trajectory whose task name is invalid (`unknown_task`, `n/a`, `none`, `no action`, empty or
  whitespace) is dropped;
- a step whose delta end-effector velocity exceeds 0.5 m/s (translation) or 1.0 rad/s (rotation)
  in any component is masked: in the layout that is |value| > 1 on an eef slot, because the
  layout divides the per-second velocity by exactly those limits. Units must be physical:
  each source declares its conversion (`units`), see docs/layout.md;
- a step with an absolute joint angle outside [-2pi, 2pi] (in radians) is masked; the others are
  wrapped to [-pi, pi) by the layout, and the frames with a joint outside [-pi, pi] are counted
  (`frames_with_joints_outside_pi`, data for the report: nothing else is dropped or changed);
- a step whose gripper value is an extreme outlier for its source is masked (see `GripperFit`);
- a step with a non-finite native value is masked;
- a sample whose chunk has more than half of its steps masked is discarded.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass

import numpy as np
import torch

from lerobot_vlact.embodiments import SLOT_KIND, Embodiment, LayoutTransform

INVALID_TASKS = {"unknown_task", "n/a", "none", "no action", ""}
JOINT_LIMIT = 2 * math.pi
FENCE_WIDTH = 3.0  # outlier fences lie this many spreads beyond the bulk of a source's gripper values
RULES = ("nonfinite", "eef_velocity", "joint_range", "gripper_outlier")  # a step counts under the first that masks it


def is_valid_task(task: str) -> bool:
    return task.strip().lower() not in INVALID_TASKS


@dataclass(frozen=True)
class GripperFit:
    """A source's gripper: outlier fences and the inlier min-max, oriented like the declared range.

    The spread is the 1st-99th percentile span, but never narrower than the declared
    (open, closed) range: a binary gripper that is open 80% of the time has a zero inter-quartile
    range, and fences built from it would call every grasp an outlier.
    """

    fence_low: float
    fence_high: float
    open_value: float
    closed_value: float

    @classmethod
    def fit(cls, values: np.ndarray, declared: tuple[float, float]) -> GripperFit:
        values = values[np.isfinite(values)]
        low_declared, high_declared = sorted(declared)
        if values.size == 0:
            return cls(low_declared, high_declared, *declared)
        q_low, q_high = np.percentile(values, [1, 99])
        spread = max(q_high - q_low, high_declared - low_declared)
        fence_low = min(q_low, low_declared) - FENCE_WIDTH * spread
        fence_high = max(q_high, high_declared) + FENCE_WIDTH * spread
        inliers = values[(values >= fence_low) & (values <= fence_high)]
        low, high = float(inliers.min()), float(inliers.max())
        if high - low <= 1e-6 * (high_declared - low_declared):  # a gripper that never moves
            low, high = low_declared, high_declared
        opens_low = declared[0] < declared[1]
        return cls(float(fence_low), float(fence_high), *((low, high) if opens_low else (high, low)))

    @property
    def gripper_range(self) -> tuple[float, float]:
        return self.open_value, self.closed_value


def clean_episode(native: np.ndarray, embodiment: Embodiment, fps: float, chunk_size: int,
                  gripper: GripperFit | None) -> tuple[np.ndarray, np.ndarray, Counter]:
    """(T, d) native actions -> (T, 20) layout (NaN where unsupervised), (T,) sample-valid flags and
    counts: steps each rule masked, frames each rule alone would discard, frames discarded, frames
    with a joint outside [-pi, pi] radians."""
    if gripper is not None:
        embodiment = embodiment.with_overrides(f"embodiment '{embodiment.name}'", gripper_range=gripper.gripper_range)
    native = np.asarray(native, dtype=np.float64)
    kinds = np.array(embodiment.kinds)
    slots = np.array(embodiment.slots)
    layout = LayoutTransform(embodiment, fps, torch.float64).to_layout(torch.from_numpy(np.nan_to_num(native))).numpy()
    units = np.array(embodiment.units or (1.0,) * embodiment.action_dim)
    joint_radians = np.abs(native[:, kinds == "joint"] * units[kinds == "joint"])  # NaN compares False
    masks = {
        "nonfinite": ~np.isfinite(native).all(1),
        "eef_velocity": (np.abs(layout[:, [s for s in slots if SLOT_KIND[s] == "eef"]]) > 1.0).any(1),
        "joint_range": (joint_radians > JOINT_LIMIT).any(1),
        "gripper_outlier": np.zeros(len(native), dtype=bool) if gripper is None else (
            (native[:, kinds == "gripper"] < gripper.fence_low) | (native[:, kinds == "gripper"] > gripper.fence_high)
        ).any(1),
    }
    counts: Counter = Counter({"frames_with_joints_outside_pi": int((joint_radians > math.pi).any(1).sum())})
    invalid = np.zeros(len(native), dtype=bool)
    for rule in RULES:
        counts[f"steps_masked_{rule}"] += int((masks[rule] & ~invalid).sum())
        counts[f"frames_discarded_{rule}"] += int((~chunk_valid(masks[rule], chunk_size)).sum())
        invalid |= masks[rule]
    layout[:, ~embodiment.dim_mask.numpy()] = np.nan
    layout[invalid] = np.nan
    sample_valid = chunk_valid(invalid, chunk_size)
    counts["frames_discarded"] += int((~sample_valid).sum())
    return layout.astype(np.float32), sample_valid, counts


def chunk_valid(invalid: np.ndarray, chunk_size: int) -> np.ndarray:
    """(T,) True where the chunk starting at t has at most half of its steps invalid (a chunk that
    runs past the episode's end counts only its real steps)."""
    padded = np.pad(invalid.astype(float), (0, chunk_size - 1), constant_values=np.nan)
    window = np.lib.stride_tricks.sliding_window_view(padded, chunk_size)
    return np.nanmean(window, axis=1) <= 0.5
