"""Desired-trajectory helpers against NumPy oracles."""

from __future__ import annotations

import numpy as np

from koopjax.control.references import blend_reference, duty_schedule, tracking_weights, waypoint_reference


def test_waypoints_interpolate_linearly_and_hold_after_the_end():
    times, values = [0.0, 1.0, 3.0], np.array([[0.0, 10.0], [2.0, 10.0], [2.0, -10.0]])
    got = np.asarray(waypoint_reference(times, values, 0.5, 10))
    t = 0.5 * np.arange(10)
    want = np.stack([np.interp(t, times, values[:, j]) for j in range(2)], axis=1)
    np.testing.assert_allclose(got, want, rtol=1e-6)
    np.testing.assert_allclose(got[-1], values[-1])


def test_duty_schedule_one_column_per_input():
    sched = np.asarray(duty_schedule([0.0, 2.0], np.array([[0.2, 0.3], [0.3, 0.3]]), 0.5, 6))
    assert sched.shape == (6, 2)
    np.testing.assert_allclose(sched[:, 0], [0.2, 0.225, 0.25, 0.275, 0.3, 0.3], rtol=1e-6)
    np.testing.assert_allclose(sched[:, 1], 0.3, rtol=1e-6)


def test_blend_is_a_smooth_step_between_poses():
    start, goal = np.array([0.0, -100.0]), np.array([10.0, -80.0])
    ref = np.asarray(blend_reference(start, goal, ramp_steps=4, steps=8, delay_steps=1))
    a = np.clip((np.arange(8) - 1) / 4, 0, 1)
    s = 3 * a**2 - 2 * a**3
    np.testing.assert_allclose(ref, start + s[:, None] * (goal - start), rtol=1e-6)
    assert np.all(np.diff(ref[:, 0]) >= 0)
    np.testing.assert_allclose(ref[0], start)
    np.testing.assert_allclose(ref[-1], goal)


def test_tracking_weights_select_coordinates():
    q = tracking_weights(9, (2, 5, 8), 0.01)
    np.testing.assert_array_equal(np.nonzero(q)[0], [2, 5, 8])
    np.testing.assert_allclose(q[[2, 5, 8]], 0.01)
