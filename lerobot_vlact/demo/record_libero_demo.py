"""Record a small LIBERO demo ``LeRobotDataset`` with a scripted pick controller.

The environment is built exactly the way ``lerobot-eval --env.type=libero`` builds it
(``LiberoEnv`` config -> ``make_env`` -> ``SyncVectorEnv`` of LeRobot's ``LiberoEnv``), and
every observation goes through the same processing that eval applies before the policy
sees it (``preprocess_observation`` then the env preprocessor, i.e. ``LiberoProcessorStep``:
180-degree image flip and the 8-D state ``[eef_pos(3), eef_axis_angle(3), gripper_qpos(2)]``).
The dataset therefore stores what a policy gets at eval time:

* ``observation.images.image``  (agentview)   image, (H, W, 3) uint8 on disk -> (3, H, W) float in [0, 1]
* ``observation.images.image2`` (wrist)       same
* ``observation.state``                       float32 (8,)
* ``action``                                  float32 (7,): delta EEF pose in [-1, 1] + gripper (-1 open, +1 close)

Evaluate a policy trained on it with the same camera size, e.g.
``lerobot-eval --env.type=libero --env.task=libero_object --env.task_ids='[0]'
--env.observation_height=128 --env.observation_width=128 ...``.

The actions come from ``PickPlaceExpert`` (``pick_place_expert.py``): it picks the task's first
object of interest and drops it into the second (the basket), with translation commands of norm
<= 0.4 and no rotation. On ``libero_object`` task 0 it succeeded in 10 of 10 init states after
222-230 steps (``bench/libero_expert.py``), so pass ``--max-steps`` of at least 240 (the default
is LIBERO-Object's eval limit, 280). An episode ends at LIBERO's success flag (the env terminates
there) or after ``--max-steps`` frames.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import time
from pathlib import Path

import numpy as np

from lerobot_vlact.demo.pick_place_expert import PickPlaceExpert

# robosuite forces EGL anyway unless osmesa/glx is requested; be explicit before any import.
os.environ.setdefault("MUJOCO_GL", "egl")

IMG_KEYS = ("observation.images.image", "observation.images.image2")
STATE_KEY = "observation.state"
STATE_NAMES = ["eef_x", "eef_y", "eef_z", "eef_axis_angle_x", "eef_axis_angle_y", "eef_axis_angle_z",
               "gripper_qpos_left", "gripper_qpos_right"]
ACTION_NAMES = ["dx", "dy", "dz", "droll", "dpitch", "dyaw", "gripper"]


def dataset_features(height: int, width: int) -> dict:
    img = {"dtype": "image", "shape": (height, width, 3), "names": ["height", "width", "channels"]}
    return {
        IMG_KEYS[0]: dict(img),
        IMG_KEYS[1]: dict(img),
        STATE_KEY: {"dtype": "float32", "shape": (8,), "names": STATE_NAMES},
        "action": {"dtype": "float32", "shape": (7,), "names": ACTION_NAMES},
        "next.reward": {"dtype": "float32", "shape": (1,), "names": None},
        "next.success": {"dtype": "bool", "shape": (1,), "names": None},
        "next.done": {"dtype": "bool", "shape": (1,), "names": None},
    }


def _policy_view(raw_obs: dict, task: str, env_preprocessor) -> dict:
    """Exactly the observation processing lerobot-eval's rollout() applies before the policy."""
    from lerobot.envs.utils import preprocess_observation

    obs = preprocess_observation(raw_obs)
    obs["task"] = [task]
    return env_preprocessor(obs)


def _to_frame(pobs: dict) -> dict:
    import torch

    frame = {}
    for k in IMG_KEYS:
        img = pobs[k][0]  # (3, H, W) float in [0, 1], already flipped like eval
        frame[k] = (img.permute(1, 2, 0) * 255.0).round().clamp(0, 255).to(torch.uint8).cpu().numpy()
    frame[STATE_KEY] = pobs[STATE_KEY][0].to(torch.float32).cpu().numpy()
    return frame


def make_eval_envs(suite: str, task_ids: list[int], fps: int, max_steps: int, height: int, width: int,
                   hard_reset: bool = True):
    """{task_id: 1-env SyncVectorEnv} and eval's env preprocessor, as ``lerobot-eval`` builds them."""
    from lerobot_vlact.demo.libero_setup import ensure_libero

    ensure_libero(quiet=True)  # before anything imports libero.libero

    from lerobot.envs.configs import LiberoEnv as LiberoEnvConfig
    from lerobot.envs.factory import make_env, make_env_pre_post_processors

    env_cfg = LiberoEnvConfig(task=suite, task_ids=task_ids, fps=fps, episode_length=max_steps,
                              observation_height=height, observation_width=width, hard_reset=hard_reset)
    envs = make_env(env_cfg, n_envs=1, use_async_envs=False)[suite]
    env_pre, _ = make_env_pre_post_processors(env_cfg, policy_cfg=None)
    return envs, env_pre


class SceneObjects:
    """The task's objects of interest in a freshly reset 1-env vector env, read from the simulator."""

    def __init__(self, vec):
        lib_env = vec.envs[0].unwrapped  # lerobot.envs.libero.LiberoEnv
        self.task = lib_env.task_description
        self._sim_env = lib_env._env.env  # LIBERO problem env (robosuite)
        interest = list(self._sim_env.obj_of_interest)
        self.target, self.place = interest[0], (interest[1] if len(interest) > 1 else None)

    def pos(self, name: str | None) -> np.ndarray | None:
        """World position (m) of an object's body origin; None for None."""
        if name is None:
            return None
        return np.array(self._sim_env.sim.data.body_xpos[self._sim_env.obj_body_id[name]])


def record(out_root: Path, repo_id: str, suite: str, task_ids: list[int], episodes: int, max_steps: int,
           fps: int, height: int, width: int, seed: int, hard_reset: bool, noise: float,
           overwrite: bool, image_writer_threads: int) -> Path:
    if out_root.exists():
        if not overwrite:
            raise SystemExit(f"{out_root} already exists; pass --overwrite to replace it.")
        shutil.rmtree(out_root)

    envs, env_pre = make_eval_envs(suite, task_ids, fps, max_steps, height, width, hard_reset)
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset.create(repo_id=repo_id, fps=fps, features=dataset_features(height, width),
                               root=out_root, robot_type="panda", use_videos=False,
                               image_writer_threads=image_writer_threads)
    rng = np.random.default_rng(seed)
    t_all, successes = time.time(), 0
    try:
        for ep in range(episodes):
            tid = task_ids[ep % len(task_ids)]
            vec = envs[tid]
            t0 = time.time()
            raw, _ = vec.reset(seed=[seed + ep])
            scene = SceneObjects(vec)
            task = scene.task
            expert = PickPlaceExpert(rng=rng, noise=noise)
            n, success, obj_z0 = 0, False, scene.pos(scene.target)[2]
            for step in range(max_steps):
                pobs = _policy_view(raw, task, env_pre)
                eef = np.asarray(raw["robot_state"]["eef"]["pos"][0], dtype=np.float64)
                action = expert.act(eef, scene.pos(scene.target), scene.pos(scene.place))
                raw, reward, term, trunc, info = vec.step(action[None])
                done = bool(term[0] or trunc[0]) or step == max_steps - 1
                success = success or bool(np.asarray(info.get("is_success", [False]))[0])
                frame = _to_frame(pobs)
                frame.update({
                    "action": action.astype(np.float32),
                    "next.reward": np.array([reward[0]], dtype=np.float32),
                    "next.success": np.array([success], dtype=bool),
                    "next.done": np.array([done], dtype=bool),
                    "task": task,
                })
                ds.add_frame(frame)
                n += 1
                if term[0] or trunc[0]:
                    break
            ds.save_episode()
            successes += success
            lifted = scene.pos(scene.target)[2] - obj_z0
            print(f"[vlact-record-libero-demo] episode {ep}: task {tid} '{task}', {n} frames, "
                  f"final phase {expert.phase}, object raised {lifted * 100:.1f} cm, success={success}, "
                  f"{time.time() - t0:.1f}s", flush=True)
    finally:
        ds.finalize()
        for vec in envs.values():
            vec.close()
    if successes < episodes:
        print(f"[vlact-record-libero-demo] note: {episodes - successes} episode(s) ended without success; "
              f"the expert needs about 230 steps on libero_object task 0 (--max-steps is {max_steps})",
              flush=True)
    print(f"[vlact-record-libero-demo] {successes}/{episodes} episodes succeeded; "
          f"wrote {ds.meta.total_frames} frames to {out_root} "
          f"in {time.time() - t_all:.1f}s; evaluate with --env.task={suite} --env.task_ids='{task_ids}' "
          f"--env.observation_height={height} --env.observation_width={width} --env.fps={fps}", flush=True)
    return out_root


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="vlact-record-libero-demo", description=__doc__.split("\n\n")[0])
    p.add_argument("out_root", type=Path, help="dataset folder to create (LeRobotDataset root)")
    p.add_argument("--repo-id", default="local/libero_demo")
    p.add_argument("--suite", default="libero_object", help="LIBERO suite (libero_object, libero_spatial, ...)")
    p.add_argument("--task-ids", default="0", help="comma-separated task ids; episodes cycle through them")
    p.add_argument("--episodes", type=int, default=4)
    p.add_argument("--max-steps", type=int, default=280,
                   help="most frames per episode (the env episode_length); an episode ends early on success")
    p.add_argument("--fps", type=int, default=20, help="= LIBERO control_freq; pass the same --env.fps to eval")
    p.add_argument("--height", type=int, default=128, help="camera height (= --env.observation_height)")
    p.add_argument("--width", type=int, default=128, help="camera width (= --env.observation_width)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--noise", type=float, default=0.0, help="Gaussian noise on the translation action")
    p.add_argument("--soft-reset", action="store_true", help="faster resets (env hard_reset=False)")
    p.add_argument("--image-writer-threads", type=int, default=2)
    p.add_argument("--overwrite", action="store_true", help="delete OUT_ROOT first if it exists")
    a = p.parse_args(argv)
    task_ids = [int(t) for t in str(a.task_ids).replace("[", "").replace("]", "").split(",") if t.strip()]
    if a.episodes < 1 or a.max_steps < 1 or not task_ids:
        p.error("--episodes, --max-steps must be >= 1 and --task-ids non-empty")
    record(a.out_root, a.repo_id, a.suite, task_ids, a.episodes, a.max_steps, a.fps, a.height, a.width,
           a.seed, not a.soft_reset, a.noise, a.overwrite, a.image_writer_threads)
    return 0


if __name__ == "__main__":
    sys.exit(main())
