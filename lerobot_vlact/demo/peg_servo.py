"""Closed-loop aim of the held peg at the held socket, for the ALOHA insertion expert.

The peg leaves the table tilted in the right gripper's weld (tens of degrees while the arm moves),
so a push planned from the peg's and socket's positions alone misses the socket's mouth sideways.
`PegServo` moves the right mocap every step instead: it rotates the peg about its centre toward
the socket's orientation and moves it to a point on the socket's axis, `PRE_INSERT` out first;
once the peg is in line (`IN_LINE`, `SQUARE`) that point slides in to `FINAL`. Pressed against the
pin, the mocap goes at most `PRESS` past where it was at the first touch, so the joint replay
(which lags the mocap) still reaches the pin without the push twisting the peg out of the grasp.
"""

from __future__ import annotations

import numpy as np

GAIN = 0.1  # share of the remaining error the mocap moves by per step (50 Hz)
MAX_STEP = 0.005  # metres per step the mocap moves at most
MAX_TURN = np.deg2rad(1.0)  # radians per step the mocap turns at most
PRE_INSERT, FINAL = 0.14, 0.085  # metres, peg centre from socket centre along the socket's axis
SLIDE = 0.0015  # metres per step the aim point slides in while the peg is in line
IN_LINE, SQUARE = 0.004, np.deg2rad(4.0)  # metres sideways, radians: the peg counts as in line
PIN_TOUCH = 0.101  # metres: peg centre this close to the socket centre touches the pin (0.06 + 0.04)
PRESS = 0.02  # metres the mocap goes past its position at the first touch


def _rotation_vector(rot: np.ndarray) -> np.ndarray:
    """Axis * angle (3,) of a rotation matrix (3, 3)."""
    import mujoco

    quat, vel = np.zeros(4), np.zeros(3)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(rot).ravel())
    mujoco.mju_quat2Vel(vel, quat, 1.0)
    return vel


class PegServo:
    """The right mocap's command (7,) xyz, quat, updated from the peg's and socket's poses."""

    def __init__(self, mocap: np.ndarray):
        self.mocap = np.array(mocap[:7], dtype=np.float64)
        self.aim = PRE_INSERT
        self.touch = None  # the mocap's xyz at the peg's first touch of the pin

    def step(self, physics) -> np.ndarray:
        import mujoco

        d = physics.named.data
        peg, socket = d.xpos["peg"].copy(), d.xpos["socket"].copy()
        peg_rot, socket_rot = d.xmat["peg"].reshape(3, 3), d.xmat["socket"].reshape(3, 3)
        axis = socket_rot[:, 0]
        error = socket + self.aim * axis - peg
        turn = _rotation_vector(socket_rot @ peg_rot.T)  # world frame, peg -> socket orientation
        if np.abs((socket_rot.T @ error)[1:]).max() < IN_LINE and np.linalg.norm(turn) < SQUARE:
            self.aim = max(FINAL, self.aim - SLIDE)
        move = GAIN * error
        move *= min(1.0, MAX_STEP / (np.linalg.norm(move) + 1e-12))
        angle = min(GAIN * np.linalg.norm(turn), MAX_TURN)
        unit = turn / (np.linalg.norm(turn) + 1e-12)
        # turning about the peg's centre moves the mocap too
        self.mocap[:3] += move + np.cross(unit * angle, self.mocap[:3] - peg)
        dq, quat = np.zeros(4), np.zeros(4)
        mujoco.mju_axisAngle2Quat(dq, unit, angle)
        mujoco.mju_mulQuat(quat, dq, self.mocap[3:7])
        self.mocap[3:7] = quat / np.linalg.norm(quat)
        if self.touch is None and (socket_rot.T @ (peg - socket))[0] < PIN_TOUCH:
            self.touch = self.mocap[:3].copy()
        if self.touch is not None:
            past = (self.mocap[:3] - self.touch) @ -axis
            if past > PRESS:
                self.mocap[:3] += axis * (past - PRESS)
        return self.mocap.copy()
