"""Each wind component against its formula; turbulence strength, spectra and statistics
against MIL-F-8785C and IEC 61400-1; the environment's wind over whole episodes."""

from __future__ import annotations

import itertools
import math
import pickle
import tomllib
from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils import seeding
from scipy import linalg, signal

import cable_env
from cable_env.scenarios import RandomGustScenarios, ScenarioError, scenario_from_dict
from cable_env.sim import layout as L
from cable_env.sim.turbulence import Turbulence, dryden_filter
from cable_env.sim.wind import (
    ExtremeOperatingGust,
    Gust,
    Ramp,
    RandomWind,
    WindSpec,
    simulate_turbulence,
)

KT = 0.514444  # m/s per knot
FT = 0.3048  # m per foot
DT = 0.01  # s, the default control step

T = np.array(
    [0.0, 1.0, 3.99, 4.0, 4.75, 5.5, 6.2, 7.0, 7.01, 10.0, 11.5, 13.0, 14.0, 16.0, 16.01, 19.0]
)


def test_gust_matches_paper_eq2():
    g = Gust(start=4.0, period=3.0, amplitude=6.0)
    expected = np.where((T >= 4) & (T <= 7), 3.0 * (1 - np.cos(2 * np.pi * (T - 4) / 3)), 0.0)
    np.testing.assert_allclose(g.speed(T), expected, atol=1e-12)
    assert g.speed(5.5)[0] == pytest.approx(6.0)  # the peak is V_gmax


def test_ramp_matches_paper_eq3():
    r = Ramp(start=10.0, peak=13.0, hold=3.0, amplitude=4.0)
    expected = np.select(
        [(T >= 10) & (T <= 13), (T > 13) & (T <= 16)], [4.0 * (T - 10) / 3, 4.0], 0.0
    )
    np.testing.assert_allclose(r.speed(T), expected, atol=1e-12)


def test_random_matches_paper_eq4():
    w = RandomWind(amplitude=1.0, omega=2.0)
    np.testing.assert_allclose(w.speed(T, r=-0.4, phase=1.1), -0.4 * np.cos(2.0 * T + 1.1))


def test_eog_matches_iec_formula():
    g = ExtremeOperatingGust(start=5.0, amplitude=10.0)
    tau = T - 5.0
    inside = (tau >= 0) & (tau <= 10.5)
    expected = np.where(
        inside,
        -0.37 * 10.0 * np.sin(3 * np.pi * tau / 10.5) * (1 - np.cos(2 * np.pi * tau / 10.5)),
        0.0,
    )
    np.testing.assert_allclose(g.speed(T), expected, atol=1e-12)
    # The gust peaks at +0.74 V_gust half way through.
    assert g.speed(5.0 + 5.25)[0] == pytest.approx(0.74 * 10.0)


def test_spec_sums_components():
    spec = WindSpec(
        base=5.0,
        gusts=(Gust(4, 3, 6), Gust(9, 1, 2)),
        ramp=Ramp(10, 13, 3, 4),
        random=RandomWind(1.0, 2.0),
        eog=ExtremeOperatingGust(2.0, 3.0),
    )
    total = spec.speed(T, random_r=0.5, random_phase=0.3)
    parts = (
        5.0
        + Gust(4, 3, 6).speed(T)
        + Gust(9, 1, 2).speed(T)
        + Ramp(10, 13, 3, 4).speed(T)
        + RandomWind(1.0, 2.0).speed(T, 0.5, 0.3)
        + ExtremeOperatingGust(2.0, 3.0).speed(T)
    )
    np.testing.assert_allclose(total, parts, atol=1e-12)


def test_env_wind_follows_heading_and_turns():
    env = gym.make("CableRobot-v0", scenario="turning-wind")
    env.reset(seed=1)
    sim = env.unwrapped._sim
    spec = env.unwrapped.scenario.wind
    r = sim.wind[0, L.W_RAND_AMP] / sim.wind[0, L.W_RAND_MAX]
    phase = sim.wind[0, L.W_RAND_PHASE]
    assert -1 <= r <= 1 and 0 <= phase <= 2 * np.pi
    action = np.full(4, -0.78, dtype=np.float32)
    for k in range(1, 301):
        _, _, _, _, info = env.step(action)
        t = k * 0.01
        v = spec.speed(t, random_r=r, random_phase=phase)[0]
        psi = np.radians(9.0 * t)
        np.testing.assert_allclose(
            info["wind_velocity"], v * np.array([np.cos(psi), np.sin(psi), 0.0]), atol=1e-12
        )
        assert info["wind_speed"] == pytest.approx(v)


# ------------------------------------------------------------- turbulence: strength
def mil_sigma(w20: float, height: float = 10.0) -> np.ndarray:
    """MIL-F-8785C low altitude: σ_w = 0.1 W20, σ_u = σ_v = σ_w/(0.177 + 0.000823 h)^0.4."""
    sigma_w = 0.1 * w20
    sigma_u = sigma_w / (0.177 + 0.000823 * height / FT) ** 0.4
    return np.array([sigma_u, sigma_u, sigma_w])


def load(text: str):
    return scenario_from_dict(tomllib.loads('name = "x"\n' + text))


@pytest.mark.parametrize(
    ("intensity", "knots", "sigma_u"),
    [("light", 15, 1.46), ("moderate", 30, 2.91), ("severe", 45, 4.37)],
)
def test_dryden_class_is_its_w20_and_sets_the_mean_wind(intensity, knots, sigma_u):
    w20 = knots * KT
    turbulence = f'[wind.turbulence]\nmodel = "dryden"\nintensity = "{intensity}"\n'
    s = load("[wind]\nheading_deg = 30.0\n" + turbulence)
    assert s.wind.base == pytest.approx(w20, abs=1e-9)  # the class blows its own wind
    np.testing.assert_allclose(s.wind.turbulence_sigma(), mil_sigma(w20), rtol=1e-12)
    assert s.wind.turbulence_sigma()[0] == pytest.approx(sigma_u, abs=0.006)  # MIL table, 10 m
    # The same wind with no intensity follows W20 = base: the same turbulence.
    plain = WindSpec(base=w20, turbulence=Turbulence("dryden"))
    np.testing.assert_allclose(plain.turbulence_sigma(), s.wind.turbulence_sigma(), rtol=1e-12)
    # An explicit base is accepted only if it is the class's own wind.
    ok = load(f"[wind]\nbase = {w20:.4f}\n" + turbulence)
    assert ok.wind.base == pytest.approx(w20, abs=1e-4)


@pytest.mark.parametrize("height", [10.0, 4.0, 30.0])
def test_dryden_w20_and_numeric_intensity_follow_mil_formulas(height):
    # Default: W20 is the scenario's own mean wind.
    for base in (0.0, 3.0, 5.0, 12.0):
        spec = WindSpec(base=base, turbulence=Turbulence("dryden", height=height))
        np.testing.assert_allclose(spec.turbulence_sigma(), mil_sigma(base, height), rtol=1e-12)
    spec = WindSpec(base=5.0, turbulence=Turbulence("dryden", w20=7.7, height=height))
    np.testing.assert_allclose(spec.turbulence_sigma(), mil_sigma(7.7, height), rtol=1e-12)
    # A number is σ_u / U; σ_w keeps the MIL ratio to σ_u.
    spec = WindSpec(base=6.0, turbulence=Turbulence("dryden", 0.15, height=height))
    ratio = mil_sigma(1.0, height)[2] / mil_sigma(1.0, height)[0]
    np.testing.assert_allclose(spec.turbulence_sigma(), [0.9, 0.9, 0.9 * ratio], rtol=1e-12)
    # Length scales: L_u = L_v = h/(0.177 + 0.000823 h)^1.2, L_w = h (feet).
    h = height / FT
    lu = h / (0.177 + 0.000823 * h) ** 1.2 * FT
    np.testing.assert_allclose(spec.turbulence.length_scales(), [lu, lu, height], rtol=1e-12)
    np.testing.assert_allclose(
        spec.turbulence_time_constants(), np.array([lu, lu, height]) / 6.0, rtol=1e-12
    )


def test_dryden_parameters_at_10_m_match_the_mil_table():
    np.testing.assert_allclose(Turbulence("dryden").length_scales(), [67.3, 67.3, 10.0], rtol=0.005)
    for intensity, su, sw in [
        ("light", 1.46, 0.77),
        ("moderate", 2.91, 1.54),
        ("severe", 4.37, 2.31),
    ]:
        np.testing.assert_allclose(
            Turbulence("dryden", intensity).sigma(0.0), [su, su, sw], rtol=0.005
        )


def test_kaimal_sigma_follows_iec_at_the_scenario_mean_wind():
    for base, intensity, iref in [
        (6.0, "moderate", 0.14),
        (5.0, "light", 0.12),
        (9.0, "severe", 0.16),
    ]:
        s1 = iref * (0.75 * base + 5.6)
        spec = WindSpec(base=base, turbulence=Turbulence("kaimal", intensity))
        np.testing.assert_allclose(spec.turbulence_sigma(), [s1, 0.8 * s1, 0.5 * s1], rtol=1e-12)
    s1 = 0.14 * (0.75 * 5.0 + 5.6)  # no intensity: class B
    np.testing.assert_allclose(
        WindSpec(base=5.0, turbulence=Turbulence("kaimal")).turbulence_sigma(),
        [s1, 0.8 * s1, 0.5 * s1],
    )
    spec = WindSpec(base=8.0, turbulence=Turbulence("kaimal", 0.1))  # σ_1 / U
    np.testing.assert_allclose(spec.turbulence_sigma(), [0.8, 0.64, 0.4], rtol=1e-12)
    # Λ_1 = 0.7 min(h, 60 m); lengths 8.1, 2.7, 0.66 Λ_1. A class does not set the wind.
    np.testing.assert_allclose(Turbulence("kaimal").length_scales(), [56.7, 18.9, 4.62])
    assert Turbulence("kaimal", "severe").class_mean_wind is None
    assert (
        load(
            '[wind]\nbase = 3.0\n[wind.turbulence]\nmodel = "kaimal"\nintensity = "severe"\n'
        ).wind.base
        == 3.0
    )


@pytest.mark.parametrize(
    ("text", "field"),
    [
        (
            '[wind]\nbase = 5.0\n[wind.turbulence]\nmodel = "dryden"\nintensity = "severe"\n',
            "wind.base",
        ),
        (
            '[wind]\nbase = 16.0\n[wind.turbulence]\nmodel = "dryden"\nintensity = "moderate"\n',
            "wind.base",
        ),
        (
            '[wind.turbulence]\nmodel = "dryden"\nintensity = 0.1\nw20 = 5.0\n',
            "wind.turbulence.w20",
        ),
        ('[wind.turbulence]\nmodel = "kaimal"\nw20 = 5.0\n', "wind.turbulence.w20"),
        ('[wind.turbulence]\nmodel = "dryden"\nw20 = -1.0\n', "wind.turbulence.w20"),
        ('[wind.turbulence]\nmodel = "dryden"\nw20 = "fast"\n', "wind.turbulence.w20"),
        (
            '[wind.turbulence]\nmodel = "dryden"\nintensity = "extreme"\n',
            "wind.turbulence.intensity",
        ),
        ('[wind.turbulence]\nmodel = "dryden"\nintensity = 1.5\n', "wind.turbulence.intensity"),
        ('[wind.turbulence]\nmodel = "dryden"\nintensity = true\n', "wind.turbulence.intensity"),
        ('[wind.turbulence]\nmodel = "dryden"\nsigma = 1.0\n', "wind.turbulence.sigma"),
    ],
)
def test_bad_turbulence_fields_are_errors_naming_the_field(text, field):
    with pytest.raises(ScenarioError, match=f"field '{field}'") as info:
        load(text)
    assert "\n" not in str(info.value)


def test_class_foreign_base_message_says_what_belongs():
    with pytest.raises(ScenarioError, match=r"W20 = 23\.15 m/s"):
        load('[wind]\nbase = 5.0\n[wind.turbulence]\nmodel = "dryden"\nintensity = "severe"\n')
    with pytest.raises(ValueError, match=r"WindSpec\.base"):
        WindSpec(base=5.0, turbulence=Turbulence("dryden", "light"))


def test_generated_turbulence_is_coherent_with_the_drawn_wind():
    gen = RandomGustScenarios()
    rng = np.random.default_rng(3)
    turbulent = 0
    for _ in range(60):
        wind = gen.sample(rng).wind
        if wind.turbulent:
            turbulent += 1
            np.testing.assert_allclose(wind.turbulence_sigma(), mil_sigma(wind.base), rtol=1e-12)
    assert turbulent >= 5


# ------------------------------------------------------------- turbulence: the filters
def van_loan(a: np.ndarray, b: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Φ = e^(A dt) and Q_d = ∫₀^dt e^(As) B Bᵀ e^(Aᵀs) ds by Van Loan's block exponential."""
    n = a.shape[0]
    m = np.zeros((2 * n, 2 * n))
    m[:n, :n] = -a
    m[:n, n:] = b @ b.T
    m[n:, n:] = a.T
    e = linalg.expm(m * dt)
    phi = e[n:, n:].T
    return phi, phi @ e[:n, n:]


@pytest.mark.parametrize(
    ("time_constant", "dt"), [(13.47, 0.01), (0.43, 0.01), (0.5, 0.4), (2.0, 3.0)]
)
def test_second_order_filter_is_the_exact_discretisation(time_constant, dt):
    """Coefficients against scipy: expm, Van Loan's Q_d, the Lyapunov stationary covariance,
    and the transfer function σ √T (1 + √3 T s)/(1 + T s)² of MIL-F-8785C's v and w."""
    sigma, T = 1.7, time_constant
    row = dryden_filter(sigma, T, dt, order=2)
    phi = row[L.TF_PHI : L.TF_PHI + 4].reshape(2, 2)
    g11, g21, g22 = row[L.TF_CHOL : L.TF_CHOL + 3]
    s11, s21, s22 = row[L.TF_START : L.TF_START + 3]
    c = row[L.TF_OUT : L.TF_OUT + 2]
    a = np.array([[-1 / T, 1.0], [0.0, -1 / T]])
    b = np.array([[0.0], [1.0]])
    phi_ref, q_ref = van_loan(a, b, dt)
    np.testing.assert_allclose(phi, phi_ref, rtol=1e-12, atol=1e-15)
    g = np.array([[g11, 0.0], [g21, g22]])
    np.testing.assert_allclose(g @ g.T, q_ref, rtol=1e-9, atol=1e-14 * np.abs(q_ref).max())
    p_ref = linalg.solve_continuous_lyapunov(a, -b @ b.T)
    start = np.array([[s11, 0.0], [s21, s22]])
    np.testing.assert_allclose(start @ start.T, p_ref, rtol=1e-12)
    assert c @ p_ref @ c == pytest.approx(sigma**2, rel=1e-12)  # stationary output variance
    # Stationary law is kept by the discrete step: Φ P Φᵀ + Q_d = P.
    np.testing.assert_allclose(phi @ p_ref @ phi.T + g @ g.T, p_ref, rtol=1e-9)
    # Transfer function C (sI − A)⁻¹ B at a few frequencies.
    for omega in (0.01, 0.3, 2.0, 40.0):
        s = 1j * omega
        h = c @ np.linalg.solve(s * np.eye(2) - a, b)[:, 0]
        expected = sigma * math.sqrt(T) * (1 + math.sqrt(3) * T * s) / (1 + T * s) ** 2
        assert h == pytest.approx(expected, rel=1e-12)


def test_first_order_filter_is_the_exact_ou_step():
    row = dryden_filter(1.3, 8.0, 0.01, order=1)
    a = math.exp(-0.01 / 8.0)
    assert row[L.TF_PHI] == pytest.approx(a, rel=1e-15)
    assert row[L.TF_CHOL] == pytest.approx(1.3 * math.sqrt(1 - a * a), rel=1e-12)
    assert row[L.TF_START] == 1.3 and row[L.TF_OUT] == 1.0
    assert not row[[L.TF_PHI + 1, L.TF_PHI + 2, L.TF_PHI + 3, L.TF_OUT + 1]].any()


# --------------------------------------------------------- turbulence: spectra and σ
def dryden_psd(f: np.ndarray, sigma: float, T: float, order: int) -> np.ndarray:
    """One-sided PSD in Hz of MIL-F-8785C's Φ(Ω), Ω = 2π f/U, T = L/U: S(f) = Φ(Ω) 2π/U.

    u: Φ = σ² (2L/π)/(1 + L²Ω²); v, w: Φ = σ² (L/π)(1 + 3L²Ω²)/(1 + L²Ω²)².
    """
    x = 2 * np.pi * f * T
    if order == 1:
        return 4 * sigma**2 * T / (1 + x**2)
    return 2 * sigma**2 * T * (1 + 3 * x**2) / (1 + x**2) ** 2


def sampled_dryden_psd(f, sigma, T, order, fs=1 / DT, folds=200):
    """The PSD of the continuous process sampled at fs: the sum of its aliases."""
    return sum(dryden_psd(np.abs(f + k * fs), sigma, T, order) for k in range(-folds, folds + 1))


def kaimal_psd(f, sigma, T):
    return 4 * sigma**2 * T / (1 + 6 * f * T) ** (5 / 3)


def band_ratios(f, measured, expected, lo, hi, bands=12):
    """Mean of measured/expected in each of ``bands`` log-spaced bands of [lo, hi] Hz."""
    edges = np.geomspace(lo, hi, bands + 1)
    ratio = measured / expected
    return np.array([ratio[(f >= a) & (f < b)].mean() for a, b in itertools.pairwise(edges)])


@pytest.fixture(scope="module")
def dryden_run():
    spec = WindSpec(base=5.0, heading_deg=60.0, turbulence=Turbulence("dryden"))
    x = simulate_turbulence(spec, DT, 2**15, np.random.default_rng(1), chains=100)
    return spec, x  # 100 chains of 328 s: 24 time constants of u each


@pytest.fixture(scope="module")
def kaimal_run():
    spec = WindSpec(base=5.0, turbulence=Turbulence("kaimal", "moderate"))
    x = simulate_turbulence(spec, DT, 2001, np.random.default_rng(2), chains=1000)
    return spec, x  # 1000 episodes of 20 s


def test_dryden_welch_psd_matches_mil_spectra(dryden_run):
    """u first order, v and w second order: Welch (82 s Hann segments, 100 chains, about 7000
    segments) within 8 % of the sampled MIL spectrum in each of 12 bands over 0.05-40 Hz."""
    spec, x = dryden_run
    f, psd = signal.welch(x, fs=1 / DT, nperseg=2**13, axis=1)
    psd = psd.mean(axis=0)
    sigma, T = spec.turbulence_sigma(), spec.turbulence_time_constants()
    for axis, order in enumerate((1, 2, 2)):
        band = (f >= 0.05) & (f <= 40.0)
        expected = sampled_dryden_psd(f[band], sigma[axis], T[axis], order)
        r = band_ratios(f[band], psd[band, axis], expected, 0.05, 40.0)
        np.testing.assert_allclose(r, 1.0, atol=0.08, err_msg=f"axis {axis}")
    # The shapes differ where they should: at f T = 1 the second-order v spectrum stands
    # (1 + 3x²)/(2 (1 + x²)²)·(1 + x²) = 0.5·(1 + 3x²)/(1 + x²) times the first-order one.
    k = np.argmin(np.abs(f - 1.0 / T[1]))
    assert psd[k, 1] / psd[k, 0] == pytest.approx(
        dryden_psd(f[k], 1, T[1], 2) / dryden_psd(f[k], 1, T[0], 1), rel=0.1
    )


def test_dryden_long_run_sigma_within_5_percent(dryden_run):
    spec, x = dryden_run
    np.testing.assert_allclose(x.std(axis=(0, 1)), spec.turbulence_sigma(), rtol=0.05)
    # Started in the stationary law: the spread across chains at t = 0 is σ already.
    spec2 = WindSpec(base=15.0, turbulence=Turbulence("dryden"))
    x0 = simulate_turbulence(spec2, DT, 2, np.random.default_rng(5), chains=20000)[:, 0]
    np.testing.assert_allclose(x0.std(axis=0), spec2.turbulence_sigma(), rtol=0.03)


def test_dryden_autocorrelation_matches_mil(dryden_run):
    """u: R(τ) = σ² e^(−τ/T); v, w: R(τ) = σ² (1 − τ/(2T)) e^(−τ/T) (the MIL correlation)."""
    spec, x = dryden_run
    T = spec.turbulence_time_constants()
    for axis, lags_s in ((0, (2.0, 6.0)), (1, (2.0, 6.0)), (2, (0.5, 1.0, 2.0))):
        z = x[:, :, axis]
        for lag_s in lags_s:
            lag = round(lag_s / DT)
            rho = (z[:, :-lag] * z[:, lag:]).mean() / (z * z).mean()
            tau = lag * DT / T[axis]
            expected = math.exp(-tau) * (1 if axis == 0 else 1 - tau / 2)
            assert rho == pytest.approx(expected, abs=0.05), (axis, lag_s)


def test_kaimal_welch_psd_matches_iec_spectrum(kaimal_run):
    """S(f) = 4σ² (L/U)/(1 + 6 f L/U)^(5/3): Welch (10 s Hann segments over 1000 episodes)
    within 8 % of it in each of 12 bands over 0.5-40 Hz, for u, v and w."""
    spec, x = kaimal_run
    f, psd = signal.welch(x, fs=1 / DT, nperseg=1000, axis=1)
    psd = psd.mean(axis=0)
    sigma, T = spec.turbulence_sigma(), spec.turbulence_time_constants()
    for axis in range(3):
        band = (f >= 0.5) & (f <= 40.0)
        r = band_ratios(
            f[band], psd[band, axis], kaimal_psd(f[band], sigma[axis], T[axis]), 0.5, 40.0
        )
        np.testing.assert_allclose(r, 1.0, atol=0.08, err_msg=f"axis {axis}")
    # The −5/3 slope, which a first-order process (slope −2) would miss.
    hi = (f >= 5) & (f <= 30)
    slope = np.polyfit(np.log(f[hi]), np.log(psd[hi, 0]), 1)[0]
    assert slope == pytest.approx(-5 / 3, abs=0.08)


def test_kaimal_long_run_sigma_within_5_percent(kaimal_run):
    spec, x = kaimal_run
    np.testing.assert_allclose(x.std(axis=(0, 1)), spec.turbulence_sigma(), rtol=0.05)


# ----------------------------------------------------------- turbulence in the env
TURBULENT = """
name = "turbulent-heading"
duration = {duration}
trajectory = "circle"
[wind]
heading_deg = {heading}
base = 5.0
[[wind.gust]]
start = 0.5
period = 1.5
amplitude = 3.0
[wind.random]
amplitude = 1.0
omega = 2.0
[wind.turbulence]
model = "{model}"
"""


@pytest.mark.parametrize(("model", "heading"), [("dryden", 35.0), ("kaimal", -120.0)])
def test_episode_wind_is_mean_along_heading_plus_turbulence_in_its_frame(
    write_toml, model, heading
):
    """info["wind_velocity"] over a whole episode = (V(t) + u) d̂ + v ĉ + w e_z, with V(t)
    from the paper's formulas, d̂ = (cos ψ, sin ψ, 0), ĉ = (−sin ψ, cos ψ, 0), and (u, v, w)
    the turbulence series of the env's own seeded draws."""
    path = write_toml(TURBULENT.format(duration=3.0, heading=heading, model=model))
    env = gym.make("CableRobot-v0", scenario=str(path), action_mode="wrench")
    seed = 17
    obs, info = env.reset(seed=seed)
    scenario = env.unwrapped.scenario
    steps = scenario.steps
    # The env's draws at reset: R, φ_n, then the turbulence (no sensor noise here).
    rng, _ = seeding.np_random(seed)
    r, phase = rng.uniform(-1.0, 1.0), rng.uniform(0.0, 2 * np.pi)
    turb = simulate_turbulence(scenario.wind, DT, steps + 1, rng)[0]  # nodes 0 … steps
    winds = [info["wind_velocity"].copy()]
    for _ in range(steps):  # a PD loop keeps the payload in the frame all episode
        o = cable_env.decode_observation(obs)
        force = 5.0 * (o["ref_acceleration"] + 40.0 * o["error"] + 12.0 * o["error_rate"])
        obs, _, terminated, truncated, info = env.step((force / 200.0).astype(np.float32))
        winds.append(info["wind_velocity"].copy())
        assert not terminated
    assert truncated
    t = DT * np.arange(steps + 1)
    gust = np.where((t >= 0.5) & (t <= 2.0), 1.5 * (1 - np.cos(2 * np.pi * (t - 0.5) / 1.5)), 0.0)
    v_mean = 5.0 + gust + r * np.cos(2.0 * t + phase)
    psi = math.radians(heading)
    d = np.array([math.cos(psi), math.sin(psi), 0.0])
    c = np.array([-math.sin(psi), math.cos(psi), 0.0])
    expected = (v_mean + turb[:, 0])[:, None] * d + turb[:, 1:2] * c + turb[:, 2:3] * [0, 0, 1]
    np.testing.assert_allclose(np.array(winds), expected, rtol=0, atol=1e-9)
    assert turb.std(axis=0).min() > 0.05  # the turbulence is really there, on every axis


@pytest.mark.parametrize("model", ["dryden", "kaimal"])
def test_vector_env_turbulence_equals_single_envs_through_autoresets(write_toml, model):
    path = str(write_toml(TURBULENT.format(duration=0.37, heading=70.0, model=model)))
    n, seed = 3, 40
    venv = gym.make_vec(
        "CableRobot-v0", num_envs=n, vectorization_mode="vector_entry_point", scenario=path
    )
    singles = [gym.make("CableRobot-v0", scenario=path) for _ in range(n)]
    _, vinfo = venv.reset(seed=seed)
    for i, env in enumerate(singles):
        env.reset(seed=seed + i)
    restart = np.zeros(n, dtype=bool)
    resets = 0
    action = np.full((n, 4), -0.78, dtype=np.float32)
    for _ in range(150):  # several episodes each, past a noise-block refill
        _, _, _, _, vinfo = venv.step(action)
        for i, env in enumerate(singles):
            if restart[i]:  # the vector env's next-step autoreset
                _, info = env.reset()
                term = trunc = False
                resets += 1
            else:
                _, _, term, trunc, info = env.step(action[i])
            np.testing.assert_array_equal(vinfo["wind_velocity"][i], info["wind_velocity"])
            np.testing.assert_array_equal(vinfo["q"][i], info["q"])
            restart[i] = term or trunc
    assert resets >= 3 * n


@pytest.mark.parametrize("scenario", ["kaimal-crosswind", "dryden-breeze"])
def test_turbulent_env_pickles_and_repeats_with_its_seed(scenario):
    def run(env, steps):
        return np.array(
            [
                env.step(np.full(4, -0.78, dtype=np.float32))[4]["wind_velocity"]
                for _ in range(steps)
            ]
        )

    env = gym.make("CableRobot-v0", scenario=scenario)
    env.reset(seed=3)
    run(env, 130)  # past a noise-block refill
    copy = pickle.loads(pickle.dumps(env))
    np.testing.assert_array_equal(run(env, 120), run(copy, 120))
    a, b = (
        gym.make("CableRobot-v0", scenario=scenario),
        gym.make("CableRobot-v0", scenario=scenario),
    )
    a.reset(seed=8)
    b.reset(seed=8)
    np.testing.assert_array_equal(run(a, 50), run(b, 50))
    b.reset(seed=9)
    a.reset(seed=8)
    assert np.abs(run(a, 50) - run(b, 50)).max() > 1e-3


def test_env_turbulence_statistics_across_robots():
    envs = gym.make_vec(
        "CableRobot-v0",
        num_envs=64,
        vectorization_mode="vector_entry_point",
        scenario="dryden-severe",
    )
    envs.reset(seed=0)
    samples = []
    action = np.full((64, 4), -0.78)
    for _ in range(300):
        _, _, _, _, info = envs.step(action)
        samples.append(info["wind_velocity"].copy())
    w = np.array(samples)  # (300, 64, 3); wind along +x, so z is the vertical turbulence
    sigma_w = mil_sigma(45 * KT)[2]
    # Stationary start: the spread across robots at any time is σ.
    assert abs(w[:, :, 2].std() / sigma_w - 1) < 0.1
    assert np.abs(w[:, 0, 2] - w[:, 1, 2]).max() > 0.1  # different seeds, different wind


def test_random_component_differs_between_seeds_and_repeats_within():
    def first_winds(seed):
        env = gym.make("CableRobot-v0", scenario="paper")
        env.reset(seed=seed)
        return np.array(
            [env.step(np.full(4, -0.78, dtype=np.float32))[4]["wind_speed"] for _ in range(50)]
        )

    a, b, c = first_winds(0), first_winds(0), first_winds(1)
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 1e-3


def test_wind_samples_of_a_step_equal_the_wind_at_each_sample_time():
    """The kernel's fast per-step sampling (windows, rotations, interpolated turbulence)
    against the pointwise wind, for steps that start before, inside and after each
    component's window, including gust and ramp starts that fall inside a step."""
    from cable_env.sim.wind import fill_wind_samples, wind_velocity_one

    spec = WindSpec(
        base=5.0,
        heading_deg=30.0,
        heading_rate_deg_s=2.0,
        gusts=(Gust(4.003, 3.0, 6.0), Gust(9.0, 1.0, 2.0)),
        ramp=Ramp(10.004, 13.0, 3.0, 4.0),
        random=RandomWind(1.0, 2.0),
        eog=ExtremeOperatingGust(start=2.006, amplitude=3.0, period=2.5),
    )
    dt, nsub = 0.01, 10
    h = dt / nsub
    for turn in (True, False):
        w = (
            spec.encode(dt, nsub)
            if turn
            else replace(spec, heading_rate_deg_s=0.0).encode(dt, nsub)
        )
        w[L.W_RAND_AMP], w[L.W_RAND_PHASE] = 0.7, 0.3  # a reset's draw
        rng = np.random.default_rng(int(turn))
        starts = [0.0, 1.995, 2.0, 2.005, 4.0, 4.005, 7.0, 7.002, 9.0, 10.0, 10.003, 16.0, 26.0]
        for t0 in starts + list(rng.uniform(0.0, 30.0, 40)):
            turb0, turb1 = rng.normal(0.0, 1.0, 3), rng.normal(0.0, 1.0, 3)
            buf = np.empty(3 * (2 * nsub + 1))
            speed = fill_wind_samples(w, t0, h, nsub, dt, turb0, turb1, buf)
            for i in range(2 * nsub + 1):
                t = t0 + i * h / 2
                tu, tv, tw = turb0 + (i * h / 2 / dt) * (turb1 - turb0)
                want = wind_velocity_one(w, t, tu, tv, tw)
                np.testing.assert_allclose(buf[3 * i : 3 * i + 3], want[:3], atol=1e-9)
            assert speed == pytest.approx(want[3], abs=1e-9)


def test_a_ramp_hold_must_not_be_negative():
    with pytest.raises(ValueError, match="hold"):
        Ramp(10.0, 13.0, -0.5, 4.0)


def test_a_ramp_must_peak_after_it_starts():
    with pytest.raises(ValueError, match="peak"):
        Ramp(13.0, 10.0, 3.0, 4.0)


def test_wind_speed_without_a_draw_has_no_random_component():
    spec = WindSpec(base=5.0, gusts=(Gust(4, 3, 6),), random=RandomWind(1.0, 2.0))
    plain = WindSpec(base=5.0, gusts=(Gust(4, 3, 6),))
    np.testing.assert_array_equal(spec.speed(T), plain.speed(T))  # R = 0 until a reset draws it


def test_wind_speed_with_a_draw_and_no_phase_is_the_papers_cosine():
    # paper eq. 4 without a phase: V_r = R V_rmax cos(ω t)
    spec = WindSpec(base=0.0, random=RandomWind(1.0, 2.0))
    np.testing.assert_allclose(spec.speed(T, random_r=0.5), 0.5 * np.cos(2.0 * T), atol=1e-12)
