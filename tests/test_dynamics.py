"""Physics against analytic answers and against scipy's solve_ivp."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from cable_env.sim import dynamics, geometry
from cable_env.sim.allocation import static_tensions
from cable_env.sim.params import PlantParams

P = PlantParams()


def reference_rhs(params: PlantParams, tension_cmd, wind_fn):
    """§1 written out independently: state (q, q̇, T) with the first-order winch lag."""
    b = params.pulleys
    drag = 0.5 * params.air_density * params.drag_coefficient * params.area

    def rhs(t, y):
        q, v, tension = y[:3], y[3:6], y[6:10]
        d = b - q
        u = d / np.linalg.norm(d, axis=1, keepdims=True)
        v_rel = wind_fn(t) - v
        force = u.T @ tension + drag * np.linalg.norm(v_rel) * v_rel
        acc = force / params.mass - np.array([0.0, 0.0, params.gravity])
        if params.actuator_tau > 0:
            tdot = (tension_cmd - tension) / params.actuator_tau
        else:
            tdot = np.zeros(4)
        return np.concatenate([v, acc, tdot])

    return rhs


def solve_reference(params, q0, qd0, t0_tension, tension_cmd, wind_fn, duration):
    y0 = np.concatenate([q0, qd0, t0_tension if params.actuator_tau > 0 else tension_cmd])
    sol = solve_ivp(
        reference_rhs(params, tension_cmd, wind_fn),
        (0.0, duration),
        y0,
        method="DOP853",
        rtol=1e-10,
        atol=1e-12,
        max_step=0.01,
    )
    return sol.y[:3, -1], sol.y[3:6, -1]


def gusty_wind(t: float) -> np.ndarray:
    """A smooth-ish wind with a gust and a random-like component, along 30 degrees."""
    v = 5.0 + 1.2 * np.cos(2.0 * t + 0.4)
    if 0.5 <= t <= 1.5:
        v += 3.0 * (1 - np.cos(2 * np.pi * (t - 0.5) / 1.0))
    psi = np.radians(30.0)
    return v * np.array([np.cos(psi), np.sin(psi), 0.0])


@pytest.mark.parametrize("tau", [0.0, 0.05])
def test_rk4_matches_solve_ivp_after_two_seconds(tau):
    params = PlantParams(actuator_tau=tau)
    q0, qd0 = np.array([9.0, 5.0, 4.5]), np.array([0.3, -0.2, 0.1])
    t_start = np.array([30.0, 28.0, 33.0, 31.0])
    cmd = np.array([35.0, 25.0, 40.0, 20.0])
    steps = 200
    q, qd, tension = q0[None], qd0[None], t_start[None]
    h = params.h
    for k in range(steps):
        t0 = k * params.dt
        samples = np.array([gusty_wind(t0 + i * h / 2) for i in range(2 * params.substeps + 1)])
        q, qd, tension = dynamics.integrate_control_step(q, qd, tension, cmd, samples, params)
    q_ref, qd_ref = solve_reference(params, q0, qd0, t_start, cmd, gusty_wind, steps * params.dt)
    assert np.abs(q[0] - q_ref).max() < 1e-6
    assert np.abs(qd[0] - qd_ref).max() < 1e-5
    # The motion is not trivial: the payload moved by decimetres.
    assert np.linalg.norm(q[0] - q0) > 0.1


def test_env_matches_solve_ivp_done_when(write_toml):
    """The issue's acceptance check, through the public API only."""
    path = write_toml(
        'name = "still-air"\nduration = 5.0\ntrajectory = "hover"\n'
        "[trajectory_params]\ncentre = [10.0, 6.0, 5.0]\n"
        "[wind]\nbase = 0.0\n[plant]\nactuator_tau = 0.0\n"
    )
    env = gym.make("CableRobot-v0", scenario=str(path))
    env.reset(seed=0, options={"q0": [10, 6, 5], "qd0": [0, 0, 0]})
    action = np.array([-0.76, -0.80, -0.77, -0.79], dtype=np.float32)
    for _ in range(200):
        _, _, terminated, truncated, info = env.step(action)
        assert not (terminated or truncated)
    params = env.unwrapped.params
    cmd = params.tension_min + (action.astype(float) + 1) / 2 * (
        params.tension_max - params.tension_min
    )
    np.testing.assert_allclose(info["tensions"], cmd)
    q_ref, _ = solve_reference(
        PlantParams(actuator_tau=0.0),
        np.array([10.0, 6, 5]),
        np.zeros(3),
        cmd,
        cmd,
        lambda t: np.zeros(3),
        2.0,
    )
    assert np.abs(info["q"] - q_ref).max() < 1e-6
    assert np.linalg.norm(info["q"] - [10, 6, 5]) > 0.05


def test_env_with_paper_wind_matches_solve_ivp():
    """Whole env step (wind field, drag on airspeed, winch lag) against an independent ODE."""
    env = gym.make("CableRobot-v0", scenario="paper")
    env.reset(seed=3)
    sim = env.unwrapped._sim
    from cable_env.sim import layout as L

    amp, phase = sim.wind[0, L.W_RAND_AMP], sim.wind[0, L.W_RAND_PHASE]

    def paper_wind(t):
        v = 5.0 + amp * np.cos(2.0 * t + phase)
        if 4.0 <= t <= 7.0:
            v += 3.0 * (1 - np.cos(2 * np.pi * (t - 4.0) / 3.0))
        if 10.0 <= t <= 13.0:
            v += 4.0 * (t - 10.0) / 3.0
        elif 13.0 < t <= 16.0:
            v += 4.0
        return np.array([v, 0.0, 0.0])

    _, info0 = env.reset(seed=3)
    q0, qd0, t0 = info0["q"].copy(), info0["qd"].copy(), info0["tensions"].copy()
    action = np.array([0.1, 0.0, -0.1, 0.05], dtype=np.float32)
    for k in range(200):
        _, _, _, _, info = env.step(action)
        np.testing.assert_allclose(info["wind_velocity"], paper_wind((k + 1) * 0.01), atol=1e-12)
    p = env.unwrapped.params
    cmd = p.tension_min + (action.astype(float) + 1) / 2 * (p.tension_max - p.tension_min)
    q_ref, qd_ref = solve_reference(p, q0, qd0, t0, cmd, paper_wind, 2.0)
    assert np.abs(info["q"] - q_ref).max() < 1e-6
    assert np.abs(info["qd"] - qd_ref).max() < 1e-5


@pytest.mark.parametrize(
    "q", [[10.0, 6.0, 5.0], [4.0, 3.0, 2.0], [16.0, 9.0, 7.5], [2.0, 10.0, 4.0], [12.0, 1.5, 8.0]]
)
def test_static_equilibrium_tensions(q):
    alloc = static_tensions(np.array(q), P)
    assert alloc.feasible[0]
    tension = alloc.tensions[0]
    assert (tension >= P.tension_min).all() and (tension <= P.tension_max).all()
    acc = dynamics.accelerations(np.array(q), np.zeros(3), tension, np.zeros(3), P)
    np.testing.assert_allclose(acc, 0.0, atol=1e-10)


def test_symmetric_pose_has_equal_analytic_tensions():
    # At the frame centre every cable has the same elevation: 4 T sin(theta) = m g.
    q = np.array([10.0, 6.0, 5.0])
    length = np.sqrt(10.0**2 + 6.0**2 + 5.0**2)
    expected = P.mass * P.gravity / (4 * 5.0 / length)
    tension = static_tensions(q, P).tensions[0]
    np.testing.assert_allclose(tension, expected, rtol=1e-12)


def test_equal_tensions_accelerate_vertically_as_predicted():
    q = np.array([10.0, 6.0, 5.0])
    length = np.sqrt(136.0 + 25.0)
    tension = np.full(4, 50.0)
    acc = dynamics.accelerations(q, np.zeros(3), tension, np.zeros(3), P)[0]
    np.testing.assert_allclose(
        acc, [0.0, 0.0, 4 * 50.0 * 5.0 / length / P.mass - P.gravity], atol=1e-12
    )


def test_wind_force_at_rest_is_the_papers_pressure_times_area():
    # Paper eq. 7: F = omega p A with p = rho V^2 / 2, for a payload at rest.
    v = 7.0
    force = dynamics.wind_force(np.zeros(3), np.array([v, 0.0, 0.0]), P)[0]
    np.testing.assert_allclose(force, [1.2 * 0.5 * 1.25 * v**2 * 0.5, 0.0, 0.0])
    # Relative airspeed: a payload moving with the wind feels nothing.
    assert np.allclose(dynamics.wind_force(np.array([v, 0, 0]), np.array([v, 0, 0]), P), 0)


def test_jacobian_is_minus_structure_transpose_and_gives_length_rates():
    rng = np.random.default_rng(0)
    q = rng.uniform([2, 2, 1], [18, 10, 8], size=(20, 3))
    qd = rng.normal(size=(20, 3))
    w = geometry.structure_matrix(q, P)
    np.testing.assert_allclose(geometry.jacobian(q, P), -np.swapaxes(w, 1, 2))
    eps = 1e-6
    fd = (geometry.cable_lengths(q + eps * qd, P) - geometry.cable_lengths(q - eps * qd, P)) / (
        2 * eps
    )
    np.testing.assert_allclose(geometry.cable_length_rates(q, qd, P), fd, atol=1e-7)
    h = geometry.null_vector(w)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", w, h), 0.0, atol=1e-12)


def test_winch_lag_is_exact_first_order():
    # A held command: T(t) = T_cmd + (T0 - T_cmd) exp(-t / tau), exactly, at the step ends.
    params = PlantParams(actuator_tau=0.05)
    t0, cmd = np.full(4, 20.0), np.full(4, 120.0)
    q, qd, tension = np.array([[10.0, 6, 5]]), np.zeros((1, 3)), t0[None]
    wind = np.zeros((2 * params.substeps + 1, 3))
    for k in range(1, 6):
        q, qd, tension = dynamics.integrate_control_step(q, qd, tension, cmd, wind, params)
        expected = cmd + (t0 - cmd) * np.exp(-k * params.dt / params.actuator_tau)
        np.testing.assert_allclose(tension[0], expected, rtol=1e-13)


def test_accelerations_with_damping_and_extra_force_by_hand():
    """m q̈ = Σ T_k u_k + ½ρC_dA ‖w − q̇‖(w − q̇) − c q̇ + F_ext − m g e_z, every component."""
    plant = PlantParams(mass=4.5, damping=3.0, extra_force=(1.5, -2.5, 4.0))
    rng = np.random.default_rng(7)
    n = 16
    q = rng.uniform([3.0, 2.0, 1.0], [17.0, 10.0, 8.0], size=(n, 3))
    qd = rng.normal(0.0, 1.5, size=(n, 3))
    tensions = rng.uniform(10.0, 80.0, size=(n, 4))
    wind = rng.normal(0.0, 6.0, size=(n, 3))
    drag = 0.5 * plant.air_density * plant.drag_coefficient * plant.area
    expected = np.empty((n, 3))
    for i in range(n):
        force = np.array(plant.extra_force) - plant.damping * qd[i]
        for k in range(4):
            d = plant.pulleys[k] - q[i]
            force += tensions[i, k] * d / np.linalg.norm(d)
        v_rel = wind[i] - qd[i]
        force += drag * np.linalg.norm(v_rel) * v_rel
        expected[i] = force / plant.mass - np.array([0.0, 0.0, plant.gravity])
    got = dynamics.accelerations(q, qd, tensions, wind, plant)
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-12)


def test_wind_samples_of_the_wrong_length_are_named():
    plant = PlantParams()
    count = 2 * plant.substeps + 1
    q, qd = np.array([[10.0, 6.0, 5.0]]), np.zeros((1, 3))
    t = np.full((1, 4), 30.0)
    with pytest.raises(ValueError, match=rf"\(N, {count}, 3\), got \(1, {count + 1}, 3\)"):
        dynamics.integrate_control_step(q, qd, t, t, np.zeros((1, count + 1, 3)), plant)


@pytest.mark.parametrize("substeps", [1, 3, 4])
def test_a_batch_wider_than_the_lanes_integrates_each_robot_alone_and_exactly(substeps):
    """Robots in different lanes and lane blocks do not see each other's state, and an odd
    or even number of RK4 substeps ends on the same state as solve_ivp."""
    from cable_env.sim import layout

    params = PlantParams(substeps=substeps, actuator_tau=0.05)
    n = layout.LANES + 5
    rng = np.random.default_rng(substeps)
    q = rng.uniform([6.0, 4.0, 3.0], [14.0, 8.0, 6.0], size=(n, 3))
    qd = rng.normal(0.0, 0.3, size=(n, 3))
    tension = rng.uniform(25.0, 35.0, size=(n, 4))
    cmd = rng.uniform(20.0, 40.0, size=(n, 4))
    wind = rng.normal(0.0, 4.0, size=(n, 3))
    samples = np.repeat(wind[:, None, :], 2 * substeps + 1, axis=1)  # steady per robot
    batch = dynamics.integrate_control_step(q, qd, tension, cmd, samples, params)
    for i in (0, 1, layout.LANES - 1, layout.LANES, n - 1):
        alone = dynamics.integrate_control_step(
            q[i : i + 1], qd[i : i + 1], tension[i : i + 1], cmd[i : i + 1], samples[i], params
        )
        for got, want in zip(batch, alone, strict=True):
            np.testing.assert_array_equal(got[i], want[0])
        y0 = np.concatenate([q[i], qd[i], tension[i]])
        sol = solve_ivp(
            reference_rhs(params, cmd[i], lambda t, w=wind[i]: w),
            (0.0, params.dt),
            y0,
            method="DOP853",
            rtol=1e-11,
            atol=1e-12,
        )
        # one control step of RK4 with h = dt/substeps: error well below 1e-7 m
        np.testing.assert_allclose(batch[0][i], sol.y[:3, -1], atol=1e-7)
        np.testing.assert_allclose(batch[1][i], sol.y[3:6, -1], atol=1e-6)
        np.testing.assert_allclose(batch[2][i], sol.y[6:10, -1], atol=1e-6)


def test_geometry_null_vector_of_one_and_of_many_structure_matrices():
    q = np.array([[9.0, 5.0, 4.5], [3.0, 10.0, 2.0], [17.0, 1.5, 8.0]])
    w = geometry.structure_matrix(q, P)  # (3, 3, 4)
    many = geometry.null_vector(w)
    for i in range(3):
        one = geometry.null_vector(w[i])  # a single (3, 4) matrix
        assert one.shape == (1, 4)
        np.testing.assert_allclose(one[0], many[i], atol=1e-15)
        np.testing.assert_allclose(w[i] @ one[0], 0.0, atol=1e-12)
        assert np.linalg.norm(one[0]) == pytest.approx(1.0)
        # the null space of a rank-3 W is one line: h is ± the SVD's last right vector
        svd = np.linalg.svd(w[i])[2][-1]
        assert abs(abs(svd @ one[0]) - 1.0) < 1e-12
