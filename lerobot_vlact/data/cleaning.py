"""The paper's data cleaning (appendix "Details of Data Cleaning"), per source dataset.

- a trajectory whose task name is invalid (`unknown_task`, `n/a`, `none`, `no action`, empty or
  whitespace) is dropped;
- delta end-effector dims are rescaled by the source fps to per-second velocities; a step whose
  translational (first three eef dims) or rotational (next three) velocity exceeds 0.5 / 1.0 in
  any component is masked; translation and rotation are then divided by 0.5 and 1.0;
- absolute joint values outside [-2pi, 2pi] mask their step; the rest are wrapped to [-pi, pi);
- gripper outliers (outside Tukey's far fences, Q1 - 3 IQR .. Q3 + 3 IQR, over the source) mask
  their step; grippers are min-max scaled to [0, 1] with the source's inlier range;
- a sample (frame) whose chunk has more than half of its steps masked is discarded.
Masked steps become NaN in the 20-dim layout action (every slot), inactive slots are NaN too;
the mixture step turns NaN into loss masks.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass

import numpy as np

from lerobot_vlact.embodiments import LAYOUT_DIM, Embodiment

INVALID_TASKS = {"unknown_task", "n/a", "none", "no action", ""}
MAX_TRANSLATION, MAX_ROTATION = 0.5, 1.0
JOINT_LIMIT = 2 * math.pi


def is_valid_task(task: str) -> bool:
    return task.strip().lower() not in INVALID_TASKS


@dataclass(frozen=True)
class GripperBounds:
    """Inlier fences and min-max range of one source's gripper values."""

    fence_low: float
    fence_high: float
    low: float
    high: float

    @classmethod
    def fit(cls, values: np.ndarray) -> GripperBounds:
        q1, q3 = np.percentile(values, [25, 75])
        fence_low, fence_high = q1 - 3 * (q3 - q1), q3 + 3 * (q3 - q1)
        inliers = values[(values >= fence_low) & (values <= fence_high)]
        return cls(float(fence_low), float(fence_high), float(inliers.min()), float(inliers.max()))


def clean_episode(actions: np.ndarray, embodiment: Embodiment, fps: float, chunk_size: int,
                  gripper: GripperBounds | None) -> tuple[np.ndarray, np.ndarray, Counter]:
    """(T, d) native actions -> (T, 20) layout with NaN where unsupervised, (T,) sample-valid flags,
    and counts of what each rule masked or discarded."""
    steps = actions.shape[0]
    counts: Counter = Counter()
    layout = np.full((steps, LAYOUT_DIM), np.nan, dtype=np.float64)
    invalid = np.zeros(steps, dtype=bool)
    kinds = np.array(embodiment.kinds)
    eef = np.flatnonzero(kinds == "eef")
    if eef.size:
        velocity = actions[:, eef] * fps
        translation, rotation = velocity[:, :3], velocity[:, 3:6]
        too_fast = (np.abs(translation) > MAX_TRANSLATION).any(1) | (np.abs(rotation) > MAX_ROTATION).any(1)
        counts["steps_masked_eef_velocity"] += int(too_fast.sum())
        invalid |= too_fast
        scaled = velocity.copy()
        scaled[:, :3] /= MAX_TRANSLATION
        scaled[:, 3:6] /= MAX_ROTATION
        layout[:, [embodiment.slots[i] for i in eef]] = scaled
    joints = np.flatnonzero(kinds == "joint")
    if joints.size:
        values = actions[:, joints]
        out_of_range = (np.abs(values) > JOINT_LIMIT).any(1)
        counts["steps_masked_joint_range"] += int((out_of_range & ~invalid).sum())
        invalid |= out_of_range
        layout[:, [embodiment.slots[i] for i in joints]] = np.remainder(values + math.pi, 2 * math.pi) - math.pi
    grippers = np.flatnonzero(kinds == "gripper")
    if grippers.size:
        values = actions[:, grippers]
        if gripper is None:
            gripper = GripperBounds.fit(values.reshape(-1))
        outlier = ((values < gripper.fence_low) | (values > gripper.fence_high)).any(1)
        counts["steps_masked_gripper_outlier"] += int((outlier & ~invalid).sum())
        invalid |= outlier
        span = max(gripper.high - gripper.low, 1e-8)
        layout[:, [embodiment.slots[i] for i in grippers]] = np.clip((values - gripper.low) / span, 0.0, 1.0)
    layout[invalid] = np.nan
    masked_in_chunk = np.array([invalid[t : t + chunk_size].mean() for t in range(steps)])
    sample_valid = masked_in_chunk <= 0.5
    counts["chunks_discarded"] += int((~sample_valid).sum())
    return layout.astype(np.float32), sample_valid, counts
