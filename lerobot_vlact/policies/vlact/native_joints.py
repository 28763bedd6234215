"""Absolute joints of a native fine-tuning run: which dims they are, and their radians.

The authors fine-tune RoboTwin OFT on the robot's 14 native dims with the joints in wrapped
radians, unnormalised (`AgilexWrapData32Config`: `action_joint_mode="wrap"`, grippers binary;
starVLA/VLAct `starVLA/dataloader/gr00t_lerobot/data_config.py`, data mix `robotwin_all_wrap_32`),
and `--trainer.shortest_angular_joint_loss True`, so `QwenOFT._compute_action_loss` puts
0.5 |wrapped residual| + 0.5 |raw residual| in place of the L1 of the joint dims (every dim but the
last 2 for the tags robocoin / new_embodiment / interna1_split_aloha), all in radians
(`scripts/run_scripts/RoboTwin/train_robotwin_qwen3oft.sh`, `starVLA/model/framework/QwenOFT.py`,
commit 2fe8298 / 2df995c). The paper's wrap ablation fine-tunes on RoboTwin the same way
(appendix "Unified Joint Space and Wrap-Aware Loss", "Experiments").

Here a native run's action dims go through LeRobot's normaliser (MEAN_STD by default), where a
shortest-angle residual means nothing: 2 pi of a joint is 2 pi / std normalised units. So, as the
authors do, the joint dims are left in radians: when a training run starts in native mode with
`wrap_loss` on and `--policy.embodiment` (or the dataset's robot_type) names an embodiment with
the dataset's action width (the checkpoint's table first, then the built-ins), the statistics
LeRobot hands its normaliser next are rewritten on the joint dims so that the normalised value
is native x units (radians): MEAN_STD mean 0 and std 1 / unit; MIN_MAX (and the quantile modes)
low -1 / unit and high 1 / unit; IDENTITY needs units 1. The other dims (grippers) keep the
dataset's statistics. The processors save these statistics, so the checkpoint hands the joints
back in native units. The joint dims go to `config.native_joint_dims`, from which the layout
builds the native periodic mask: the heads' wrap term then works on radians, as in the layout.
Data-side wrapping into [-pi, pi) is not done: the policy predicts the robot's own values.
"""

from __future__ import annotations

import numpy as np
import torch
from lerobot.configs.types import NormalizationMode
from lerobot.utils.constants import ACTION

from lerobot_vlact.embodiments import find_embodiment, get_embodiment

# per normalisation mode, the (low, high) statistics mapped to [-1, 1], or the one to centre and scale
BOUNDS = {NormalizationMode.MIN_MAX: ("min", "max"), NormalizationMode.QUANTILES: ("q01", "q99"),
          NormalizationMode.QUANTILE10: ("q10", "q90")}


def native_embodiment(config, known: list, native_dim: int):
    """The embodiment a native run's robot name stands for, when it has `native_dim` dims; else None."""
    index = find_embodiment(known, config.embodiment)
    if index is not None:
        embodiment = known[index]
    else:
        try:
            embodiment = get_embodiment(config.embodiment)
        except (ValueError, FileNotFoundError):
            return None
    return embodiment if embodiment.action_dim == native_dim else None


def adopt_native_joints(config, dataset_meta, known: list) -> list[str]:
    """Set `config.native_joint_dims` and put those dims in radians in the action statistics of
    `dataset_meta` (see the module docstring); returns the log lines."""
    before, config.native_joint_dims = config.native_joint_dims, None
    if config.uses_layout or not config.wrap_loss or ACTION not in config.output_features:
        return []
    native_dim = config.output_features[ACTION].shape[0]
    embodiment = native_embodiment(config, known, native_dim)
    joints = [i for i, kind in enumerate(embodiment.kinds) if kind == "joint"] if embodiment else []
    if not joints:
        return []
    units = np.array(embodiment.units or [1.0] * native_dim, dtype=np.float64)[joints]
    mode = config.normalization_mapping.get("ACTION")
    stats = (getattr(dataset_meta, "stats", None) or {}).get(ACTION)
    where = f"native joints {joints} of '{embodiment.name}'"
    if mode is NormalizationMode.IDENTITY and not np.all(units == 1.0):
        return [f"{where}: no wrap term (ACTION: IDENTITY keeps native units, their units {units.tolist()} are not "
                "radians; use MEAN_STD or MIN_MAX)"]
    if mode is not NormalizationMode.IDENTITY:
        if stats is None:
            return [f"{where}: no wrap term (the dataset has no '{ACTION}' statistics)"]
        if mode is NormalizationMode.MEAN_STD:
            _set(stats, "mean", joints, np.zeros_like(units))
            _set(stats, "std", joints, 1.0 / units)
        else:
            low, high = BOUNDS[mode]
            _set(stats, low, joints, -1.0 / units)
            _set(stats, high, joints, 1.0 / units)
    config.native_joint_dims = joints
    said = f"{where} trained in radians, unnormalised (the authors' wrapped-radian joints), with the wrap-aware loss"
    return [said] if before != joints else []


def _set(stats: dict, key: str, dims: list[int], values: np.ndarray) -> None:
    """stats[key][dims] = values, keeping the statistic's type (numpy array or tensor) and dtype."""
    if key not in stats:
        raise KeyError(f"'{ACTION}' statistics: expected '{key}' for its normalisation, found {sorted(stats)}")
    old = stats[key]
    new = np.array(old.numpy() if isinstance(old, torch.Tensor) else old, dtype=np.float64).reshape(-1)
    new[dims] = values
    shaped = new.reshape(np.shape(old))
    stats[key] = torch.as_tensor(shaped, dtype=old.dtype) if isinstance(old, torch.Tensor) \
        else shaped.astype(np.asarray(old).dtype)
