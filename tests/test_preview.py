"""The wind preview and the reference wrench against closed-form answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cable_env.preview import reference_wrench, wind_series
from cable_env.scenarios import Scenario
from cable_env.sim.params import PlantParams
from cable_env.sim.trajectories import Circle, Hover
from cable_env.sim.wind import Gust, WindSpec


def test_steady_wind_is_constant_along_its_heading():
    heading = 30.0
    s = Scenario(name="steady", duration=1.0, wind=WindSpec(base=4.0, heading_deg=heading))
    winds, drawn = wind_series(s, [0, 7])
    assert winds.shape == (2, 101, 3) and drawn == (s, s)
    psi = math.radians(heading)
    expected = [4.0 * math.cos(psi), 4.0 * math.sin(psi), 0.0]
    np.testing.assert_allclose(winds, np.broadcast_to(expected, winds.shape), atol=1e-14)


def test_gust_is_sampled_at_the_control_steps():
    gust = Gust(start=0.2, period=0.5, amplitude=6.0)
    s = Scenario(name="gust", duration=1.0, wind=WindSpec(base=1.0, gusts=(gust,)))
    winds, _ = wind_series(s, [3])
    t = 0.01 * np.arange(101)
    inside = (t >= 0.2) & (t <= 0.7)
    expected = 1.0 + np.where(inside, 3.0 * (1 - np.cos(2 * np.pi * (t - 0.2) / 0.5)), 0.0)
    np.testing.assert_allclose(winds[0, :, 0], expected, atol=1e-12)
    np.testing.assert_allclose(winds[0, :, 1:], 0.0, atol=1e-15)


def test_reference_wrench_of_a_hover_in_still_air_is_the_weight():
    s = Scenario(name="still", trajectory=Hover(centre=(8.0, 5.0, 4.0)))
    q, f = reference_wrench(s, np.array([0.0, 1.0]), np.zeros((2, 3)))
    np.testing.assert_allclose(q, [[8.0, 5.0, 4.0]] * 2)
    np.testing.assert_allclose(f, [[0.0, 0.0, 49.0]] * 2)


def test_reference_wrench_on_a_circle_with_wind_damping_and_extra_force():
    plant = PlantParams(mass=2.0, damping=0.5, extra_force=(1.0, -2.0, 3.0))
    circle = Circle(radius=2.0, omega=0.5)
    s = Scenario(name="c", trajectory=circle, plant=plant)
    t = np.array([0.0, 1.3])
    wind = np.array([[5.0, 0.0, 0.0], [0.0, -3.0, 1.0]])
    q, f = reference_wrench(s, t, wind)
    q_ref, qd_ref, qdd_ref = circle(t)
    np.testing.assert_array_equal(q, q_ref)
    for i in range(2):
        rel = wind[i] - qd_ref[i]
        drag = 0.5 * 1.25 * 1.2 * 0.5 * np.linalg.norm(rel) * rel
        want = 2.0 * qdd_ref[i] + [0, 0, 2.0 * 9.8] - drag + 0.5 * qd_ref[i] - [1.0, -2.0, 3.0]
        np.testing.assert_allclose(f[i], want, rtol=1e-12)
    # Centripetal: the circle needs m r ω² toward its centre.
    assert np.linalg.norm(2.0 * qdd_ref[0]) == pytest.approx(2.0 * 2.0 * 0.25)


def test_bad_arguments_are_named():
    s = Scenario(name="x")
    with pytest.raises(ValueError, match="at least one seed"):
        wind_series(s, [])
    with pytest.raises(ValueError, match="non-negative integers"):
        wind_series(s, [1.5])
    with pytest.raises(ValueError, match="wind must have shape"):
        reference_wrench(s, np.zeros(3), np.zeros((2, 3)))
