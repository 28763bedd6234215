"""A synthetic bimanual (AgileX / ALOHA-style) LeRobot dataset: the demo mixture's second robot.

No bimanual simulator is installed here, so the episodes are generated, but in the conventions
of the published data (facts taken from these sources, no code):

* RoboTwin 2.0's LeRobot converter (RoboTwin-Platform/RoboTwin,
  ``policy/pi0/examples/aloha_real/convert_aloha_data_to_lerobot_robotwin.py``): cameras
  ``cam_high``, ``cam_left_wrist``, ``cam_right_wrist`` stored as video; 14 motors ``left_waist,
  left_shoulder, left_elbow, left_forearm_roll, left_wrist_angle, left_wrist_rotate,
  left_gripper`` then the same for ``right_``; ``action`` and ``observation.state`` share them;
  ``fps=50``; one language instruction per episode. The ``lerobot/aloha_static_*`` dataset cards
  use the same names, 50 fps and ``robot_type`` ``aloha``.
* RoboTwin 2.0's ``envs/robot/robot.py``: an arm's joint vector is its 6 joint targets in radians
  followed by the gripper value normalised to [0, 1], where 1 is open (``> 0.8`` counts as open,
  ``< 0.2`` as closed).
* RoboTwin 2.0's ``task_config/_camera_config.yml``: the D435 head and wrist cameras of the
  ``aloha-agilex`` embodiment render 320 x 240 (width x height).

Each episode moves both arms smoothly (minimum-jerk segments) from a home pose to a grasp pose,
closes that arm's gripper for about a fifth of the episode, and moves on. Both wrist-rotate
joints start within 0.2 rad of +-pi and cross it, so their recorded values (wrapped to
[-pi, pi), as joint encoders report them) jump by about 2 pi once per episode. The state is the
previous step's command (the follower arm one control step behind). Images are drawn, not noise:
the head camera shows both arms from above, each wrist camera a stripe pattern that turns with
the wrist and two fingers that open and close with the gripper. Deterministic for a seed.

Usage: ``vlact-make-bimanual-demo OUT_ROOT [--episodes 2] [--frames 40] [--height 96 --width 128]``
"""

from __future__ import annotations

import argparse
import math
import shutil
import sys
from pathlib import Path

import numpy as np

from lerobot_vlact.embodiments import wrap_angle

ARM_JOINTS = ("waist", "shoulder", "elbow", "forearm_roll", "wrist_angle", "wrist_rotate")
MOTORS = [f"{side}_{j}" for side in ("left", "right") for j in (*ARM_JOINTS, "gripper")]
CAMERAS = ("observation.images.cam_high", "observation.images.cam_left_wrist",
           "observation.images.cam_right_wrist")
WRIST_ROTATE = (5, 12)
GRIPPERS = (6, 13)
HOME = np.array([0.0, -0.96, 1.16, 0.0, -0.3, 0.0])
CLOSED_SHARE = 0.2
TASKS = (
    "pick up the bottle with the left arm and hand it over to the right arm",
    "lift the red block with the right arm and place it on the plate",
    "grab the cup with the left arm and put it on the coaster",
    "pick up the hammer with the right arm and beat the block",
)


def _min_jerk(frames: int) -> np.ndarray:
    tau = np.linspace(0.0, 1.0, frames)
    return 10 * tau**3 - 15 * tau**4 + 6 * tau**5


def _arm(rng: np.random.Generator, frames: int, sign: float) -> np.ndarray:
    """(T, 7) unwrapped joints + gripper of one arm: approach, hold while the gripper closes, move on.

    The gripper is below 0.5 on ``round(CLOSED_SHARE * frames)`` frames: 2-frame ramps either side
    of a plateau at 0, with the arm still during the ramps and the plateau.
    """
    closed = max(3, round(CLOSED_SHARE * frames))
    hold = closed + 2  # plateau (closed - 1 frames) + ramps of 2 frames, one of each below 0.5
    margin = int(0.3 * frames)
    start = int(rng.integers(min(margin, frames - hold - 2), max(margin, frames - hold - margin) + 1))
    home = HOME.copy()
    home[0] += sign * 0.2
    home[5] = sign * (math.pi - rng.uniform(0.05, 0.2))  # wrist rotate next to the wrap boundary
    grasp = home + rng.uniform(-0.25, 0.25, 6)
    grasp[5] = home[5] + sign * rng.uniform(0.3, 0.45)  # ... and across it
    leave = grasp + rng.uniform(-0.2, 0.2, 6)
    leave[1] -= 0.15  # lift
    q = np.empty((frames, 6))
    q[:start] = home + np.outer(_min_jerk(start), grasp - home)
    q[start : start + hold] = grasp
    q[start + hold :] = grasp + np.outer(_min_jerk(frames - start - hold), leave - grasp)
    ramp = _min_jerk(4)[1:3]  # 0.26, 0.74
    gripper = np.ones(frames)
    gripper[start : start + hold] = np.concatenate([1.0 - ramp, np.zeros(hold - 4), ramp])
    return np.concatenate([q, gripper[:, None]], axis=1)


def episode_actions(seed: int, episode: int, frames: int) -> np.ndarray:
    """(T, 14) float32 actions: [left 6 joints (rad, wrapped), left gripper, right 6, right gripper]."""
    rng = np.random.default_rng([seed, episode])
    actions = np.concatenate([_arm(rng, frames, 1.0), _arm(rng, frames, -1.0)], axis=1)
    joints = [i for i in range(14) if i not in GRIPPERS]
    actions[:, joints] = wrap_angle(actions[:, joints])
    return actions.astype(np.float32)


def _head_view(joints: np.ndarray, height: int, width: int) -> np.ndarray:
    from PIL import Image, ImageDraw

    img = Image.new("RGB", (width, height), (196, 180, 150))
    draw = ImageDraw.Draw(img)
    scale = 0.32 * height
    for arm, colour in ((0, (40, 70, 200)), (7, (200, 50, 40))):
        base = np.array([width * (0.3 if arm == 0 else 0.7), height * 0.92])
        heading = -math.pi / 2 + joints[arm]
        elbow = base + scale * (1.0 + 0.3 * math.sin(joints[arm + 1])) * np.array([math.cos(heading), math.sin(heading)])
        heading += joints[arm + 2] - 1.16 + (0.5 if arm == 0 else -0.5)
        hand = elbow + scale * 0.8 * np.array([math.cos(heading), math.sin(heading)])
        draw.line([tuple(base), tuple(elbow), tuple(hand)], fill=colour, width=max(2, height // 24))
        spread = 2 + 0.05 * height * joints[arm + 6]
        turn = joints[arm + 5]
        for side in (-1, 1):
            tip = hand + side * spread * np.array([math.cos(turn), math.sin(turn)])
            draw.line([tuple(hand), tuple(tip)], fill=(20, 20, 20), width=max(1, height // 40))
    return np.asarray(img)


def _wrist_view(joints: np.ndarray, arm: int, height: int, width: int) -> np.ndarray:
    y, x = np.mgrid[0:height, 0:width] / height
    turn = joints[arm + 5]
    phase = 6.0 * joints[arm] + 4.0 * joints[arm + 1]
    stripes = np.sin(9.0 * (x * math.cos(turn) + y * math.sin(turn)) + phase) > 0
    img = np.where(stripes[..., None], np.array([210, 200, 170]), np.array([120, 140, 90])).astype(np.uint8)
    gap = int((0.1 + 0.3 * joints[arm + 6]) * width / 2)
    rows, left, right = slice(int(0.6 * height), height), width // 2 - gap, width // 2 + gap
    img[rows, max(0, left - width // 10) : left] = 30
    img[rows, right : right + width // 10] = 30
    return img


def render(joints: np.ndarray, height: int, width: int) -> dict[str, np.ndarray]:
    """(H, W, 3) uint8 images of the three cameras for one 14-dim joint vector."""
    return {CAMERAS[0]: _head_view(joints, height, width),
            CAMERAS[1]: _wrist_view(joints, 0, height, width),
            CAMERAS[2]: _wrist_view(joints, 7, height, width)}


def dataset_features(height: int, width: int) -> dict:
    video = {"dtype": "video", "shape": (height, width, 3), "names": ["height", "width", "channels"]}
    vector = {"dtype": "float32", "shape": (14,), "names": MOTORS}
    return {**{cam: dict(video) for cam in CAMERAS}, "observation.state": dict(vector), "action": dict(vector)}


def make_bimanual_demo(out_root: Path, repo_id: str = "local/bimanual_demo", episodes: int = 2,
                       frames: int = 40, height: int = 96, width: int = 128, fps: int = 50, seed: int = 0,
                       robot_type: str = "agilex", overwrite: bool = False) -> Path:
    """Write the dataset to ``out_root`` (refused if it exists, unless ``overwrite``)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    if episodes < 1 or frames < 10:
        raise ValueError(f"need episodes >= 1 and frames >= 10, got episodes={episodes}, frames={frames}")
    if height < 16 or width < 16 or height % 2 or width % 2:
        raise ValueError(f"height and width must be even and >= 16 (yuv420p video), got {height}x{width}")
    if out_root.exists():
        if not overwrite:
            raise FileExistsError(f"{out_root} already exists; pass --overwrite to replace it")
        shutil.rmtree(out_root)
    ds = LeRobotDataset.create(repo_id=repo_id, fps=fps, features=dataset_features(height, width),
                               root=out_root, robot_type=robot_type, use_videos=True)
    try:
        for ep in range(episodes):
            actions = episode_actions(seed, ep, frames)
            states = np.concatenate([actions[:1], actions[:-1]])
            task = TASKS[(seed + ep) % len(TASKS)]
            for t in range(frames):
                ds.add_frame({**render(states[t], height, width), "observation.state": states[t],
                              "action": actions[t], "task": task})
            ds.save_episode()
    finally:
        ds.finalize()
    print(f"[vlact-make-bimanual-demo] wrote {episodes} episodes x {frames} frames ({height}x{width}, "
          f"{fps} fps, robot_type {robot_type}) to {out_root}", flush=True)
    return out_root


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="vlact-make-bimanual-demo", description=__doc__.split("\n\n")[0])
    p.add_argument("out_root", type=Path, help="dataset folder to create (LeRobotDataset root)")
    p.add_argument("--repo-id", default="local/bimanual_demo")
    p.add_argument("--episodes", type=int, default=2)
    p.add_argument("--frames", type=int, default=40, help="frames per episode")
    p.add_argument("--height", type=int, default=96, help="camera height (RoboTwin's D435: 240)")
    p.add_argument("--width", type=int, default=128, help="camera width (RoboTwin's D435: 320)")
    p.add_argument("--fps", type=int, default=50)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--robot-type", default="agilex", help="meta/info.json robot_type (RoboTwin's converter: aloha)")
    p.add_argument("--overwrite", action="store_true", help="delete OUT_ROOT first if it exists")
    a = p.parse_args(argv)
    try:
        make_bimanual_demo(a.out_root, a.repo_id, a.episodes, a.frames, a.height, a.width, a.fps, a.seed,
                           a.robot_type, a.overwrite)
    except (ValueError, FileExistsError) as e:
        p.error(str(e))
    return 0


if __name__ == "__main__":
    sys.exit(main())
