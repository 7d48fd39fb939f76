"""Checks at the seams between modules, each against an answer derived in the test.

The wind an episode actually sees (through ``gym.make`` and ``info``) against the
paper's formulas written out here; the compiled physics against ``solve_ivp`` through a
gust and the ramp; which cable is which; MSMC's mode logic on hand-made error sequences;
the sensor noise measured from observations; and the ranges of the train generator.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from scipy import stats
from scipy.integrate import solve_ivp

import cable_env  # noqa: F401  (registers CableRobot-v0)
from baselines import make_policy
from baselines.controllers import MSMC
from baselines.observer import DisturbanceObserver
from cable_env.scenarios import RandomGustScenarios
from cable_env.sim import dynamics, geometry
from cable_env.sim.allocation import static_tensions
from cable_env.sim.params import PlantParams

P = PlantParams()
A_FRAME, B_FRAME, H_PULLEY = 20.0, 12.0, 10.0  # m, DESIGN.md §1
# The pulleys as DESIGN.md §1 / paper Fig. 2 number them, written out independently.
PULLEYS = np.array(
    [
        [0.0, 0.0, H_PULLEY],
        [A_FRAME, 0.0, H_PULLEY],
        [A_FRAME, B_FRAME, H_PULLEY],
        [0.0, B_FRAME, H_PULLEY],
    ]
)
OFF_CENTRE = [
    [4.0, 3.0, 2.0],
    [16.0, 9.0, 7.5],
    [2.0, 10.0, 4.0],
    [12.0, 1.5, 8.0],
    [7.0, 8.0, 6.0],
]


# ------------------------------------------------------------ the paper's wind, eqs. 1-4
def gust(t: np.ndarray, t1: float, period: float, amplitude: float) -> np.ndarray:
    """Eq. 2: (V_gmax / 2)(1 − cos(2π (t − t1) / T_g)) on [t1, t1 + T_g]."""
    inside = (t >= t1) & (t <= t1 + period)
    return np.where(inside, 0.5 * amplitude * (1.0 - np.cos(2 * np.pi * (t - t1) / period)), 0.0)


def ramp(t: np.ndarray, r1: float, r2: float, r3: float, amplitude: float) -> np.ndarray:
    """Eq. 3: 0 at t_r1, linear to V_rmax at t_r2, held until t_r2 + t_r3, then 0."""
    rising = (t >= r1) & (t <= r2)
    held = (t > r2) & (t <= r2 + r3)
    return np.where(rising, amplitude * (t - r1) / (r2 - r1), np.where(held, amplitude, 0.0))


def eog(t: np.ndarray, start: float, period: float, v_gust: float) -> np.ndarray:
    """IEC 61400-1: −0.37 V_gust sin(3π τ/T)(1 − cos(2π τ/T)), τ = t − start on [0, T]."""
    tau = (t - start) / period
    inside = (tau >= 0) & (tau <= 1)
    shape = np.sin(3 * np.pi * tau) * (1 - np.cos(2 * np.pi * tau))
    return np.where(inside, -0.37 * v_gust * shape, 0.0)


def fit_random(t: np.ndarray, residual: np.ndarray, omega: float) -> tuple[float, float, float]:
    """Least-squares fit of residual = a cos ωt + b sin ωt: (amplitude, phase, worst misfit).

    Eq. 4 is V_nmax R cos(ωt + φ) = V_nmax R (cos φ cos ωt − sin φ sin ωt); the sign of R
    and φ mod π trade places, so the fit returns |V_nmax R| and φ mod π.
    """
    basis = np.column_stack([np.cos(omega * t), np.sin(omega * t)])
    (a, b), *_ = np.linalg.lstsq(basis, residual, rcond=None)
    misfit = float(np.abs(basis @ [a, b] - residual).max()) if len(t) > 2 else 0.0
    return float(np.hypot(a, b)), float(np.arctan2(-b, a) % np.pi), misfit


def run_episode(scenario, seed: int = 0):
    """A whole episode under MSMC; (t, wind velocity, V(t)) at every step, t = 0 included."""
    env = gym.make("CableRobot-v0", scenario=scenario)
    policy = make_policy("msmc", env)
    obs, info = env.reset(seed=seed)
    ts, wv, ws = [info["t"]], [info["wind_velocity"].copy()], [info["wind_speed"]]
    while True:
        obs, _, terminated, truncated, info = env.step(policy.predict(obs))
        ts.append(info["t"])
        wv.append(info["wind_velocity"].copy())
        ws.append(info["wind_speed"])
        assert not terminated, f"the episode failed at t = {info['t']} s"
        if truncated:
            break
    env.close()
    return np.array(ts), np.array(wv), np.array(ws)


def check_heading(t, wv, ws, heading_deg, rate_deg_s=0.0):
    psi = np.radians(heading_deg + rate_deg_s * t)
    expected = ws[:, None] * np.column_stack([np.cos(psi), np.sin(psi), np.zeros_like(t)])
    np.testing.assert_allclose(wv, expected, atol=1e-9)


@pytest.mark.parametrize("scenario,heading", [("paper", 0.0), ("crosswind", 90.0)])
def test_whole_episode_wind_is_the_papers_basic_gust_ramp_random(scenario, heading):
    t, wv, ws = run_episode(scenario, seed=3)
    assert t[-1] == pytest.approx(20.0) and len(t) == 2001
    deterministic = 5.0 + gust(t, 4.0, 3.0, 6.0) + ramp(t, 10.0, 13.0, 3.0, 4.0)
    amplitude, _, misfit = fit_random(t, ws - deterministic, 2.0)
    # Eq. 4's form, with one R and one φ for the whole episode: 1e-9 m/s over 20 s.
    assert misfit < 1e-9
    assert 0.0 < amplitude <= 1.0  # V_nmax |R| with R ~ U(−1, 1), V_nmax = 1 m/s
    # The gust's 6 m/s peak at 5.5 s and the ramp's 4 m/s plateau are in the data.
    assert ws[550] >= 11.0 - amplitude - 1e-9 and ws[1400] >= 9.0 - amplitude - 1e-9
    check_heading(t, wv, ws, heading)


def test_turning_wind_heading_follows_its_rate():
    t, wv, ws = run_episode("turning-wind", seed=1)
    deterministic = 5.0 + gust(t, 4.0, 3.0, 6.0) + ramp(t, 10.0, 13.0, 3.0, 4.0)
    _, _, misfit = fit_random(t, ws - deterministic, 2.0)
    assert misfit < 1e-9
    check_heading(t, wv, ws, 0.0, 9.0)


def test_repeated_gusts_over_a_whole_episode():
    t, wv, ws = run_episode("repeated-gusts", seed=2)
    deterministic = 5.0 + sum(
        gust(t, *g) for g in [(3.0, 2.0, 6.0), (7.0, 2.5, 8.0), (11.0, 2.0, 7.0), (15.0, 3.0, 9.0)]
    )
    amplitude, _, misfit = fit_random(t, ws - deterministic, 2.0)
    assert misfit < 1e-9 and amplitude <= 1.0
    check_heading(t, wv, ws, 0.0)


def test_extreme_operating_gust_over_a_whole_episode():
    t, wv, ws = run_episode("eog", seed=0)
    np.testing.assert_allclose(ws, 5.0 + eog(t, 5.0, 10.5, 10.0), atol=1e-9)
    # The EOG's dip before the rise: V < 5 m/s early in the window, well above it later.
    assert ws[(t > 5.0) & (t < 7.0)].min() < 4.0 and ws.max() > 10.0
    check_heading(t, wv, ws, 0.0)


def test_all_components_along_an_oblique_heading(write_toml):
    path = write_toml(
        'name = "oblique"\nduration = 20.0\ntrajectory = "circle"\n'
        "[wind]\nheading_deg = 30.0\nbase = 4.0\n"
        "[[wind.gust]]\nstart = 2.5\nperiod = 1.5\namplitude = 5.0\n"
        "[[wind.gust]]\nstart = 3.0\nperiod = 4.0\namplitude = 3.0\n"
        "[wind.ramp]\nstart = 8.2\npeak = 9.7\nhold = 2.35\namplitude = 2.5\n"
        "[wind.random]\namplitude = 1.5\nomega = 1.3\n"
        "[wind.eog]\nstart = 14.0\namplitude = 4.0\nperiod = 5.0\n"
    )
    t, wv, ws = run_episode(str(path), seed=5)
    deterministic = (
        4.0
        + gust(t, 2.5, 1.5, 5.0)
        + gust(t, 3.0, 4.0, 3.0)
        + ramp(t, 8.2, 9.7, 2.35, 2.5)
        + eog(t, 14.0, 5.0, 4.0)
    )
    amplitude, _, misfit = fit_random(t, ws - deterministic, 1.3)
    assert misfit < 1e-9 and 0.0 < amplitude <= 1.5
    check_heading(t, wv, ws, 30.0)


def test_random_component_draws_are_uniform_over_seeds(write_toml):
    """R ~ U(−1, 1) and φ ~ U(0, 2π) per episode: |R| ~ U(0, 1) and φ mod π ~ U(0, π)."""
    path = write_toml(
        'name = "random-only"\nduration = 1.0\ntrajectory = "hover"\n'
        "[wind]\nbase = 0.0\n[wind.random]\namplitude = 2.0\nomega = 3.0\n"
    )
    env = gym.make("CableRobot-v0", scenario=str(path))
    p = P
    radii, phases = [], []
    for seed in range(300):
        _, info = env.reset(seed=seed)
        hold = 2 * (info["tensions_cmd"] - p.tension_min) / (p.tension_max - p.tension_min) - 1
        t, ws = [0.0], [info["wind_speed"]]
        for _ in range(30):
            _, _, _, _, info = env.step(hold.astype(np.float32))
            t.append(info["t"])
            ws.append(info["wind_speed"])
        amplitude, phase, misfit = fit_random(np.array(t), np.array(ws), 3.0)
        assert misfit < 1e-9
        radii.append(amplitude / 2.0)
        phases.append(phase)
    assert max(radii) <= 1.0
    assert stats.kstest(radii, "uniform", args=(0.0, 1.0)).pvalue > 1e-3
    assert stats.kstest(phases, "uniform", args=(0.0, np.pi)).pvalue > 1e-3


# ------------------------------------------------------ physics through a gust and ramp
def reference_rhs(cmd: np.ndarray, wind_fn, params: PlantParams = P):
    """DESIGN.md §1 written out: state (q, q̇, T), drag on airspeed, first-order winches."""
    drag = 0.5 * params.air_density * params.drag_coefficient * params.area

    def rhs(t, y):
        q, v, tension = y[:3], y[3:6], y[6:10]
        d = PULLEYS - q
        u = d / np.linalg.norm(d, axis=1, keepdims=True)
        v_rel = wind_fn(t) - v
        acc = (u.T @ tension + drag * np.linalg.norm(v_rel) * v_rel) / params.mass
        acc[2] -= params.gravity
        return np.concatenate([v, acc, (cmd - tension) / params.actuator_tau])

    return rhs


def test_env_matches_solve_ivp_through_the_gust_and_the_ramp():
    """3-12 s of ``paper`` under MSMC, replayed open loop against an independent ODE."""
    env = gym.make("CableRobot-v0", scenario="paper")
    policy = make_policy("msmc", env)
    obs, info = env.reset(seed=4)
    infos = [{k: np.copy(v) for k, v in info.items()}]
    for _ in range(1200):
        obs, _, terminated, _, info = env.step(policy.predict(obs))
        assert not terminated
        infos.append({k: np.copy(v) for k, v in info.items()})
    t = np.array([i["t"] for i in infos])
    ws = np.array([i["wind_speed"] for i in infos])
    deterministic = 5.0 + gust(t, 4.0, 3.0, 6.0) + ramp(t, 10.0, 13.0, 3.0, 4.0)
    basis = np.column_stack([np.cos(2 * t), np.sin(2 * t)])
    (a, b), *_ = np.linalg.lstsq(basis, ws - deterministic, rcond=None)

    def wind(time):
        tt = np.array([time])
        v = 5.0 + gust(tt, 4.0, 3.0, 6.0) + ramp(tt, 10.0, 13.0, 3.0, 4.0)
        v = v[0] + a * math.cos(2 * time) + b * math.sin(2 * time)
        return np.array([v, 0.0, 0.0])

    k0, k1 = 300, 1200  # 3 s … 12 s: the gust (4-7 s) and the ramp from 10 s
    y = np.concatenate([infos[k0]["q"], infos[k0]["qd"], infos[k0]["tensions"]])
    for k in range(k0, k1):
        cmd = infos[k + 1]["tensions_cmd"]  # the command held over step k → k + 1
        sol = solve_ivp(
            reference_rhs(cmd, wind),
            (k * 0.01, (k + 1) * 0.01),
            y,
            method="DOP853",
            rtol=1e-10,
            atol=1e-12,
        )
        y = sol.y[:, -1]
    assert np.abs(infos[k1]["q"] - y[:3]).max() < 1e-6
    assert np.abs(infos[k1]["qd"] - y[3:6]).max() < 1e-5
    np.testing.assert_allclose(infos[k1]["tensions"], y[6:], atol=1e-6)
    # The window is not trivial: the gust and ramp pushed the payload around.
    assert ws[k0 : k1 + 1].max() > 10.0


# --------------------------------------------------------------------- cable semantics
@pytest.mark.parametrize("q", OFF_CENTRE)
def test_raising_cable_k_alone_pulls_toward_pulley_k(q):
    q = np.array(q)
    base = static_tensions(q, P).tensions[0]
    for k in range(4):
        raised = base.copy()
        raised[k] += 10.0
        acc = dynamics.accelerations(q, np.zeros(3), raised, np.zeros(3), P)[0]
        toward = (PULLEYS[k] - q) / np.linalg.norm(PULLEYS[k] - q)
        # m Δq̈ = ΔT_k u_k, exactly: the rest of the force balance is unchanged.
        np.testing.assert_allclose(acc, 10.0 / P.mass * toward, atol=1e-10)


@pytest.mark.parametrize("q", OFF_CENTRE[:3])
def test_env_action_k_drives_the_payload_toward_pulley_k(q, write_toml):
    """Through the env: action entry k raises cable k, whose pull points at B_k."""
    path = write_toml(
        f'name = "still"\nduration = 1.0\ntrajectory = "hover"\n'
        f"[trajectory_params]\ncentre = {list(map(float, q))}\n[wind]\nbase = 0.0\n"
    )
    env = gym.make("CableRobot-v0", scenario=str(path))
    p = P

    def to_action(tension):
        return (2 * (tension - p.tension_min) / (p.tension_max - p.tension_min) - 1).astype(
            np.float32
        )

    _, info = env.reset(seed=0)
    hold = info["tensions_cmd"].copy()
    _, _, _, _, still = env.step(to_action(hold))
    for k in range(4):
        raised = hold.copy()
        raised[k] += 40.0
        env.reset(seed=0)
        _, _, _, _, info = env.step(to_action(raised))
        dv = info["qd"] - still["qd"]
        toward = (PULLEYS[k] - np.array(q)) / np.linalg.norm(PULLEYS[k] - np.array(q))
        assert np.dot(dv, toward) / np.linalg.norm(dv) > 0.999


def hand_static_tensions(q: np.ndarray) -> np.ndarray:
    """W T = m g e_z by least squares plus the null direction, λ nearest T_mid (§4)."""
    d = PULLEYS - q
    w = (d / np.linalg.norm(d, axis=1, keepdims=True)).T  # 3 × 4
    f = np.array([0.0, 0.0, P.mass * P.gravity])
    tp = np.linalg.lstsq(w, f, rcond=None)[0]  # minimum-norm solution
    h = np.linalg.svd(w)[2][-1]  # unit null vector
    lam = h @ (np.full(4, 0.5 * (P.tension_min + P.tension_max)) - tp)
    with np.errstate(divide="ignore"):
        lo = np.where(h > 0, (P.tension_min - tp) / h, (P.tension_max - tp) / h)
        hi = np.where(h > 0, (P.tension_max - tp) / h, (P.tension_min - tp) / h)
    lam = np.clip(lam, lo.max(), hi.min())
    return tp + lam * h


@pytest.mark.parametrize("q", OFF_CENTRE)
def test_static_tensions_off_centre_match_a_hand_solution(q):
    q = np.array(q)
    expected = hand_static_tensions(q)
    assert np.ptp(expected) > 1.0  # off centre: the cables differ, so an index swap shows
    np.testing.assert_allclose(static_tensions(q, P).tensions[0], expected, atol=1e-8)


# ------------------------------------------------------------------------ MSMC's modes
GAINS = {
    "mu": 3.0,
    "mu1": 1.5,  # μ ≠ μ1, so that the bumpless integral is not zero
    "mu2": 2.0,
    "d1": 4.0,
    "d2": 10.0,
    "d3": 6.0,
    "d4": 12.0,
    "delta": 0.05,
    "eps_in": 0.05,
    "eps_out": 0.1,
}
M, G_FORCE = P.mass, np.array([0.0, 0.0, P.mass * P.gravity])


def msmc_obs(e, de, acc=(0.3, -0.2, 0.1)):
    return {
        "error": np.array([e], dtype=float),
        "error_rate": np.array([de], dtype=float),
        "ref_acceleration": np.array([acc], dtype=float),
    }


def far_force(e, de, acc):
    """Eqs. 13-14: s1 = ė + μ e, u1 = m (q̈_d + μ ė) + G + d1 sign(s1) + d2 s1."""
    g = GAINS
    s1 = de + g["mu"] * e
    return M * (acc + g["mu"] * de) + G_FORCE + g["d1"] * np.sign(s1) + g["d2"] * s1


def near_force(e, de, acc, integral):
    """Eqs. 15-17: s2 = ė + μ1 e + μ2 ∫e, u2 = m (q̈_d + μ1 ė + μ2 e) + G + d3 sat + d4 s2."""
    g = GAINS
    s2 = de + g["mu1"] * e + g["mu2"] * integral
    smooth = s2 / (np.abs(s2) + g["delta"])
    return M * (acc + g["mu1"] * de + g["mu2"] * e) + G_FORCE + g["d3"] * smooth + g["d4"] * s2


def make_msmc() -> MSMC:
    ctrl = MSMC(P, 0.01, **GAINS)
    ctrl.reset(1)
    return ctrl


def test_msmc_hysteresis_enters_at_eps_in_and_leaves_beyond_eps_out():
    ctrl = make_msmc()
    direction = np.array([0.6, 0.0, 0.8])
    # (‖e‖, expected mode): far until ≤ 0.05, near until > 0.1, then far until ≤ 0.05.
    sequence = [
        (0.3, False),
        (0.08, False),
        (0.051, False),
        (0.049, True),
        (0.08, True),
        (0.099, True),
        (0.101, False),
        (0.07, False),
        (0.06, False),
        (0.045, True),
    ]
    de, acc = np.array([0.05, -0.1, 0.02]), np.array([0.3, -0.2, 0.1])
    for norm, near in sequence:
        e = norm * direction
        u = ctrl.force(msmc_obs(e, de, acc))[0]
        assert bool(ctrl.near[0]) is near, f"‖e‖ = {norm}: expected near = {near}"
        if not near:
            np.testing.assert_allclose(u, far_force(e, de, acc), atol=1e-12)


def test_msmc_bumpless_entry_keeps_the_surface_and_the_integral_accumulates():
    ctrl = make_msmc()
    de, acc = np.array([0.04, -0.03, 0.01]), np.array([0.3, -0.2, 0.1])
    e_far = np.array([0.06, 0.0, 0.0])
    ctrl.force(msmc_obs(e_far, de, acc))
    assert not ctrl.near[0]
    e0 = np.array([0.03, -0.02, 0.02])  # ‖e0‖ ≈ 0.041 ≤ eps_in: entry
    u = ctrl.force(msmc_obs(e0, de, acc))[0]
    assert ctrl.near[0]
    g = GAINS
    s1 = de + g["mu"] * e0
    # s2 = s1 at entry: μ1 e + μ2 ∫e = μ e, so ∫e = (μ − μ1) e / μ2.
    integral = (g["mu"] - g["mu1"]) * e0 / g["mu2"]
    np.testing.assert_allclose(de + g["mu1"] * e0 + g["mu2"] * ctrl.integral[0], s1, atol=1e-12)
    np.testing.assert_allclose(u, near_force(e0, de, acc, integral), atol=1e-12)
    # Non-vacuous: entering with ∫e = 0 would give a force more than 1 N away.
    assert np.abs(near_force(e0, de, acc, np.zeros(3)) - u).max() > 1.0
    # Inside the band ∫e grows by dt e each step (rectangle rule, this step's error).
    errors = [np.array([0.02, 0.01, -0.03]), np.array([-0.04, 0.05, 0.0]), e0]
    for e in errors:
        integral = integral + 0.01 * e
        u = ctrl.force(msmc_obs(e, de, acc))[0]
        assert ctrl.near[0]
        np.testing.assert_allclose(ctrl.integral[0], integral, atol=1e-14)
        np.testing.assert_allclose(u, near_force(e, de, acc, integral), atol=1e-12)


def test_msmc_modes_are_per_robot():
    ctrl = MSMC(P, 0.01, **GAINS)
    ctrl.reset(2)
    e = np.array([[0.2, 0.0, 0.0], [0.01, 0.0, 0.0]])
    o = {"error": e, "error_rate": np.zeros((2, 3)), "ref_acceleration": np.zeros((2, 3))}
    u = ctrl.force(o)
    assert ctrl.near.tolist() == [False, True]
    np.testing.assert_allclose(u[0], far_force(e[0], np.zeros(3), np.zeros(3)), atol=1e-12)
    integral = (GAINS["mu"] - GAINS["mu1"]) * e[1] / GAINS["mu2"]
    np.testing.assert_allclose(
        u[1], near_force(e[1], np.zeros(3), np.zeros(3), integral), atol=1e-12
    )


# ------------------------------------------------------------------------ sensor noise
def chi2_ok(samples: np.ndarray, sigma: float, alpha: float = 1e-4) -> bool:
    """(n − 1) s² / σ² lies inside the two-sided 1 − α interval of χ²(n − 1)."""
    n = samples.size
    stat = (n - 1) * samples.var(ddof=1) / sigma**2
    return stats.chi2.ppf(alpha / 2, n - 1) < stat < stats.chi2.ppf(1 - alpha / 2, n - 1)


def test_sensor_noise_of_each_channel_has_the_scenarios_sigma():
    env = gym.make("CableRobot-v0", scenario="sensor-noise")
    policy = make_policy("msmc", env)
    obs, info = env.reset(seed=11)
    sensor = env.unwrapped.scenario.sensor
    sigmas = {"position": 0.002, "velocity": 0.02, "tension": 0.5}  # the scenario's file
    assert (sensor.position_std, sensor.velocity_std, sensor.tension_std) == tuple(sigmas.values())
    noise = {k: [] for k in sigmas}
    while True:
        # Observation layout (env docstring): position / 10 m at 6:9, velocity at 9:12,
        # applied tensions / 100 N at 18:22; info holds the true values.
        noise["position"].append(obs[6:9].astype(float) * 10.0 - info["q"])
        noise["velocity"].append(obs[9:12].astype(float) - info["qd"])
        noise["tension"].append(obs[18:22].astype(float) * 100.0 - info["tensions"])
        obs, _, terminated, truncated, info = env.step(policy.predict(obs))
        assert not terminated
        if truncated:
            break
    for name, sigma in sigmas.items():
        x = np.concatenate(noise[name])
        assert x.size >= 6000
        assert chi2_ok(x, sigma), f"{name}: measured σ = {x.std():.4g}, expected {sigma}"
        assert abs(x.mean()) < 4 * sigma / math.sqrt(x.size), f"{name}: biased"
        # White: successive draws are uncorrelated.
        per_axis = np.stack(noise[name])
        lag1 = np.mean([np.corrcoef(c[:-1], c[1:])[0, 1] for c in per_axis.T])
        assert abs(lag1) < 0.05


# --------------------------------------------------------------- the train generator
def test_random_gust_generator_draws_its_documented_ranges():
    """Over many resets of ``random-gusts``: each field uniform over its documented range."""
    env = gym.make("CableRobot-v0", scenario="random-gusts")
    draws = []
    for seed in range(600):
        _, info = env.reset(seed=seed)
        s = env.unwrapped.scenario
        draws.append(s)
        # The episode's wind at t = 0 blows along the drawn heading (no turbulence).
        if s.wind.turbulence is None and info["wind_speed"] > 0.1:
            heading = math.degrees(math.atan2(info["wind_velocity"][1], info["wind_velocity"][0]))
            assert (heading - s.wind.heading_deg + 180.0) % 360.0 - 180.0 == pytest.approx(
                0.0, abs=1e-9
            )
            # The drawn mass reaches the physics: the winches start at the tensions that
            # hold m_true g (a circle starts with q̈_d,z = 0, and the wind is horizontal).
            lift = hand_cable_force(info["q"], info["tensions"])[2]
            assert lift == pytest.approx(s.plant.mass * P.gravity, rel=1e-9)
    env.close()

    def uniform(values, lo, hi, name):
        values = np.asarray(values)
        assert values.min() >= lo and values.max() <= hi, name
        assert stats.kstest(values, "uniform", args=(lo, hi - lo)).pvalue > 1e-4, name

    # README / RandomGustScenarios docs: mass 4-7 kg, winch lag 0.02-0.25 s, base wind
    # 2-6 m/s, heading 0-360°, 1-3 gusts of 2-7 m/s over 1-5 s starting in [1, 17] s.
    uniform([s.plant.mass for s in draws], 4.0, 7.0, "mass")
    uniform([s.plant.actuator_tau for s in draws], 0.02, 0.25, "actuator_tau")
    uniform([s.wind.base for s in draws], 2.0, 6.0, "base")
    uniform([s.wind.heading_deg for s in draws], 0.0, 360.0, "heading")
    gusts = [g for s in draws for g in s.wind.gusts]
    uniform([g.amplitude for g in gusts], 2.0, 7.0, "gust amplitude")
    uniform([g.period for g in gusts], 1.0, 5.0, "gust period")
    uniform([g.start for g in gusts], 1.0, 17.0, "gust start")
    counts = np.bincount([len(s.wind.gusts) for s in draws], minlength=4)
    assert counts[0] == 0 and len(counts) == 4
    assert stats.chisquare(counts[1:]).pvalue > 1e-4
    uniform([s.wind.random.amplitude for s in draws], 0.0, 1.5, "random amplitude")
    uniform([s.wind.random.omega for s in draws], 0.5, 3.0, "random omega")
    ramps = [s.wind.ramp for s in draws if s.wind.ramp is not None]
    assert stats.binomtest(len(ramps), len(draws), 0.5).pvalue > 1e-4
    uniform([r.amplitude for r in ramps], 1.0, 3.0, "ramp amplitude")
    turbulent = sum(s.wind.turbulence is not None for s in draws)
    assert stats.binomtest(turbulent, len(draws), 0.3).pvalue > 1e-4
    # Controllers keep the nominal model whatever the draw.
    assert all(s.nominal.mass == 5.0 and s.nominal.actuator_tau == 0.05 for s in draws)


def test_random_gust_generator_is_reproducible_per_seed():
    gen = RandomGustScenarios()
    a = gen.sample(np.random.default_rng(7))
    b = gen.sample(np.random.default_rng(7))
    c = gen.sample(np.random.default_rng(8))
    assert a == b and a != c


# ----------------------------------------------------------- the observer's start
def hand_cable_force(q: np.ndarray, tension: np.ndarray) -> np.ndarray:
    d = PULLEYS - q
    return (d / np.linalg.norm(d, axis=1, keepdims=True)).T @ tension


def test_observer_initial_estimate_is_the_model_residual_at_the_start():
    """d̂₀ = m q̈_d(0) + m g e_z − W(q₀) T₀ (DESIGN.md §6), at off-centre poses."""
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
    assert DisturbanceObserver(P, 0.01).bandwidth == 15.0  # c, rad/s (DESIGN.md §5)


# ------------------------------------------------------------ geometry's contracts
def test_geometry_takes_one_position_or_a_batch_and_an_explicit_pulley_array():
    q = np.array([4.0, 3.0, 2.0])
    lengths = np.linalg.norm(PULLEYS - q, axis=1)
    np.testing.assert_allclose(geometry.cable_lengths(q, P), lengths[None], atol=1e-12)
    np.testing.assert_allclose(geometry.cable_lengths(q, PULLEYS), lengths[None], atol=1e-12)
    units = (PULLEYS - q) / lengths[:, None]
    np.testing.assert_allclose(geometry.unit_vectors(q, PULLEYS)[0], units, atol=1e-12)
    np.testing.assert_allclose(geometry.structure_matrix(q[None], P)[0], units.T, atol=1e-12)


@pytest.mark.parametrize(
    "q", [np.float64(3.0), np.zeros((2, 2)), np.zeros((2, 4)), np.zeros((2, 3, 3))]
)
def test_geometry_rejects_positions_of_the_wrong_shape(q):
    with pytest.raises(ValueError, match="positions must have shape"):
        geometry.cable_lengths(q, P)


@pytest.mark.parametrize("shape", [(4, 4), (3, 3), (12,)])
def test_geometry_rejects_a_pulley_array_of_the_wrong_shape(shape):
    with pytest.raises(ValueError, match="pulleys must have shape"):
        geometry.cable_lengths(np.array([10.0, 6.0, 5.0]), np.zeros(shape))


def test_geometry_null_vector_is_a_unit_vector_of_the_kernel():
    q = np.array(OFF_CENTRE)
    w = geometry.structure_matrix(q, P)
    h = geometry.null_vector(w)
    np.testing.assert_allclose(np.linalg.norm(h, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", w, h), 0.0, atol=1e-12)
    # The same direction as numpy's SVD null space, up to sign.
    for i in range(len(q)):
        ref = np.linalg.svd(w[i])[2][-1]
        assert abs(abs(ref @ h[i]) - 1.0) < 1e-12
