"""The expert's recorded actions, passed through the policy's action path, still complete the task.

A pipeline defect between the network's output and the motor command (the layout mapping or its
inverse, the units, the gripper polarity, the normalisation, chunk execution) turns a policy that
predicts the right chunk into one that fails. Here the network is replaced by an oracle head that
returns the expert's own next actions in the layout (the policy's `to_layout` of them), and
LeRobot's own `rollout` (what `lerobot-eval` runs) drives the simulator from the recorded
episode's seed through every other part: preprocessor, `select_action`'s queue of
`n_action_steps` out of each chunk, the layout's inverse, postprocessor, env processors.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from factories import BIN, run
from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
from lerobot.policies.factory import make_policy, make_pre_post_processors

from lerobot_vlact import VLActConfig
from lerobot_vlact.processors.prompt import PROMPT_KEY

SIZE, MAX_STEPS, CHUNK, EXECUTED = 64, 260, 8, 5  # EXECUTED < CHUNK: the queue drops each chunk's tail


@pytest.fixture(scope="module")
def expert_episode(tmp_path_factory):
    root = tmp_path_factory.mktemp("replay") / "libero_expert"
    log = run([str(BIN / "vlact-record-libero-demo"), str(root), "--episodes", "1", "--max-steps", str(MAX_STEPS),
               "--height", str(SIZE), "--width", str(SIZE), "--seed", "0"], timeout=900)
    assert "1/1 episodes succeeded" in log  # the expert itself completes the task
    return root


class Oracle:
    """The inference head's `sample`: the expert's actions from the step the queue has reached, in the layout."""

    def __init__(self, policy, recorded: np.ndarray):
        self.policy, self.recorded, self.step = policy, torch.as_tensor(recorded, dtype=torch.float32), 0

    def __call__(self, z, z_mask, extras, noise=None):
        index = torch.arange(self.step, self.step + CHUNK).clamp(max=len(self.recorded) - 1)
        self.step += EXECUTED  # select_action executes EXECUTED actions of each chunk, then asks again
        return self.policy.layout.to_layout(self.recorded[index])[None]


def prompts_read(policy) -> list[str]:
    """The instructions the policy's backbone pass reads, collected as the rollout runs."""
    seen, backbone_pass = [], policy._backbone_pass
    policy._backbone_pass = lambda batch, *args, **kwargs: seen.extend(batch[PROMPT_KEY]) or backbone_pass(
        batch, *args, **kwargs)
    return seen


def replay_from_seed_0(env, policy, env_pre, env_post, pre, post, recorded, prompts, meta) -> dict:
    """LeRobot's rollout of the oracle policy from the recorded episode's seed (the env is closed after);
    the episode applies exactly the recorded commands and reads the dataset's prompt."""
    from lerobot.scripts.lerobot_eval import rollout

    try:
        policy.reset()
        episode = rollout(env, policy, env_pre, env_post, pre, post, seeds=[0])
    finally:
        env.close()
    steps = int((~episode["done"][0]).sum()) + 1
    # The env ends an episode at success. The replay may reach it one step after the recording did (ALOHA seed 0:
    # 249 steps for 248 recorded, with actions equal to 1e-5); past the recording the oracle repeats its last action.
    assert len(recorded) <= steps <= len(recorded) + 1, (steps, len(recorded))
    np.testing.assert_allclose(episode["action"][0, :len(recorded)].numpy(), recorded, atol=1e-5)  # the round trip
    assert set(prompts) == set(meta.tasks.index)  # evaluation reads the prompt the dataset trains on
    return episode


@pytest.mark.libero
def test_libero_expert_actions_through_the_layout_and_back_complete_the_task(tiny_vlm, expert_episode):
    from lerobot_vlact.demo.libero_setup import ensure_libero

    ensure_libero(quiet=True)
    from lerobot.envs.configs import LiberoEnv
    from lerobot.envs.factory import make_env, make_env_pre_post_processors

    meta = LeRobotDatasetMetadata("local/libero_demo", root=expert_episode)
    recorded = np.stack(LeRobotDataset("local/libero_demo", root=expert_episode).hf_dataset["action"])
    assert recorded[:, 6].min() == -1.0 and recorded[:, 6].max() == 1.0  # LIBERO's gripper: -1 open, +1 closed
    config = VLActConfig(vlm_name_or_path=tiny_vlm, dtype="float32", device="cpu", heads=["oft"],
                         action_layout=True, embodiment="franka_libero", chunk_size=CHUNK,
                         n_action_steps=EXECUTED, oft_hidden_dim=32, image_size=(32, 32), push_to_hub=False)
    policy = make_policy(config, ds_meta=meta).eval()
    pre, post = make_pre_post_processors(policy.config, dataset_stats=meta.stats)
    oracle = Oracle(policy, recorded)
    policy.heads["oft"].sample = oracle
    prompts = prompts_read(policy)

    env_config = LiberoEnv(task="libero_object", task_ids=[0], fps=meta.fps, episode_length=MAX_STEPS,
                           observation_height=SIZE, observation_width=SIZE)  # as lerobot-eval builds it
    env = make_env(env_config, n_envs=1, use_async_envs=False)["libero_object"][0]
    env_pre, env_post = make_env_pre_post_processors(env_config, policy_cfg=policy.config)
    episode = replay_from_seed_0(env, policy, env_pre, env_post, pre, post, recorded, prompts, meta)
    assert bool(episode["success"][0].any()), "the replayed expert failed where it had succeeded"



ALOHA_HORIZON = 400  # lerobot.envs.configs.AlohaEnv.episode_length, the recorder's plan length


@pytest.fixture(scope="module")
def aloha_expert_episode(tmp_path_factory):
    root = tmp_path_factory.mktemp("replay") / "aloha_expert"
    log = run([str(BIN / "vlact-record-aloha-demo"), str(root), "--task", "transfer_cube", "--episodes", "1",
               "--seed", "0"], timeout=1500)
    assert "seed 0: max reward 4 of 4 -> kept" in log  # the expert completes the task from seed 0 itself
    return root


@pytest.mark.aloha
@pytest.mark.timeout(2400)  # recording and replay render 480 x 640 frames; a loaded 2-core machine is slow
def test_aloha_expert_actions_through_the_layout_and_back_complete_the_task(tiny_vlm, aloha_expert_episode):
    from lerobot.envs.configs import AlohaEnv
    from lerobot.envs.factory import make_env_pre_post_processors

    from lerobot_vlact.demo.aloha_expert import get_task
    from lerobot_vlact.demo.record_aloha_demo import make_eval_env

    meta = LeRobotDatasetMetadata("local/aloha_demo", root=aloha_expert_episode)
    recorded = np.stack(LeRobotDataset("local/aloha_demo", root=aloha_expert_episode).hf_dataset["action"])
    assert recorded[:, 13].max() == pytest.approx(1.0, abs=1e-3)  # gym-aloha's gripper: 1 open (right opens to grasp)
    assert len(recorded) < ALOHA_HORIZON  # the env terminated at reward 4 before the plan's end
    config = VLActConfig(vlm_name_or_path=tiny_vlm, dtype="float32", device="cpu", heads=["oft"],
                         action_layout=True, embodiment="aloha", chunk_size=CHUNK,
                         n_action_steps=EXECUTED, oft_hidden_dim=32, image_size=(32, 32), push_to_hub=False)
    policy = make_policy(config, ds_meta=meta).eval()
    assert policy.config.embodiment_spec["name"] == "aloha"
    pre, post = make_pre_post_processors(policy.config, dataset_stats=meta.stats)
    policy.heads["oft"].sample = Oracle(policy, recorded)
    prompts = prompts_read(policy)

    # The recorder resets its env with reset(seed=[0]) and rollout resets with reset(seed=seeds):
    # gym-aloha's reset(seed) places the cube at sample_box_pose(seed), so both start from one pose.
    env_config = AlohaEnv(task="AlohaTransferCube-v0", fps=meta.fps, episode_length=ALOHA_HORIZON)
    env = make_eval_env(get_task("transfer_cube"))  # make_env(env_config), rendering only the `top` camera it keeps
    env_pre, env_post = make_env_pre_post_processors(env_config, policy_cfg=policy.config)
    episode = replay_from_seed_0(env, policy, env_pre, env_post, pre, post, recorded, prompts, meta)
    assert float(episode["reward"][0].max()) == 4.0, "the replayed expert failed where it had succeeded"
    assert bool(episode["success"][0].any())
