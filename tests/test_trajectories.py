"""Reference trajectories: analytic derivatives and the point-to-point task."""

from __future__ import annotations

import numpy as np
import pytest

from cable_env.sim.trajectories import TRAJECTORIES, PointToPoint, make_trajectory


@pytest.mark.parametrize("name", sorted(TRAJECTORIES))
def test_derivatives_match_finite_differences(name):
    traj = make_trajectory(name)
    t = np.linspace(0.05, 19.95, 397)
    eps = 1e-5
    q_p, qd_p, _ = traj(t + eps)
    q_m, qd_m, _ = traj(t - eps)
    _, qd, qdd = traj(t)
    np.testing.assert_allclose(qd, (q_p - q_m) / (2 * eps), atol=1e-6)
    np.testing.assert_allclose(qdd, (qd_p - qd_m) / (2 * eps), atol=1e-5)


def test_circle_is_the_paper_like_default():
    q, qd, qdd = make_trajectory("circle")(np.array([0.0, np.pi]))
    np.testing.assert_allclose(q[0], [13.0, 6.0, 5.0])
    np.testing.assert_allclose(np.linalg.norm(q[:, :2] - [10, 6], axis=1), 3.0)
    np.testing.assert_allclose(np.linalg.norm(qd, axis=1), 1.5)
    np.testing.assert_allclose(np.linalg.norm(qdd, axis=1), 0.75)


def test_point_to_point_visits_waypoints_at_rest():
    traj = PointToPoint()
    period = traj.move_time + traj.dwell_time
    for i, wp in enumerate(traj.waypoints):
        q, qd, qdd = traj(np.array([i * period + 0.5 * traj.dwell_time]))
        np.testing.assert_allclose(q[0], wp)
        np.testing.assert_allclose(qd[0], 0.0)
        np.testing.assert_allclose(qdd[0], 0.0)
    # Minimum jerk: half way through a move, half way there at peak speed 15/8 d/T.
    q, qd, _ = traj(np.array([traj.dwell_time + traj.move_time / 2]))
    d = np.subtract(traj.waypoints[1], traj.waypoints[0])
    np.testing.assert_allclose(q[0], np.add(traj.waypoints[0], d / 2))
    np.testing.assert_allclose(qd[0], 15 / 8 * d / traj.move_time)


def test_unknown_parameter_is_named():
    with pytest.raises(ValueError, match=r"circle\.radios"):
        make_trajectory("circle", {"radios": 2.0})
    with pytest.raises(ValueError, match="unknown trajectory"):
        make_trajectory("spiral")
