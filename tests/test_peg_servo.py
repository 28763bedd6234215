"""PegServo, the insertion expert's closed-loop peg aim, on hand-placed peg and socket poses."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from lerobot_vlact.demo.peg_servo import PegServo

LEVEL = np.eye(3).ravel()  # an object lying along the world x axis


def physics(peg_xyz, socket_xyz=(0.0, 0.5, 0.15), peg_rot=LEVEL):
    """The slice of dm_control's physics PegServo reads: named xpos / xmat of peg and socket."""
    data = SimpleNamespace(xpos={"peg": np.array(peg_xyz, float), "socket": np.array(socket_xyz, float)},
                           xmat={"peg": np.asarray(peg_rot, float), "socket": LEVEL})
    return SimpleNamespace(named=SimpleNamespace(data=data))


MOCAP = np.array([0.2, 0.5, 0.2, 1.0, 0.0, 0.0, 0.0])


def test_a_peg_below_the_socket_axis_is_raised_a_tenth_of_the_way_and_not_pushed_in():
    servo = PegServo(MOCAP)
    command = servo.step(physics([0.14, 0.5, 0.14]))  # 1 cm below its aim point 0.14 m out
    np.testing.assert_allclose(command[:3], [0.2, 0.5, 0.201], atol=1e-9)  # 1 mm up, no turn
    np.testing.assert_allclose(command[3:], [1, 0, 0, 0], atol=1e-9)
    assert servo.aim == pytest.approx(0.14)  # 1 cm sideways: not in line, so no push yet


def test_a_peg_in_line_slides_its_aim_in_and_a_tilted_one_is_turned_at_most_one_degree():
    servo = PegServo(MOCAP)
    servo.step(physics([0.14, 0.5, 0.15]))
    assert servo.aim == pytest.approx(0.1385)  # in line: 1.5 mm further in per step
    tilted = np.array([[np.cos(0.5), 0, np.sin(0.5)], [0, 1, 0], [-np.sin(0.5), 0, np.cos(0.5)]])
    servo = PegServo(MOCAP)
    command = servo.step(physics([0.14, 0.5, 0.15], peg_rot=tilted.ravel()))  # pitched 28.6 degrees
    assert servo.aim == pytest.approx(0.14)  # not square: no push
    assert np.degrees(2 * np.arccos(command[3])) == pytest.approx(1.0)  # 10% of 28.6 capped at 1


def test_pressed_against_the_pin_the_mocap_goes_at_most_2_cm_past_the_first_touch():
    servo = PegServo(MOCAP)
    for _ in range(200):  # the peg stays at the pin (0.1 m from the socket centre) whatever the mocap does
        command = servo.step(physics([0.1, 0.5, 0.15]))
    # first step: aim 0.14 m out, the peg 4 cm short of it, so the mocap backs off 4 mm, then touches
    np.testing.assert_allclose(servo.touch, [0.204, 0.5, 0.2], atol=1e-9)
    assert servo.aim == pytest.approx(0.085)  # in line all along: slid in to FINAL
    assert command[0] == pytest.approx(0.184)  # pushed toward -x (into the socket), stopped 2 cm past
