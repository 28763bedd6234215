"""The paper's cleaning rules on data shaped like published datasets (appendix "Details of Data Cleaning")."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lerobot_vlact.data.mixture.cleaning import GripperFit, clean_episode, is_valid_task
from lerobot_vlact.embodiments import get_embodiment

DROID, LIBERO, AGILEX = get_embodiment("franka"), get_embodiment("franka_libero"), get_embodiment("agilex")


def droid_actions(steps=40, fps=15.0, seed=0):
    """DROID-like deltas in metres / radians per step (~0.1 m/s, ~0.3 rad/s), gripper 0..1 open 80%."""
    rng = np.random.default_rng(seed)
    actions = np.zeros((steps, 7))
    actions[:, :3] = rng.normal(0, 0.1 / fps, (steps, 3))
    actions[:, 3:6] = rng.normal(0, 0.3 / fps, (steps, 3))
    actions[:, 6] = np.where(np.arange(steps) >= int(0.8 * steps), 1.0, 0.0)  # closes for the last 20%
    return actions


def agilex_actions(steps=40, seed=0):
    """RoboTwin-like absolute joints (radians, the wrist roll near +-pi), grippers 1 open .. 0 closed."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, steps)[:, None]
    joints = 0.5 * np.sin(2 * np.pi * t + rng.uniform(0, 6, (1, 12))) + rng.uniform(-1, 1, (1, 12))
    joints[:, [5, 11]] = np.pi - 0.05 + 0.1 * t  # wrist rolls cross +pi
    actions = np.zeros((steps, 14))
    actions[:, 0:6], actions[:, 7:13] = joints[:, :6], joints[:, 6:]
    actions[:, 6] = np.where(t[:, 0] > 0.8, 0.0, 1.0)
    actions[:, 13] = np.where(t[:, 0] > 0.8, 0.0, 1.0)
    return actions


def test_invalid_task_names():
    assert [is_valid_task(t) for t in ("unknown_task", "N/A", " none ", "no action", "   ", "", "pick up the cup")] == [
        False, False, False, False, False, False, True]


def test_a_velocity_spike_loses_exactly_the_spiking_steps():
    actions = droid_actions(fps=15.0)
    actions[[5, 21], 1] = 0.6 / 15  # 0.6 m/s > 0.5
    actions[30, 4] = 1.2 / 15  # 1.2 rad/s > 1.0
    fit = GripperFit.fit(actions[:, 6], DROID.gripper_range)
    layout, valid, counts = clean_episode(actions, DROID, fps=15.0, chunk_size=8, gripper=fit)
    assert counts["steps_masked_eef_velocity"] == 3
    masked = np.flatnonzero(np.isnan(layout[:, 12]))
    assert masked.tolist() == [5, 21, 30]
    ok = 0
    np.testing.assert_allclose(layout[ok, 12:15], actions[ok, :3] * 15 / 0.5, rtol=1e-5)  # per second, / 0.5
    np.testing.assert_allclose(layout[ok, 15:18], actions[ok, 3:6] * 15 / 1.0, rtol=1e-5)
    assert np.isnan(layout[:, :12]).all() and np.isnan(layout[:, 19]).all()  # inactive slots
    assert counts["frames_discarded"] == 0 and valid.all()


def test_a_binary_gripper_open_80_percent_keeps_every_grasp():
    # LIBERO's gripper: -1 open for 80% of the steps, +1 closed for the rest (IQR = 0)
    actions = np.zeros((50, 7))
    actions[:, 6] = np.where(np.arange(50) >= 40, 1.0, -1.0)
    fit = GripperFit.fit(actions[:, 6], LIBERO.gripper_range)
    layout, valid, counts = clean_episode(actions, LIBERO, fps=20.0, chunk_size=10, gripper=fit)
    assert counts["steps_masked_gripper_outlier"] == 0 and valid.all()
    assert layout[:40, 18].tolist() == [0.0] * 40 and layout[40:, 18].tolist() == [1.0] * 10  # open 0, closed 1


def test_a_continuous_gripper_loses_exactly_its_far_outlier():
    # RoboTwin-style opening 1 (open) .. 0 (closed), continuous, one logging glitch
    rng = np.random.default_rng(1)
    actions = agilex_actions(60)
    actions[:, 6] = np.clip(np.where(np.arange(60) > 48, rng.uniform(0, 0.1, 60), rng.uniform(0.9, 1.0, 60)), 0, 1)
    actions[17, 6] = 250.0
    fit = GripperFit.fit(actions[:, [6, 13]].reshape(-1), AGILEX.gripper_range)
    layout, _, counts = clean_episode(actions, AGILEX, fps=50.0, chunk_size=10, gripper=fit)
    assert counts["steps_masked_gripper_outlier"] == 1 and np.isnan(layout[17]).all()
    grippers = layout[~np.isnan(layout[:, 18])][:, [18, 19]]
    assert grippers.min() == pytest.approx(0.0, abs=1e-6) and grippers.max() == pytest.approx(1.0, abs=1e-6)
    assert fit.open_value > fit.closed_value  # orientation kept: 1 open -> layout 0


def test_joint_range_rule_and_wrapping():
    actions = agilex_actions(20)
    actions[1, 0], actions[5, 8], actions[6, 2] = 7.0, -6.5, 6.4  # outside [-2pi, 2pi]
    fit = GripperFit.fit(actions[:, [6, 13]].reshape(-1), AGILEX.gripper_range)
    layout, _, counts = clean_episode(actions, AGILEX, fps=50.0, chunk_size=4, gripper=fit)
    assert counts["steps_masked_joint_range"] == 3 and np.isnan(layout[[1, 5, 6]]).all()
    inside = ~np.isnan(layout[:, 5])
    expected = np.remainder(actions[inside, 5] + math.pi, 2 * math.pi) - math.pi
    np.testing.assert_allclose(layout[inside, 5], expected, atol=1e-6)  # wrist roll wrapped past +pi
    assert (layout[inside, 5] < 0).any() and np.nanmax(np.abs(layout[:, :12])) <= math.pi


def test_frames_with_joints_outside_pi_are_counted_and_kept_on_the_circle():
    so100 = get_embodiment(str(__import__("pathlib").Path(__file__).resolve().parents[1] / "configs/embodiments/so100_joints.yaml"))
    actions = np.zeros((6, 6))
    actions[:, :5] = 10.0
    actions[:, 0] = [170.0, 179.0, 181.5, 184.5, 400.0, -190.0]  # degrees; 400 is past 2pi
    actions[:, 5] = 100.0
    layout, valid, counts = clean_episode(actions, so100, fps=30.0, chunk_size=2, gripper=None)
    assert counts["frames_with_joints_outside_pi"] == 4  # 181.5, 184.5, 400, -190
    assert counts["steps_masked_joint_range"] == 1 and np.isnan(layout[4]).all()  # the paper's rule, unchanged
    np.testing.assert_allclose(layout[[2, 3, 5], 0], np.radians([-178.5, -175.5, 170.0]), rtol=1e-6)
    assert valid.all()


def test_joints_in_degrees_are_converted_by_their_units(tmp_path):
    so100 = get_embodiment(str(__import__("pathlib").Path(__file__).resolve().parents[1] / "configs/embodiments/so100_joints.yaml"))
    actions = np.zeros((10, 6))
    actions[:, :5] = 170.0  # degrees: inside [-2pi, 2pi] once converted
    actions[:, 5] = 100.0
    fit = GripperFit.fit(actions[:, 5], so100.gripper_range)
    layout, valid, counts = clean_episode(actions, so100, fps=30.0, chunk_size=4, gripper=fit)
    assert counts["steps_masked_joint_range"] == 0 and valid.all()
    np.testing.assert_allclose(layout[0, :5], math.radians(170), rtol=1e-6)


def test_chunks_with_more_than_half_masked_steps_are_discarded():
    actions = droid_actions(steps=10, fps=10.0)
    actions[[3, 4, 5], 0] = 0.2  # 2 m/s: three masked steps in a row
    _, valid, counts = clean_episode(actions, DROID, fps=10.0, chunk_size=4, gripper=None)
    # chunks of 4 from t: t=2 -> {3,4,5} of {2..5} = 3/4, t=3 -> 3/4, t=4 -> 2/4 (kept), t=5 -> 1/4
    assert valid.tolist() == [True, True, False, False, True, True, True, True, True, True]
    assert counts["frames_discarded"] == 2 and counts["frames_discarded_eef_velocity"] == 2


def test_non_finite_native_values_mask_their_step():
    actions = droid_actions(steps=12)
    actions[4, 2] = np.nan
    layout, _, counts = clean_episode(actions, DROID, fps=15.0, chunk_size=4, gripper=None)
    assert counts["steps_masked_nonfinite"] == 1 and np.isnan(layout[4]).all() and not np.isnan(layout[3, 12:19]).any()
