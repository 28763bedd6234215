"""Small local LeRobot datasets that follow published datasets' conventions (not this code's).

- LIBERO (HuggingFaceVLA/libero, lerobot/libero_*): robot_type "panda", 10 fps label, cameras
  observation.images.image / image2 (256x256 there), 8-dim state, 7-dim action = OSC_POSE
  commands in [-1, 1] (translation spread ~0.4, rotation ~0.06, |a| <= 0.9375) and the gripper
  -1 open / +1 closed, open most of the time.
- AgileX / RoboTwin 2.0: robot_type "agilex", 14-dim absolute joints in radians (left 6, left
  gripper, right 6, right gripper), wrist rolls near +-pi, grippers 1 open / 0 closed, three
  cameras cam_high / cam_left_wrist / cam_right_wrist, video-backed.
- ALOHA (gym-aloha, `vlact-record-aloha-demo`): robot_type "aloha", 50 fps, ONE camera
  observation.images.top at 480x640, video-backed; 14-dim absolute joint targets in radians (left 6,
  left gripper, right 6, right gripper), grippers 1 open / 0 closed, action and state named per motor,
  task = the env's short name ("transfer_cube").
- DROID: three cameras at 180x320, video-backed, 15 fps, delta EEF in metres / radians per step.
- SO-100-style arms (lerobot/svla_so100_*): absolute joint positions in degrees, action and state
  named per motor (`shoulder_pan.pos`, ...), 30 fps; a joint may run past 180 degrees.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np


def _smooth(rng, steps: int, dims: int, scale: float, corr: float = 0.9) -> np.ndarray:
    """A correlated random walk of unit marginal spread times `scale` (teleop-like smoothness)."""
    out = np.zeros((steps, dims))
    x = rng.normal(0, 1, dims)
    for t in range(steps):
        x = corr * x + math.sqrt(1 - corr**2) * rng.normal(0, 1, dims)
        out[t] = x * scale
    return out


def libero_actions(steps: int, rng) -> np.ndarray:
    actions = np.zeros((steps, 7))
    actions[:, :3] = np.clip(_smooth(rng, steps, 3, 0.4) + [0.15, 0.13, -0.15], -0.9375, 0.9375)
    actions[:, 3:6] = np.clip(_smooth(rng, steps, 3, 0.06), -0.375, 0.375)
    closing = int(steps * 0.8)
    actions[:, 6] = np.where(np.arange(steps) >= closing, 1.0, -1.0)
    return actions


def agilex_actions(steps: int, rng) -> np.ndarray:
    t = np.linspace(0, 1, steps)[:, None]
    joints = 0.4 * np.sin(2 * math.pi * t + rng.uniform(0, 6, (1, 12))) + rng.uniform(-1.2, 1.2, (1, 12))
    joints[:, [5, 11]] = math.pi - 0.1 + 0.2 * t  # wrist rolls cross +pi -> wrapped to -pi
    actions = np.zeros((steps, 14))
    actions[:, :6], actions[:, 7:13] = joints[:, :6], joints[:, 6:]
    open_ = (t[:, 0] < 0.8).astype(float)  # open 80% of the time
    actions[:, 6], actions[:, 13] = open_, open_
    return actions


def aloha_actions(steps: int, rng) -> np.ndarray:
    t = np.linspace(0, 1, steps)[:, None]
    joints = 0.3 * np.sin(2 * math.pi * t + rng.uniform(0, 6, (1, 12))) + rng.uniform(-0.8, 0.8, (1, 12))
    actions = np.zeros((steps, 14))
    actions[:, :6], actions[:, 7:13] = joints[:, :6], joints[:, 6:]
    open_ = (t[:, 0] < 0.6).astype(float)  # closes on the object for the last 40%
    actions[:, 6], actions[:, 13] = open_, open_
    return actions


def droid_actions(steps: int, rng) -> np.ndarray:
    actions = np.zeros((steps, 7))
    actions[:, :3] = _smooth(rng, steps, 3, 0.1 / 15)
    actions[:, 3:6] = _smooth(rng, steps, 3, 0.3 / 15)
    actions[:, 6] = (np.arange(steps) >= int(0.8 * steps)).astype(float)
    return actions


def write_dataset(root: Path, *, cameras: list[str], size: tuple[int, int], fps: int, robot_type: str,
                  episodes: list[tuple[np.ndarray, str]], state_dim: int, video: bool, seed: int = 0,
                  names: list[str] | None = None) -> Path:
    """`names`: per-dim names of both action and state (same width), as SO-100 recordings have."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    kind = "video" if video else "image"
    features = {cam: {"dtype": kind, "shape": (*size, 3), "names": ["height", "width", "channels"]} for cam in cameras}
    features["observation.state"] = {"dtype": "float32", "shape": (state_dim,), "names": names}
    features["action"] = {"dtype": "float32", "shape": (episodes[0][0].shape[1],), "names": names}
    dataset = LeRobotDataset.create(repo_id=f"local/{root.name}", fps=fps, features=features, root=root,
                                    robot_type=robot_type, use_videos=video)
    rng = np.random.default_rng(seed)
    for actions, task in episodes:
        for step, action in enumerate(actions):
            shade = (40 + 4 * step) % 256
            frame = {cam: np.full((*size, 3), shade, dtype=np.uint8) + rng.integers(0, 20, (*size, 3), dtype=np.uint8)
                     for cam in cameras}
            state = np.zeros(state_dim, dtype=np.float32)
            state[: min(state_dim, len(action))] = np.nan_to_num(action[:state_dim])  # proprioception follows the command
            frame.update(task=task, action=action.astype(np.float32), **{"observation.state": state})
            dataset.add_frame(frame)
        dataset.save_episode()
    dataset.finalize()
    return root


def libero_like(root: Path, tasks=("put the alphabet soup in the basket",), steps=30, size=(64, 64), seed=0) -> Path:
    rng = np.random.default_rng(seed)
    episodes = [(libero_actions(steps, rng), task) for task in tasks]
    return write_dataset(root, cameras=["observation.images.image", "observation.images.image2"], size=size, fps=10,
                         robot_type="panda", episodes=episodes, state_dim=8, video=False, seed=seed)


def agilex_like(root: Path, tasks=("fold the towel",), steps=30, size=(48, 64), seed=1, video=True) -> Path:
    rng = np.random.default_rng(seed)
    episodes = [(agilex_actions(steps, rng), task) for task in tasks]
    cameras = ["observation.images.cam_high", "observation.images.cam_left_wrist", "observation.images.cam_right_wrist"]
    return write_dataset(root, cameras=cameras, size=size, fps=25, robot_type="agilex", episodes=episodes,
                         state_dim=14, video=video, seed=seed)


def droid_like(root: Path, tasks=("put the marker in the cup",), steps=20, seed=2) -> Path:
    rng = np.random.default_rng(seed)
    episodes = [(droid_actions(steps, rng), task) for task in tasks]
    cameras = ["observation.images.exterior_image_1_left", "observation.images.exterior_image_2_left",
               "observation.images.wrist_image_left"]
    return write_dataset(root, cameras=cameras, size=(180, 320), fps=15, robot_type="franka", episodes=episodes,
                         state_dim=8, video=True, seed=seed)


ALOHA_MOTORS = [f"{side}_{joint}" for side in ("left", "right")
                for joint in ("waist", "shoulder", "elbow", "forearm_roll", "wrist_angle", "wrist_rotate", "gripper")]


def aloha_like(root: Path, tasks=("transfer_cube",), steps=30, size=(480, 640), seed=3) -> Path:
    """`size`: gym-aloha renders 480x640; a test may pass a smaller one to save encoding time."""
    rng = np.random.default_rng(seed)
    episodes = [(aloha_actions(steps, rng), task) for task in tasks]
    return write_dataset(root, cameras=["observation.images.top"], size=size, fps=50, robot_type="aloha",
                         episodes=episodes, state_dim=14, video=True, seed=seed, names=ALOHA_MOTORS)


DEGREE_ARM_JOINTS = ["shoulder_pan.pos", "shoulder_lift.pos", "elbow_flex.pos", "wrist_flex.pos", "wrist_roll.pos",
                     "wrist_yaw.pos"]


def degree_arm_like(root: Path, tasks=("turn the knob", "turn the knob again"), steps=24) -> Path:
    """A 6-joint arm in degrees whose shoulder pan runs 170 -> 190 in the first 8 steps and holds 190
    (past 180 for most frames); the other joints hold 10, -20, 30, -40, 50."""
    actions = np.tile([190.0, 10.0, -20.0, 30.0, -40.0, 50.0], (steps, 1))
    actions[:8, 0] = np.linspace(170.0, 190.0, 8)
    episodes = [(actions.copy(), task) for task in tasks]
    return write_dataset(root, cameras=["observation.images.front"], size=(32, 32), fps=30, robot_type="so100_follower",
                         episodes=episodes, state_dim=6, video=False, names=DEGREE_ARM_JOINTS)
