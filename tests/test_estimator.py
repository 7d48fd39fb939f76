"""The MPC's Kalman filter: the textbook equations, the steady-state gain, the noise estimate."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.linalg import solve_discrete_are

import cable_env
import cable_env.vector_env
from baselines import make_policy
from baselines.estimator import KalmanFilter
from cable_env.scenarios import get_scenario

DT = 0.01


def textbook_kf(ys, accels, r, accel_std, dt=DT):
    """One axis of the filter written out: x⁻ = F x + g a, P⁻ = F P Fᵀ + Q, K = P⁻(P⁻+R)⁻¹."""
    f = np.array([[1.0, dt], [0.0, 1.0]])
    g = np.array([0.5 * dt * dt, dt])
    q, rm = accel_std**2 * np.outer(g, g), np.diag(r)
    x, p = ys[0].copy(), rm.copy()
    out = [x.copy()]
    for y, a in zip(ys[1:], accels[:-1], strict=True):
        x, p = f @ x + g * a, f @ p @ f.T + q
        k = p @ np.linalg.inv(p + rm)
        x, p = x + k @ (y - x), (np.eye(2) - k) @ p
        out.append(x.copy())
    return np.array(out), k


def test_filter_equals_the_textbook_equations_and_the_dare_gain():
    rng = np.random.default_rng(0)
    steps, r, sigma = 600, (1e-6, 4e-4), 0.7
    accels = rng.standard_normal((steps, 1, 3))
    ys = rng.standard_normal((steps, 1, 3, 2)) * 0.01
    kf = KalmanFilter(DT, accel_std=sigma, measurement_var=r)
    kf.reset(1)
    est = []
    for k in range(steps):
        q, v = kf.correct(ys[k, :, :, 0], ys[k, :, :, 1])
        est.append(np.stack([q, v], axis=-1))
        kf.predict(accels[k])
    est = np.array(est)[:, 0]  # (steps, 3, 2)
    for axis in range(3):
        ref, gain = textbook_kf(ys[:, 0, axis], accels[:, 0, axis], r, sigma)
        np.testing.assert_allclose(est[:, axis], ref, rtol=1e-9, atol=1e-12)
    # the gain has converged to the steady state of the Riccati equation
    f = np.array([[1.0, DT], [0.0, 1.0]])
    g = np.array([0.5 * DT * DT, DT])
    p_prior = solve_discrete_are(f.T, np.eye(2), sigma**2 * np.outer(g, g), np.diag(r))
    np.testing.assert_allclose(gain, p_prior @ np.linalg.inv(p_prior + np.diag(r)), rtol=1e-6)


def test_static_payload_estimate_converges_and_the_noise_is_estimated():
    """At rest (a = 0) with white noise of known std, R̂ → the true variance and the
    estimate's error is far below the measurement's."""
    rng = np.random.default_rng(2)
    n, steps, std = 4, 3000, (2e-3, 2e-2)
    truth = np.array([9.0, 5.0, 4.0])
    kf = KalmanFilter(DT, accel_std=0.2, forgetting=0.01)
    kf.reset(n)
    errors = []
    for _ in range(steps):
        q = truth + std[0] * rng.standard_normal((n, 3))
        v = std[1] * rng.standard_normal((n, 3))
        q_hat, v_hat = kf.correct(q, v)
        errors.append((q_hat - truth, v_hat))
        kf.predict(np.zeros((n, 3)))
    np.testing.assert_allclose(np.sqrt(kf.noise()), np.broadcast_to(std, (n, 2)), rtol=0.15)
    q_err, v_err = (np.array([e[i] for e in errors[500:]]) for i in range(2))
    assert np.sqrt(np.mean(q_err**2)) < 0.3 * std[0]
    assert np.sqrt(np.mean(v_err**2)) < 0.2 * std[1]


def test_clean_measurements_pass_through():
    """Without sensor noise R̂ stays tiny: the estimate is the measurement (to µm)."""
    kf = KalmanFilter(DT)
    kf.reset(1)
    q, v, a = np.zeros((1, 3)), np.full((1, 3), 0.3), np.array([[1.0, -2.0, 0.5]])
    for _ in range(300):
        q_hat, v_hat = kf.correct(q, v)
        np.testing.assert_allclose(q_hat, q, atol=1e-6)
        np.testing.assert_allclose(v_hat, v, atol=1e-5)
        kf.predict(a + 0.05)  # a model 0.05 m/s² off
        q, v = q + DT * v + 0.5 * DT * DT * a, v + DT * a


def test_bad_filter_settings_are_clear_errors():
    with pytest.raises(ValueError, match="accel_std"):
        KalmanFilter(DT, accel_std=0.0)
    with pytest.raises(ValueError, match="forgetting"):
        KalmanFilter(DT, forgetting=0.0)


def test_estimate_reduces_the_noise_of_the_velocity_fed_to_the_mpc():
    """On ``sensor-noise`` the velocity the MPC uses is far closer to the truth than the
    measured one; ``mpc-oracle`` reads the true state and has no filter."""
    spec = replace(get_scenario("sensor-noise"), duration=2.0)
    policy = make_policy("mpc", params=spec.nominal, dt=DT)
    assert make_policy("mpc-oracle", params=spec.nominal, dt=DT).kalman is None
    envs = cable_env.vector_env.CableRobotVectorEnv(2, scenario=spec)
    obs, info = envs.reset(seed=[0, 1])
    policy.reset(2)
    raw, fed = [], []
    for k in range(spec.steps):
        action = policy.predict(obs, episode_start=np.full(2, k == 0))
        if k >= 50:  # after the noise estimate has settled
            measured = cable_env.decode_observation(obs)["velocity"]
            raw.append(measured - info["qd"])
            fed.append(policy.last_state[1] - info["qd"])
        obs, _, _, _, info = envs.step(action)
    rms = lambda e: float(np.sqrt(np.mean(np.square(e))))  # noqa: E731
    assert rms(fed) < 0.7 * rms(raw)  # 0.59 × with the default σ_a = 1.25 m/s²
