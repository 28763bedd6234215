"""Record scripted bimanual ALOHA demonstrations (gym-aloha) as a LeRobot v3 dataset.

``vlact-record-aloha-demo OUT --task transfer_cube|insertion --episodes N [--seed S]``

Episode k replays the expert's joint trajectory (``aloha_expert.joint_trajectory``, planned in the
end-effector variant of the task for seed S + k) in the env that ``lerobot-eval --env.type=aloha
--env.task=AlohaTransferCube-v0`` (or ``AlohaInsertion-v0``) builds: ``lerobot.envs.configs.AlohaEnv``
-> ``make_env`` -> a 1-env ``SyncVectorEnv`` of ``gym_aloha/Aloha*-v0``, reset with the same seed
(which places the object). Each frame stores what eval gives the policy before the step
(``lerobot.envs.utils.preprocess_observation``; ALOHA has no env processor):

* ``observation.images.top``  the ``top`` camera, (480, 640, 3) uint8, as video. gym-aloha renders
  480 x 640 whatever ``--env.observation_height/width`` say (LeRobot 0.6.1's ``AlohaEnv.gym_kwargs``
  does not pass them on), so the recorder has no image-size flag; a policy resizes for itself.
* ``observation.state``       ``agent_pos``: float32 (14,) = left 6 joints (rad), left gripper,
  right 6 joints, right gripper; grippers normalised, 0 closed .. 1 open.
* ``action``                  float32 (14,): the joint-position targets, same order and units.

fps = 50 (gym-aloha's DT = 0.02 s = ``AlohaEnv.fps``), ``robot_type`` "aloha". An episode ends when
the env terminates (reward 4 = the task's max, gym-aloha's success) or after 400 steps
(``AlohaEnv.episode_length``). Only successful episodes are kept: seeds are tried in turn until N
episodes succeeded (at most 2 N + 5 tries), and the expert's success rate is printed.
"""

from __future__ import annotations

import argparse
import collections
import os
import sys
import time
from pathlib import Path

import numpy as np

from lerobot_vlact.demo.aloha_expert import HORIZON, AlohaTask, get_task, joint_trajectory
from lerobot_vlact.output_folder import check_output_folder, new_output_folder

os.environ.setdefault("MUJOCO_GL", "egl")

FPS = 50  # gym_aloha.constants.FPS; lerobot.envs.configs.AlohaEnv.fps
HEIGHT, WIDTH = 480, 640  # gym_aloha.env.AlohaEnv defaults, the size LeRobot's AlohaEnv renders
MAX_REWARD = 4  # both tasks' max_reward (gym_aloha.tasks.sim); gym-aloha's is_success
ROBOT_TYPE = "aloha"
IMAGE_KEY, STATE_KEY = "observation.images.top", "observation.state"
MOTORS = [f"{side}_{joint}" for side in ("left", "right")
          for joint in ("waist", "shoulder", "elbow", "forearm_roll", "wrist_angle", "wrist_rotate", "gripper")]


def dataset_features() -> dict:
    vector = {"dtype": "float32", "shape": (14,), "names": MOTORS}
    return {
        IMAGE_KEY: {"dtype": "video", "shape": (HEIGHT, WIDTH, 3), "names": ["height", "width", "channels"]},
        STATE_KEY: dict(vector),
        "action": dict(vector),
        "next.reward": {"dtype": "float32", "shape": (1,), "names": None},
        "next.success": {"dtype": "bool", "shape": (1,), "names": None},
    }


def make_eval_env(task: AlohaTask):
    """A 1-env vector env as ``lerobot-eval --env.type=aloha --env.task=<task.env_task>`` makes it."""
    from lerobot.envs.configs import AlohaEnv
    from lerobot.envs.factory import make_env

    cfg = AlohaEnv(task=task.env_task, fps=FPS, episode_length=HORIZON)
    vec = next(iter(make_env(cfg, n_envs=1, use_async_envs=False)["aloha"].values()))
    _render_top_only(vec.envs[0].unwrapped._env.task)
    return vec


def _render_top_only(sim_task) -> None:
    """gym-aloha's joint-space task renders three 480 x 640 cameras a step (``top``, ``angle``,
    ``vis``) and its env keeps only ``top`` (``AlohaEnv._format_raw_obs``); render that one alone,
    the same image, in a third of the time. Only the recorder's env instance is changed."""
    def observe(physics):
        obs = collections.OrderedDict(qpos=sim_task.get_qpos(physics), qvel=sim_task.get_qvel(physics),
                                      env_state=sim_task.get_env_state(physics))
        obs["images"] = {"top": physics.render(height=HEIGHT, width=WIDTH, camera_id="top")}
        return obs

    sim_task.get_observation = observe


def eval_task_text(vec) -> str:
    """The task string `lerobot-eval`'s rollout gives the policy for this env: the sub-env's
    `task_description`, else its `task`. gym-aloha has only `task`, its short name
    ("transfer_cube"), so that is the dataset's task: a language-conditioned policy then reads at
    evaluation the prompt it was trained on."""
    for name in ("task_description", "task"):
        try:
            return str(list(vec.call(name))[0])
        except (AttributeError, NotImplementedError):
            continue
    raise ValueError("the ALOHA env has neither 'task_description' nor 'task'; lerobot-eval would give an empty task")


def record_episode(ds, vec, task: AlohaTask, seed: int, actions: np.ndarray) -> float:
    """Replay `actions` from reset(seed), adding one frame per step; the episode's max reward."""
    raw, _ = vec.reset(seed=[seed])
    best, text = 0.0, eval_task_text(vec)
    for action in actions.astype(np.float32):
        raw_next, reward, terminated, truncated, _ = vec.step(action[None])
        best = max(best, float(reward[0]))
        ds.add_frame({
            IMAGE_KEY: raw["pixels"]["top"][0],
            STATE_KEY: raw["agent_pos"][0].astype(np.float32),
            "action": action,
            "next.reward": np.array([reward[0]], dtype=np.float32),
            "next.success": np.array([best >= MAX_REWARD]),
            "task": text,
        })
        raw = raw_next
        if terminated[0] or truncated[0]:
            break
    return best


def record(out: Path, task_name: str, episodes: int, seed: int, repo_id: str, overwrite: bool = False) -> dict:
    """Write `episodes` successful episodes to `out`; returns the tally (tries, successes)."""
    task = get_task(task_name)
    if episodes < 1:
        raise ValueError(f"--episodes: expected at least 1, found {episodes}")
    check_output_folder(out, overwrite)  # before the simulator starts
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    max_tries, tries, kept, t_all = 2 * episodes + 5, 0, 0, time.time()
    with new_output_folder(out, overwrite) as staging:
        staging.rmdir()  # LeRobotDataset.create makes its root itself
        ds = LeRobotDataset.create(repo_id=repo_id, fps=FPS, features=dataset_features(), root=staging,
                                   robot_type=ROBOT_TYPE, use_videos=True)
        vec = make_eval_env(task)
        try:
            while kept < episodes:
                if tries == max_tries:
                    raise RuntimeError(f"the expert succeeded in only {kept} of {tries} episodes "
                                       f"(seeds {seed}..{seed + tries - 1}); {episodes} were asked for")
                s, tries, t0 = seed + tries, tries + 1, time.time()
                actions, _ = joint_trajectory(task, s)
                best = record_episode(ds, vec, task, s, actions)
                success = best >= MAX_REWARD
                if success:
                    ds.save_episode()
                    kept += 1
                else:
                    ds.clear_episode_buffer()
                print(f"[vlact-record-aloha-demo] seed {s}: max reward {best:g} of {MAX_REWARD} -> "
                      f"{'kept' if success else 'dropped'} ({time.time() - t0:.1f}s)", flush=True)
        finally:
            ds.finalize()
            vec.close()
    print(f"[vlact-record-aloha-demo] {task.name}: the expert succeeded in {kept} of {tries} episodes "
          f"({100 * kept / tries:.0f}%); wrote {kept} episodes to {out} in {time.time() - t_all:.0f}s; "
          f"evaluate with lerobot-eval --env.type=aloha --env.task={task.env_task}", flush=True)
    return {"tries": tries, "successes": kept}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="vlact-record-aloha-demo", description=__doc__.split("\n\n")[0])
    p.add_argument("out", type=Path, help="dataset folder to create (a LeRobotDataset root; new or empty)")
    p.add_argument("--task", required=True, help="transfer_cube or insertion")
    p.add_argument("--episodes", type=int, required=True, help="successful episodes to record")
    p.add_argument("--seed", type=int, default=0, help="first env seed (it places the object)")
    p.add_argument("--repo-id", default="local/aloha_demo")
    p.add_argument("--overwrite", action="store_true", help="replace OUT if it holds anything")
    a = p.parse_args(argv)
    try:
        record(a.out, a.task, a.episodes, a.seed, a.repo_id, a.overwrite)
    except (ValueError, FileExistsError, RuntimeError) as e:
        p.error(str(e))
    return 0


if __name__ == "__main__":
    sys.exit(main())
