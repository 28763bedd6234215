"""A robot client's observation checked against the policy's inputs, before LeRobot's server queues it.

LeRobot's async server turns a raw robot observation into the policy's batch with
`raw_observation_to_observation` (async_inference/helpers.py): the state is gathered value by
value under the names that the client's `lerobot_features` give for `observation.state`, each
camera image (H, W, 3) is read under its name without the `observation.images.` prefix and
resized to the policy's image feature. A missing name ends there in a bare KeyError, which the
stock server logs and answers with an empty reply (or with gRPC's UNKNOWN status). These checks
name the key, what the policy expects and what the client sent; each returns None when all is well.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from lerobot.utils.constants import OBS_IMAGES, OBS_STATE


def read_cameras(policy) -> list[str]:
    """The cameras a VLAct policy reads at inference, in prompt order (a mixture policy acting as one
    of its embodiments reads that embodiment's cameras, as `predict_action_chunk` does)."""
    return policy.camera_sets.for_samples([policy.layout.acting_index or 0])[0]


def features_mismatch(lerobot_features: dict[str, dict], policy) -> str | None:
    """The client's declared features (`RemotePolicyConfig.lerobot_features`, as
    `hw_to_dataset_features` builds them) against the policy's input features."""
    declared = sorted(k for k in lerobot_features if k.startswith(OBS_IMAGES))
    reads, accepted = read_cameras(policy), sorted(policy.config.image_features)
    missing = [key for key in reads if key not in declared]
    if missing:
        return (f"camera '{missing[0]}': expected by the policy, which reads {reads}; "
                f"the robot client's features have {declared}")
    unknown = [key for key in declared if key not in accepted]
    if unknown:
        return (f"camera '{unknown[0]}': not an input of the policy, whose cameras are {accepted}; "
                "leave it out of the robot's observation features or record with the policy's camera names")
    if OBS_STATE not in lerobot_features:
        return f"'{OBS_STATE}': expected in the robot client's features, found {sorted(lerobot_features)}"
    names = list(lerobot_features[OBS_STATE]["names"])
    state = policy.config.input_features.get(OBS_STATE)
    if state is not None and len(names) != state.shape[0]:
        return (f"'{OBS_STATE}': expected {state.shape[0]} values (the policy's input feature), "
                f"found {len(names)} in the robot client's features: {names}")
    return None


def observation_mismatch(raw: dict[str, Any], lerobot_features: dict[str, dict], policy) -> str | None:
    """One raw robot observation (motor values by name, camera images (H, W, 3) by name, 'task': the
    instruction VLAct's prompt needs) against the client's declared features and the policy's inputs."""
    problem = features_mismatch(lerobot_features, policy)
    if problem is not None:
        return problem
    names = list(lerobot_features[OBS_STATE]["names"])
    missing = [name for name in names if name not in raw]
    if missing:
        found = [name for name in names if name in raw]
        return (f"'{OBS_STATE}': expected {len(names)} values named {names}, found {len(found)} "
                f"(missing {missing})")
    shaped = [name for name in names if np.ndim(raw[name]) != 0]
    if shaped:
        return (f"'{OBS_STATE}' value '{shaped[0]}': expected one number, "
                f"found shape {tuple(np.shape(raw[shaped[0]]))}")
    task = raw.get("task")
    if not isinstance(task, str) or not task.strip():
        return (f"'task': expected a non-empty instruction in the observation (robot_client --task=...), "
                f"found {task!r}")
    images = {key: np.shape(value) for key, value in raw.items() if np.ndim(value) >= 2}
    for key in sorted(k for k in lerobot_features if k.startswith(OBS_IMAGES)):
        name = key.removeprefix(f"{OBS_IMAGES}.")
        if name not in raw:
            return (f"camera '{key}': expected in the observation under '{name}', "
                    f"found images {sorted(images)}")
        shape = tuple(np.shape(raw[name]))
        if len(shape) != 3 or shape[-1] != 3:
            return f"camera '{key}': expected an (H, W, 3) RGB image, found shape {shape}"
    return None
