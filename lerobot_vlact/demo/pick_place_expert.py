"""A scripted pick-and-place expert in LIBERO's delta end-effector action space.

LIBERO's actions are robosuite ``OSC_POSE`` commands in [-1, 1]: dims 0-2 world-frame translation,
3-5 rotation, 6 the gripper (-1 open, +1 closed). robosuite 1.4.0 scales them by ``output_max``
(0.05 m, 0.5 rad per control step); the eef then covers about a quarter of that (measured in
``libero_object`` at 20 Hz: 0.0125-0.013 m per step per unit translation command, 0.12 rad per step
per unit rotation command, after settling).

The expert moves the gripper through waypoints read from the simulator, over the object, down to
it, closed, up to a carrying height, over the place target, down, and opens. The translation
command is a proportional law whose norm is capped (``max_speed``, default 0.4) and whose change
per step is capped (``max_accel``), so motion ramps up and down smoothly; rotation stays 0. With
the cleaning rule's conversion (0.05 m per unit at 20 fps, i.e. 1 m/s per unit) every command stays
under its 0.5 m/s bound.
"""

from __future__ import annotations

import numpy as np

OPEN, CLOSED = -1.0, 1.0


class PickPlaceExpert:
    """Phase machine: approach, descend, close, lift, carry, release, retreat.

    ``act(eef, obj, place)`` takes world positions (metres) of the end effector, the object to pick
    (its body origin) and the place target (its body origin, or None: then it only lifts) and
    returns a float32 (7,) LIBERO action.
    """

    def __init__(self, max_speed: float = 0.4, max_accel: float = 0.04, kp: float = 12.0,
                 hover: float = 0.06, grasp_dz: float = 0.0, lift_dz: float = 0.1,
                 carry_z: float = 0.23, close_steps: int = 8, release_steps: int = 6,
                 noise: float = 0.0, rng: np.random.Generator | None = None):
        if not 0.0 < max_speed < 1.0 or max_accel <= 0.0:
            raise ValueError(f"need 0 < max_speed < 1 and max_accel > 0, got {max_speed}, {max_accel}")
        self.max_speed, self.max_accel, self.kp = max_speed, max_accel, kp
        self.hover, self.grasp_dz, self.lift_dz, self.carry_z = hover, grasp_dz, lift_dz, carry_z
        self.close_steps, self.release_steps = close_steps, release_steps
        self.noise, self.rng = noise, rng or np.random.default_rng(0)
        self.phase, self.t_phase = "approach", 0
        self.command = np.zeros(3)
        self.grasp_pos: np.ndarray | None = None
        self.release_pos: np.ndarray | None = None

    def _move(self, eef: np.ndarray, goal: np.ndarray) -> np.ndarray:
        want = self.kp * (goal - eef)
        if self.noise > 0:
            want = want + self.rng.normal(0.0, self.noise, 3)
        speed = np.linalg.norm(want)
        if speed > self.max_speed:
            want *= self.max_speed / speed
        change = want - self.command
        size = np.linalg.norm(change)
        if size > self.max_accel:
            change *= self.max_accel / size
        self.command = self.command + change
        return self.command

    def _next(self, phase: str) -> None:
        self.phase, self.t_phase = phase, 0

    def act(self, eef: np.ndarray, obj: np.ndarray, place: np.ndarray | None) -> np.ndarray:
        eef, obj = np.asarray(eef, dtype=np.float64), np.asarray(obj, dtype=np.float64)
        gripper, goal = OPEN, eef
        if self.phase == "approach":
            goal = obj + [0.0, 0.0, self.grasp_dz + self.hover]
            if np.linalg.norm((goal - eef)[:2]) < 0.01 and abs(goal[2] - eef[2]) < 0.02:
                self._next("descend")
        if self.phase == "descend":
            goal = obj + [0.0, 0.0, self.grasp_dz]
            if np.linalg.norm(goal - eef) < 0.008 or self.t_phase >= 40:
                self._next("close")
                self.grasp_pos = goal
        if self.phase == "close":
            gripper, goal = CLOSED, self.grasp_pos
            if self.t_phase >= self.close_steps:
                self._next("lift")
        if self.phase == "lift":
            gripper, goal = CLOSED, np.array([*self.grasp_pos[:2], self.carry_z])
            if eef[2] > self.grasp_pos[2] + self.lift_dz and place is not None:
                self._next("carry")
        if self.phase == "carry":
            gripper, goal = CLOSED, np.array([place[0], place[1], self.carry_z])
            if np.linalg.norm((goal - eef)[:2]) < 0.02 and eef[2] > self.carry_z - 0.03:
                self._next("release")
                self.release_pos = goal
        if self.phase == "release":
            goal = self.release_pos
            if self.t_phase >= self.release_steps:
                self._next("retreat")
        if self.phase == "retreat":
            goal = self.release_pos + [0.0, 0.0, self.hover]
        action = np.zeros(7, dtype=np.float32)
        action[:3] = self._move(eef, goal)
        action[6] = gripper
        self.t_phase += 1
        return action
