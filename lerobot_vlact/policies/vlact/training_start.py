"""What the policy settles when a training run starts: LeRobot passes the dataset's metadata.

The dataset, not the checkpoint, decides the data-dependent fields: the mixture's embodiment
table (or none) and each embodiment's cameras, the control rate, the state width, the native
joint references (see `_adopt_joint_references`) and, when unset, the robot name (the dataset's
`robot_type`: the one place it is adopted) and a native run's absolute joints (their dims, kept
in radians for the wrap-aware loss: native_joints.py). A run started from a checkpoint with `--policy.path`
also reports the pre-training settings it does not inherit (see `stage_policy`). Each change is
one log line.
"""

from __future__ import annotations

import logging
import math

import numpy as np
from lerobot.configs.types import FeatureType, PolicyFeature
from lerobot.utils.constants import ACTION, OBS_STATE

from lerobot_vlact.data.mixture.format import COLUMN_PREFIX, read_mixture_metadata
from lerobot_vlact.embodiments import find_embodiment
from lerobot_vlact.feature_names import feature_names

from .dataset_checks import check_embodiment_ids, check_finite, finite_statistics
from .embodiment_choice import checkpoint_table, file_note, settle_embodiment
from .native_joints import adopt_native_joints

logger = logging.getLogger(__name__)


def adopt_dataset(config, dataset_meta) -> list[str]:
    """Fill the data-dependent config fields from the training dataset; returns what changed."""
    changes = []
    _drop_mixture_columns(config)
    root = getattr(dataset_meta, "root", None)
    features = getattr(dataset_meta, "features", {}) or {}
    mixture = read_mixture_metadata(root, features)
    table = mixture["embodiments"] if mixture else None
    if config.mixture_embodiments and table != config.mixture_embodiments:
        before = [e["name"] for e in config.mixture_embodiments]
        after = [e["name"] for e in table] if table else "none (a single-robot dataset)"
        changes.append(f"embodiment table {before} -> {after} (from the dataset)")
    config.mixture_sources = _mixture_sources(mixture)
    pretrained_cameras = _cameras_by_embodiment(config)
    changes += _adopt_mixture_cameras(config, mixture)
    robot_type = getattr(dataset_meta, "robot_type", None)
    if config.embodiment is None and robot_type:
        config.embodiment = str(robot_type)
    known = checkpoint_table(config)
    changes += _adopt_embodiment(config, table)
    if not table:
        changes += _keep_robot_cameras(config, pretrained_cameras)
    config.use_layout_normalisation()
    fps = getattr(dataset_meta, "fps", None)
    if fps and config.dataset_fps not in (None, fps):
        changes.append(f"dataset_fps {config.dataset_fps} -> {fps} (from the dataset)")
    config.dataset_fps = float(fps) if fps else config.dataset_fps
    changes += _adopt_state(config, features)
    if root is not None:
        keys = [key for key in (ACTION, OBS_STATE) if key in features]
        masked = (ACTION,) if (table or config.nan_actions == "mask") else ()  # a mixture's NaN actions are its masks
        counts = check_finite(root, keys, masked)
        if config.nan_actions == "mask" and not table and counts.get(ACTION):
            logger.warning("--policy.nan_actions=mask: %d frames of '%s' hold NaN/inf; those steps get no loss",
                           counts[ACTION], ACTION)
            _finite_action_statistics(dataset_meta, root)
        if table:
            check_embodiment_ids(root, len(table))
    changes += _adopt_joint_references(config, dataset_meta, robot=config.action_layout and not table)
    changes += adopt_native_joints(config, dataset_meta, known)
    return changes


def _adopt_mixture_cameras(config, mixture: dict | None) -> list[str]:
    """Per embodiment, the cameras a mixture's frames of that robot have (None: all, or no mixture);
    a run on a mixture where some robot lacks a camera says which cameras each has."""
    cameras = (mixture or {}).get("embodiment_cameras")
    config.mixture_cameras = cameras
    config.mixture_flag_cameras = (mixture or {}).get("flag_cameras")
    if cameras is None or len({tuple(c) for c in cameras}) == 1:  # every robot has every camera
        return []
    shown = ", ".join(f"{e['name']}: {c}" for e, c in zip(mixture["embodiments"], cameras))
    return [f"cameras per embodiment (from the dataset; a prompt holds only its robot's): {shown}"]


def _cameras_by_embodiment(config) -> dict[str, list[str]]:
    """The checkpoint's mixture cameras by embodiment name ({} when every robot had every camera)."""
    if not config.mixture_embodiments or not config.mixture_cameras:
        return {}
    return {e["name"]: list(c) for e, c in zip(config.mixture_embodiments, config.mixture_cameras)}


def _keep_robot_cameras(config, pretrained_cameras: dict[str, list[str]]) -> list[str]:
    """Fine-tuning one robot of a mixture checkpoint whose frames of that robot had fewer cameras
    (ALOHA's one view in a two-camera mixture): the policy reads that robot's cameras, as it did
    in pre-training, instead of expecting a view the robot never had."""
    acting = (config.embodiment_spec or {}).get("name") or config.embodiment  # layout route, or native
    cameras = pretrained_cameras.get(acting)
    if cameras is None or set(cameras) >= set(config.camera_keys):
        return []
    dropped = [key for key in config.camera_keys if key not in cameras]
    config.input_features = {k: f for k, f in config.input_features.items() if k not in dropped}
    return [f"cameras {dropped} dropped: '{acting}' had only {cameras} in the checkpoint's mixture, which the policy "
            "now reads (map the robot's cameras onto them with --rename_map)"]


def _drop_mixture_columns(config) -> None:
    """A mixture's per-frame columns (embodiment id, sample weight) arrive in `input_features` with
    the dataset's features: the policy reads them from the batch, they are never normalised inputs."""
    for key in [k for k in config.input_features if k.startswith(COLUMN_PREFIX)]:
        del config.input_features[key]


def _adopt_joint_references(config, dataset_meta, robot: bool) -> list[str]:
    """A robot's layout run records per native action dim the centre of its action range and the
    state dim of the same joint (see docs/layout.md); other runs record none (mixture actions are
    layout values already, native ones are never wrapped)."""
    features = getattr(dataset_meta, "features", {}) or {}
    stats = (getattr(dataset_meta, "stats", None) or {}).get(ACTION, {})
    centre = index = None
    if robot and ACTION in features and "min" in stats and "max" in stats:
        low, high = (np.asarray(stats[k], dtype=np.float64).reshape(-1) for k in ("min", "max"))
        centre = [float(c) if math.isfinite(c) else 0.0 for c in (low + high) / 2]
    if robot and ACTION in features and OBS_STATE in features:
        index = state_index_of_actions(features[ACTION], features[OBS_STATE])
    changes = [f"{key} {before} -> {after} (from the dataset)"
               for key, before, after in (("action_range_centre", config.action_range_centre, centre),
                                          ("action_state_index", config.action_state_index, index))
               if before is not None and before != after]
    config.action_range_centre, config.action_state_index = centre, index
    return changes


def _flat_names(spec: dict) -> list[str] | None:
    """A feature's per-dim names, where it names every dim."""
    names = feature_names(spec)
    return names if names is not None and len(names) == int(np.prod(spec["shape"])) else None


def state_index_of_actions(action: dict, state: dict) -> list[int]:
    """Per action dim, the state dim of the same name; without names on either side, the same index
    when the widths match; -1 where no state dim corresponds."""
    action_names, state_names = _flat_names(action), _flat_names(state)
    action_dim, state_dim = int(np.prod(action["shape"])), int(np.prod(state["shape"]))
    if action_names is not None and state_names is not None:
        return [state_names.index(n) if n in state_names else -1 for n in action_names]
    return list(range(action_dim)) if action_dim == state_dim else [-1] * action_dim


def _mixture_sources(mixture: dict | None) -> list[dict] | None:
    """Each source's name, embodiment and mixture weight, as the run read them (for the model card);
    None for a one-robot dataset and for an edited mixture, whose metadata keeps only the table."""
    sources = (mixture or {}).get("sources")
    if not sources:
        return None
    return [{key: source.get(key) for key in ("name", "embodiment", "weight")} for source in sources]


def _adopt_embodiment(config, table: list[dict] | None) -> list[str]:
    """A mixture dataset brings its table; a single robot of a layout run is looked up in the
    checkpoint's own table (a mixture's entry by name or alias) before the built-ins."""
    known = checkpoint_table(config)
    config.mixture_embodiments = table
    if table:
        config.embodiment_spec = None
        return []
    if not config.action_layout:
        return _native_prompt_name(config, known)
    before = config.embodiment_spec
    acting = settle_embodiment(config, known)
    if acting.spec() == before:
        return file_note(config)
    source = "the checkpoint's embodiment table" if acting in known else "the built-ins"
    return [*file_note(config), f"acting embodiment {config.embodiment!r} -> '{acting.name}' (from {source})"]


def _native_prompt_name(config, known: list) -> list[str]:
    """A native run has no layout spec; a robot that the checkpoint's table names (by name or alias)
    is written into the prompt as the table names it, as its frames were in pre-training."""
    config.embodiment_spec = None
    index = find_embodiment(known, config.embodiment)
    if index is None or known[index].name == config.embodiment:
        return []
    before, config.embodiment = config.embodiment, known[index].name
    return [f"prompt robot name {before!r} -> '{config.embodiment}' (the checkpoint's embodiment table; the heads "
            "predict the dataset's native actions)"]


def _finite_action_statistics(dataset_meta, root) -> None:
    """LeRobot's statistics are NaN wherever one value is: recompute the action's over its finite
    values, in the metadata object LeRobot hands to the normalizer next."""
    stats = getattr(dataset_meta, "stats", None) or {}
    if ACTION in stats:
        stats[ACTION] = {**stats[ACTION], **finite_statistics(root, ACTION, list(stats[ACTION]))}


def _adopt_state(config, features: dict) -> list[str]:
    """The state feature follows the dataset (a fine-tuning robot has its own state width)."""
    current = config.input_features.get(OBS_STATE)
    spec = features.get(OBS_STATE)
    if spec is None:
        if current is not None:
            del config.input_features[OBS_STATE]
            return [f"'{OBS_STATE}' dropped: the dataset has none"]
        return []
    shape = tuple(spec["shape"])
    if current is not None and tuple(current.shape) != shape:
        config.input_features[OBS_STATE] = PolicyFeature(FeatureType.STATE, shape)
        return [f"'{OBS_STATE}' shape {tuple(current.shape)} -> {shape} (from the dataset)"]
    return []


def log_changes(changes: list[str], source) -> None:
    if changes:
        logger.info("VLAct run starting from %s changes: %s", source, "; ".join(changes))
