"""The disturbance observer (:mod:`baselines.observer`): its start, restart, step response
and bandwidth."""

from __future__ import annotations

import math

import numpy as np
import pytest
from formulas import OFF_CENTRE, PULLEYS, hand_cable_force

import cable_env  # noqa: F401  (registers CableRobot-v0)
from baselines.observer import DisturbanceObserver
from cable_env.sim.params import PlantParams

P = PlantParams()


# ----------------------------------------------------------- the observer's start
def test_observer_initial_estimate_is_the_model_residual_at_the_start():
    """d̂₀ = m q̈_d(0) + m g e_z − W(q₀) T₀ (docs/design.md §6), at off-centre poses."""
    obs = DisturbanceObserver(P, 0.01)
    q = np.array(OFF_CENTRE)
    rng = np.random.default_rng(3)
    tensions = rng.uniform(10.0, 80.0, size=(len(q), 4))
    acc = rng.normal(scale=0.7, size=(len(q), 3))
    d0 = obs.initial_estimate(q, tensions, acc)
    for i in range(len(q)):
        expected = P.mass * acc[i] + [0.0, 0.0, P.mass * P.gravity]
        expected -= hand_cable_force(q[i], tensions[i])
        np.testing.assert_allclose(d0[i], expected, atol=1e-10)


def test_observer_restart_starts_the_masked_robots_from_the_given_estimate():
    obs = DisturbanceObserver(P, 0.01, bandwidth=12.0)
    obs.reset(3)
    velocity = np.array([[0.3, -0.1, 0.2], [0.0, 0.5, -0.4], [1.0, 0.0, 0.0]])
    d0 = np.array([[4.0, -2.0, 1.0], [0.5, 0.5, -3.0], [9.0, 9.0, 9.0]])
    obs.restart(np.array([True, True, False]), velocity, d0)
    est = obs.estimate(velocity)
    np.testing.assert_allclose(est[:2], d0[:2], atol=1e-12)
    # The unmasked robot keeps its state (z = 0): d̂ = c' m q̇ with c' = (1 − e^(−c dt))/dt.
    c_prime = (1.0 - math.exp(-12.0 * 0.01)) / 0.01
    np.testing.assert_allclose(est[2], c_prime * P.mass * velocity[2], atol=1e-12)
    obs.restart(np.array([False, False, True]), velocity)  # no estimate: from d̂ = 0
    np.testing.assert_allclose(obs.estimate(velocity)[2], 0.0, atol=1e-12)


@pytest.mark.parametrize("bandwidth", [40.0, 100.0, 250.0])
def test_observer_step_response_is_exact_at_high_bandwidth(bandwidth):
    """d̂_k = d (1 − e^(−c k dt)) for a held d, also where e^(−c dt) < 1/2 (c dt > ln 2)."""
    obs = DisturbanceObserver(P, 0.01, bandwidth=bandwidth)
    q, v = np.array([[7.0, 8.0, 6.0]]), np.zeros((1, 3))
    d = np.array([5.0, -3.0, 2.0])
    w = (PULLEYS - q[0]).T / np.linalg.norm(PULLEYS - q[0], axis=1)
    tensions = np.linalg.lstsq(w, np.array([0.0, 0.0, P.mass * P.gravity]) - d, rcond=None)[0]
    obs.reset(1)
    obs.restart(np.array([True]), v)
    for k in range(12):
        np.testing.assert_allclose(
            obs.estimate(v)[0], d * (1.0 - math.exp(-bandwidth * 0.01 * k)), atol=1e-9
        )
        obs.update(q, v, tensions[None])


@pytest.mark.parametrize("bandwidth", [0.0, -1.0, -0.5, math.inf, math.nan])
def test_observer_rejects_a_bandwidth_that_is_not_positive(bandwidth):
    with pytest.raises(ValueError, match="bandwidth"):
        DisturbanceObserver(P, 0.01, bandwidth=bandwidth)


def test_observer_accepts_a_slow_bandwidth():
    assert DisturbanceObserver(P, 0.01, bandwidth=0.5).decay == pytest.approx(math.exp(-0.005))


@pytest.mark.parametrize("bandwidth", [15.0, 100.0])
def test_observer_is_unbiased_on_an_accelerating_payload_at_any_bandwidth(bandwidth):
    """m q̈ = τ + d − G with q̈ constant: d̂_k = d (1 − e^(−c k dt)), no bias from q̈.

    The velocity term c' m q̇ must use c' = (1 − e^(−c dt))/dt exactly; at low c dt other
    gains differ from it by little, so the check also runs where c dt > ln 2.
    """
    obs = DisturbanceObserver(P, 0.01, bandwidth=bandwidth)
    q = np.array([[7.0, 8.0, 6.0]])
    acc, d = np.array([0.8, -0.5, 0.3]), np.array([4.0, 6.0, -2.0])
    force = P.mass * acc + np.array([0.0, 0.0, P.mass * P.gravity]) - d  # τ = W T
    w = (PULLEYS - q[0]).T / np.linalg.norm(PULLEYS - q[0], axis=1)
    tensions = np.linalg.lstsq(w, force, rcond=None)[0][None]
    v = np.array([[0.2, 0.1, -0.3]])
    obs.reset(1)
    obs.restart(np.array([True]), v)
    for k in range(15):
        expected = d * (1.0 - math.exp(-bandwidth * 0.01 * k))
        np.testing.assert_allclose(obs.estimate(v)[0], expected, atol=1e-9)
        obs.update(q, v, tensions)
        v = v + 0.01 * acc


def test_observer_default_bandwidth_is_the_designs():
    assert DisturbanceObserver(P, 0.01).bandwidth == 15.0  # c, rad/s (docs/design.md §5)
