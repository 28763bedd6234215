"""A scripted bimanual expert for gym-aloha's two tasks: an end-effector plan, executed as joints.

The method of the ACT work (Zhao et al. 2023, scripted simulated demonstrations), re-implemented
here on gym-aloha 0.1.5's own task classes:

1. In the mocap end-effector variant of the task (``gym_aloha.tasks.sim_end_effector``, assets
   ``bimanual_viperx_end_effector_*.xml``) the object starts at the pose gym-aloha's joint-space
   env samples for the same seed (``gym_aloha.utils.sample_box_pose`` / ``sample_insertion_pose``,
   as ``gym_aloha.env.AlohaEnv.reset(seed)`` does). Each gripper's mocap body follows a piecewise
   linear waypoint plan; the arm follows its mocap through a weld. Most waypoints come from the
   initial pose; the left gripper's handover target is planned from where the right arm holds the
   cube (step ``HANDOVER``), and from step ``ALIGN`` the right mocap aims the peg at the socket
   closed-loop from both objects' measured poses (``peg_servo.PegServo``). For insertion the welds
   are stiffer and the forearm rolls narrower than gym-aloha's (``_hold_insertion_wrists``).
2. After every control step (``DT`` = 0.02 s, 50 Hz) the 14 joint values are read: left 6 joints
   (radians), left gripper, right 6 joints, right gripper. Each gripper value is the *commanded*
   normalised finger position (0 closed, 1 open; ``normalize_puppet_gripper_position`` of the
   finger control), not the measured one, so a gripper that holds an object still squeezes it.
3. That (T, 14) trajectory, replayed once in the joint-space task (``gym_aloha.tasks.sim`` takes
   the same 14 values as position targets, ``BimanualViperXTask.before_step``), has each arm
   target moved by what the replay fell short of it (``corrected_for_tracking``): the action sequence.

``joint_trajectory(task, seed)`` runs steps 1-3 without rendering (a few seconds);
``replay_max_reward`` replays the result in the joint-space task without rendering. Measure the
expert with ``python -m lerobot_vlact.demo.aloha_expert --task insertion --episodes 40``
(2026-12-17, seeds 0-39: insertion 40/40 joint replays reach reward 4, transfer_cube 40/40).
"""

from __future__ import annotations

import argparse
import collections
import sys
from dataclasses import dataclass

import numpy as np

from lerobot_vlact.demo.peg_servo import PegServo

HORIZON = 400  # steps: 8 s at 50 Hz, LeRobot's AlohaEnv.episode_length
MEET_CUBE = np.array([0.0, 0.5, 0.25])  # metres, world frame: where the cube changes hands
MEET_PEG = np.array([0.0, 0.5, 0.15])  # where peg and socket meet
PEG_LIFT = 0.00715  # metres: the right gripper holds the peg this much higher than the socket
OPEN, CLOSED = 1.0, 0.0  # gym-aloha's normalised gripper position
PICK_PITCH = -60  # degrees: the right gripper's grasp tilt from its reset pose, about its y axis
GRASP_Z = -0.025  # metres: the cube grasp's mocap height from the sampled (pre-settling) cube pose
LEFT_REACH = np.array([0.04, 0, -0.025])  # metres: left mocap target from the held cube's centre


@dataclass(frozen=True)
class AlohaTask:
    """One gym-aloha task: its names and object joints."""

    name: str  # the recorder's --task
    env_task: str  # LeRobot's --env.task (gym id without the "gym_aloha/" namespace)
    object_joints: tuple[str, ...]  # free joints set from the sampled pose, in sample order


TASKS = {
    "transfer_cube": AlohaTask("transfer_cube", "AlohaTransferCube-v0", ("red_box_joint",)),
    "insertion": AlohaTask("insertion", "AlohaInsertion-v0", ("red_peg_joint", "blue_socket_joint")),
}


def get_task(name: str) -> AlohaTask:
    if name not in TASKS:
        raise ValueError(f"--task: unknown ALOHA task {name!r}; expected one of {sorted(TASKS)}")
    return TASKS[name]


def object_pose(task: AlohaTask, seed: int) -> np.ndarray:
    """The object pose(s) gym-aloha's joint-space env samples on reset(seed): (7 * n_objects,)."""
    from gym_aloha.utils import sample_box_pose, sample_insertion_pose

    if task.name == "transfer_cube":
        return sample_box_pose(seed)
    return np.concatenate(sample_insertion_pose(seed))


def _quat(axis, degrees: float, base=(1.0, 0.0, 0.0, 0.0)) -> np.ndarray:
    """base * rotation(axis, degrees), MuJoCo's (w, x, y, z) order."""
    import mujoco

    turn, out = np.zeros(4), np.zeros(4)
    mujoco.mju_axisAngle2Quat(turn, np.asarray(axis, dtype=np.float64), np.deg2rad(degrees))
    mujoco.mju_mulQuat(out, np.asarray(base, dtype=np.float64), turn)
    return out


SIDE = _quat([1, 0, 0], 90)  # the left gripper turned so that its fingers open up and down


def _turn_world(quat, axis, radians: float) -> np.ndarray:
    """rotation(axis, radians) * quat: `quat` turned about a world axis."""
    return _mul(_quat(axis, np.rad2deg(radians)), quat)


def _mul(a, b) -> np.ndarray:
    import mujoco

    out = np.zeros(4)
    mujoco.mju_mulQuat(out, np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64))
    return out


def facing_yaw(base_xy, target_xy) -> float:
    """Yaw (radians, in [-pi, pi)) that turns the right gripper's reset heading (-x) toward
    `target_xy` as seen from the arm's base."""
    d = np.asarray(target_xy, dtype=np.float64) - np.asarray(base_xy, dtype=np.float64)
    return float(np.remainder(np.arctan2(d[1], d[0]), 2 * np.pi) - np.pi)  # wrap(heading - pi)


# A waypoint: (step, xyz (3,), quat (4,), gripper) of a mocap body. Plans start at its reset pose.
HANDOVER = 230  # step: the right arm holds the cube still at the meeting point from here on


def plan_transfer_cube(cube_xyz, left0, right0, yaw: float = 0.0) -> tuple[list, list]:
    """Right arm grasps the cube from above and carries it to the meeting point; the left arm
    waits beside it (its approach is planned at HANDOVER, see `plan_handover`). `yaw` (radians)
    turns the grasp about the vertical, to face the cube from the arm's base."""
    carry = _quat([0, 1, 0], PICK_PITCH, right0[3:])
    pick = _turn_world(carry, [0, 0, 1], yaw)
    right = [(0, right0[:3], right0[3:], CLOSED),
             (90, cube_xyz + [0, 0, 0.08], pick, OPEN),
             (130, cube_xyz + [0, 0, GRASP_Z], pick, OPEN),
             (150, cube_xyz + [0, 0, GRASP_Z], pick, OPEN),
             (180, cube_xyz + [0, 0, GRASP_Z], pick, CLOSED),
             (210, MEET_CUBE + [0.05, 0, 0], carry, CLOSED),
             (HANDOVER, MEET_CUBE, carry, CLOSED),
             (HANDOVER + 80, MEET_CUBE, carry, CLOSED),
             (HANDOVER + 110, MEET_CUBE, carry, OPEN),
             (HANDOVER + 150, MEET_CUBE + [0.1, 0, 0], carry, OPEN),
             (HORIZON, MEET_CUBE + [0.1, 0, 0], carry, OPEN)]
    left = [(0, left0[:3], left0[3:], CLOSED),
            (100, MEET_CUBE + [-0.1, 0, 0], SIDE, OPEN),
            (HANDOVER, MEET_CUBE + [-0.1, 0, 0], SIDE, OPEN)]
    return left, right


def plan_handover(left: list, cube_xyz) -> list:
    """The left arm's plan from HANDOVER: to the cube where the right arm holds it, close, pull."""
    grasp = np.asarray(cube_xyz) + LEFT_REACH
    return left[:3] + [(HANDOVER + 50, grasp, SIDE, OPEN), (HANDOVER + 80, grasp, SIDE, CLOSED),
                       (HANDOVER + 150, grasp + [-0.1, 0, 0], SIDE, CLOSED),
                       (HORIZON, grasp + [-0.1, 0, 0], SIDE, CLOSED)]


ALIGN = 290  # step: both objects held apart at the meeting point; the peg is aimed from here on
PEG_GRASP_Z, SOCKET_GRASP_Z = -0.03, -0.01  # metres from the sampled (pre-settling) object pose
INSERTION_WELD_SOLIMP = (0.9, 0.95, 0.001)  # the mocap welds' impedance (gym-aloha's: .25 .25 .001)
ROLL_LIMIT = 0.5  # radians: the forearm roll's range in the insertion's end-effector run


def plan_insertion(peg_xyz, socket_xyz, left0, right0) -> tuple[list, list]:
    """Left arm grasps the socket, right arm the peg (both from above), both lift them to either
    side of the meeting point; from ALIGN `peg_servo.PegServo` aims the peg."""
    pick_left = _quat([0, 1, 0], 60, left0[3:])
    pick_right = _quat([0, 1, 0], -60, right0[3:])
    socket_grasp, peg_grasp = socket_xyz + [0, 0, SOCKET_GRASP_Z], peg_xyz + [0, 0, PEG_GRASP_Z]
    left = [(0, left0[:3], left0[3:], CLOSED),
            (120, socket_xyz + [0, 0, 0.08], pick_left, OPEN),
            (160, socket_grasp, pick_left, OPEN), (180, socket_grasp, pick_left, OPEN),
            (210, socket_grasp, pick_left, CLOSED),
            (270, MEET_PEG + [-0.1, 0, 0], pick_left, CLOSED),
            (HORIZON, MEET_PEG + [-0.1, 0, 0], pick_left, CLOSED)]
    right = [(0, right0[:3], right0[3:], CLOSED),
             (120, peg_xyz + [0, 0, 0.08], pick_right, OPEN),
             (160, peg_grasp, pick_right, OPEN), (180, peg_grasp, pick_right, OPEN),
             (210, peg_grasp, pick_right, CLOSED),
             (270, MEET_PEG + [0.1, 0, PEG_LIFT], pick_right, CLOSED),
             (ALIGN, MEET_PEG + [0.1, 0, PEG_LIFT], pick_right, CLOSED)]
    return left, right


def at_step(plan: list, t: int) -> np.ndarray:
    """The mocap command at step t: (8,) xyz, quat, gripper, linear between waypoints."""
    for (t0, p0, q0, g0), (t1, p1, q1, g1) in zip(plan, plan[1:]):
        if t0 <= t <= t1:
            f = (t - t0) / (t1 - t0)
            return np.concatenate([np.asarray(p0) + f * (np.asarray(p1) - p0),
                                   np.asarray(q0) + f * (np.asarray(q1) - q0), [g0 + f * (g1 - g0)]])
    _, p, q, g = plan[-1]
    return np.concatenate([p, q, [g]])


def _headless(task_cls):
    """The task class with observations that skip gym-aloha's three 480 x 640 renders, and with
    the object placed at `pose` on reset (gym-aloha's end-effector tasks sample it unseeded)."""

    class Headless(task_cls):
        def __init__(self, joints, pose):
            super().__init__()
            self._joints, self._pose = joints, pose

        def initialize_episode(self, physics):
            self.initialize_robots(physics)
            for i, joint in enumerate(self._joints):
                physics.named.data.qpos[joint] = self._pose[7 * i: 7 * i + 7]
            super(task_cls, self).initialize_episode(physics)  # the base task's, not the sampling one

        def get_observation(self, physics):
            obs = collections.OrderedDict(qpos=self.get_qpos(physics))
            obs["mocap"] = np.concatenate([physics.data.mocap_pos.ravel(), physics.data.mocap_quat.ravel()])
            obs["gripper_ctrl"] = physics.data.ctrl.copy()
            return obs

    return Headless


def _weld_mocap_poses(physics) -> tuple[np.ndarray, np.ndarray]:
    """Move both mocap bodies to where their welds hold the grippers as they are, and return those
    poses (7,) each: xyz, quat. MuJoCo 3 takes a weld's unset relative pose from the model's
    reference configuration (gripper frame 0.135 m behind the mocap, along the gripper), so the
    mocap poses gym-aloha writes on reset (the gripper frames' own) would pull both arms back."""
    import mujoco

    poses = []
    for i, (body, offset) in enumerate(zip(physics.model.eq_obj2id, physics.model.eq_data[:, 3:10])):
        relpos, relquat, inverse, quat = offset[:3], offset[3:7], np.zeros(4), np.zeros(4)
        mujoco.mju_negQuat(inverse, relquat)
        mujoco.mju_mulQuat(quat, physics.data.xquat[body], inverse)  # gripper = mocap * relquat
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, quat)
        pos = physics.data.xpos[body] - rot.reshape(3, 3) @ relpos  # gripper = mocap + R(mocap) relpos
        physics.data.mocap_pos[i], physics.data.mocap_quat[i] = pos, quat
        poses.append(np.concatenate([pos, quat]))
    return poses[0], poses[1]


def _hold_insertion_wrists(model) -> None:
    """Stiffen both mocap welds and narrow both forearm rolls in an end-effector model. With
    gym-aloha's soft welds the joints' friction leaves the grippers tens of degrees off their
    mocap's orientation while they move, and the right arm's forearm roll and wrist rotate wind
    up against each other (to about +-2 rad, the joint limit with a stiffer weld), tilting the peg."""
    model.eq_solimp[:, :3] = INSERTION_WELD_SOLIMP
    for side in ("left", "right"):
        model.jnt_range[model.name2id(f"vx300s_{side}/forearm_roll", "joint")] = (-ROLL_LIMIT, ROLL_LIMIT)


def _environment(xml: str, task) -> object:
    from dm_control import mujoco
    from dm_control.rl import control
    from gym_aloha.constants import ASSETS_DIR, DT

    physics = mujoco.Physics.from_xml_path(str(ASSETS_DIR / xml))
    return control.Environment(physics, task, float("inf"), control_timestep=DT, n_sub_steps=None,
                               flat_observation=False)


def joint_trajectory(task: AlohaTask, seed: int, horizon: int = HORIZON) -> tuple[np.ndarray, float]:
    """The expert's joint-space actions (horizon, 14) for `seed` (the end-effector run's joints,
    `corrected_for_tracking`), and the end-effector episode's max reward (4 = both tasks' max)."""
    from gym_aloha.constants import normalize_puppet_gripper_position
    from gym_aloha.tasks import sim_end_effector as ee

    pose = object_pose(task, seed)
    if task.name == "transfer_cube":
        env = _environment("bimanual_viperx_end_effector_transfer_cube.xml",
                           _headless(ee.TransferCubeEndEffectorTask)(task.object_joints, pose))
    else:
        env = _environment("bimanual_viperx_end_effector_insertion.xml",
                           _headless(ee.InsertionEndEffectorTask)(task.object_joints, pose))
    if task.name == "insertion":
        _hold_insertion_wrists(env.physics.model)
    env.reset()
    left0, right0 = _weld_mocap_poses(env.physics)
    if task.name == "transfer_cube":
        yaw = facing_yaw(env.physics.named.data.xpos["vx300s_right"][:2], pose[:2])
        left, right = plan_transfer_cube(pose[:3], left0, right0, yaw)
    else:
        left, right = plan_insertion(pose[:3], pose[7:10], left0, right0)
    actions, best, servo = np.zeros((horizon, 14)), 0.0, None
    for t in range(horizon):
        if task.name == "transfer_cube" and t == HANDOVER:
            left = plan_handover(left, env.physics.named.data.qpos[task.object_joints[0]][:3])
        command = np.concatenate([at_step(left, t), at_step(right, t)])
        if task.name == "insertion" and t >= ALIGN:
            servo = servo or PegServo(command[8:15])
            command[8:15] = servo.step(env.physics)
        step = env.step(command)
        best = max(best, float(step.reward))
        actions[t] = step.observation["qpos"]
        ctrl = step.observation["gripper_ctrl"]
        actions[t, 6] = normalize_puppet_gripper_position(ctrl[0])
        actions[t, 13] = normalize_puppet_gripper_position(ctrl[2])
    return corrected_for_tracking(task, seed, actions), best


ARM_JOINTS = [0, 1, 2, 3, 4, 5, 7, 8, 9, 10, 11, 12]  # the 14 values' arm joints (not grippers)


def _joint_env(task: AlohaTask, seed: int):
    """gym-aloha's joint-space task from the seed's object pose, observing only qpos (14,)."""
    from gym_aloha.tasks import sim

    cls = {"transfer_cube": sim.TransferCubeTask, "insertion": sim.InsertionTask}[task.name]

    class Headless(cls):
        def get_observation(self, physics):
            return collections.OrderedDict(qpos=self.get_qpos(physics))

    sim.BOX_POSE[0] = object_pose(task, seed)  # gym-aloha's own channel for the reset pose
    env = _environment(f"bimanual_viperx_{task.name}.xml", Headless())
    env.reset()
    return env


def corrected_for_tracking(task: AlohaTask, seed: int, recorded: np.ndarray) -> np.ndarray:
    """`recorded` (T, 14) with each arm target moved by what the joint-space task's position
    servos fell short of it in one replay (gravity sag and friction, a few hundredths of a rad), so
    that a replay of the result follows the end-effector run's joints."""
    env, reached = _joint_env(task, seed), np.zeros_like(recorded)
    for t, action in enumerate(recorded):
        reached[t] = env.step(action).observation["qpos"]
    actions = recorded.copy()
    actions[:, ARM_JOINTS] += recorded[:, ARM_JOINTS] - reached[:, ARM_JOINTS]
    return actions


def replay_max_reward(task: AlohaTask, seed: int, actions: np.ndarray) -> float:
    """Max reward of `actions` replayed in gym-aloha's joint-space task from the seed's object
    pose, without rendering (the physics of LeRobot's env, whose episode ends at reward 4)."""
    env, best = _joint_env(task, seed), 0.0
    for action in actions:
        best = max(best, float(env.step(action).reward))
        if best == env.task.max_reward:
            break
    return best


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="Measure the scripted ALOHA expert without rendering.")
    p.add_argument("--task", default="transfer_cube", help=f"one of {sorted(TASKS)}")
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    task = get_task(a.task)
    wins = 0
    for seed in range(a.seed, a.seed + a.episodes):
        actions, ee_best = joint_trajectory(task, seed)
        best = replay_max_reward(task, seed, actions)
        wins += best == 4
        print(f"seed {seed}: end-effector max reward {ee_best:g}, joint replay max reward {best:g}", flush=True)
    print(f"{task.name}: {wins}/{a.episodes} joint replays reached the max reward 4")
    return 0


if __name__ == "__main__":
    sys.exit(main())
