"""The wind field: the paper's four components plus turbulence and the IEC extreme gust.

Wind velocity at time t (``DESIGN.md`` §2, paper eqs. 1–4):

    V_w(t) = (V(t) + u(t)) d̂(t) + v(t) ĉ(t) + w(t) e_z,
    V(t)   = V_b + Σ V_g(t) + V_r(t) + V_n(t) + V_eog(t),

with heading ψ(t) = ψ_0 + ψ̇ t (the direction the wind blows toward), d̂ = (cos ψ, sin ψ, 0)
and ĉ = (−sin ψ, cos ψ, 0). u, v, w are the along-wind, cross-wind and vertical
turbulence (:class:`Turbulence`), frozen eddies advected at U = max(V_b, 1 m/s), so
T = L/U; their strength follows the scenario's own mean wind V_b. They are produced at
the control-step nodes t_k = k dt and interpolated linearly in between:

- Dryden (MIL-F-8785C): u is first order (an Ornstein–Uhlenbeck process), v and w are
  second order, H(s) ∝ (1 + √3 T s)/(1 + T s)²; each axis is a two-state linear filter
  driven by white noise and discretised exactly (x⁺ = Φ x + G n, G the Cholesky factor of
  the exact discrete covariance), started in its stationary law (:func:`dryden_filter`).
- Kaimal (IEC 61400-1): S(f) = 4 σ² T/(1 + 6 f T)^(5/3), synthesised at reset for the
  whole episode from Gaussian Fourier coefficients and one inverse FFT per axis
  (:func:`kaimal_series`).

The random component draws R ~ U(−1, 1) and φ_n ~ U(0, 2π) once per episode from the
environment's generator: redrawing R every step would make it white noise whose strength
depends on the step size.

Each component is a small frozen dataclass; :class:`WindSpec` composes them and encodes
them into the float row the compiled kernel reads (:mod:`cable_env.layout`). The scalar
``*_speed`` functions are the single implementation of each formula.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from cable_env import layout as L

__all__ = [
    "ExtremeOperatingGust",
    "Gust",
    "Ramp",
    "RandomWind",
    "Turbulence",
    "WindSpec",
    "dryden_filter",
    "kaimal_amplitudes",
    "kaimal_series",
    "simulate_turbulence",
]

KNOT = 0.514444  # m/s
FOOT = 0.3048  # m
TWO_PI = 2.0 * math.pi


# --------------------------------------------------------------------------- formulas
@njit(cache=True, inline="always")
def gust_speed(t, start, period, amplitude):
    """Paper eq. 2: (V_gmax / 2)(1 − cos(2π (t − t1)/T_g)) on [t1, t1 + T_g]."""
    if t < start or t > start + period:
        return 0.0
    return 0.5 * amplitude * (1.0 - math.cos(TWO_PI * (t - start) / period))


@njit(cache=True, inline="always")
def ramp_speed(t, start, peak, hold, amplitude):
    """Paper eq. 3: 0 → V_rmax linearly on [t_r1, t_r2], held until t_r2 + t_r3, then 0."""
    if t < start or t > peak + hold:
        return 0.0
    if t <= peak:
        return amplitude * (t - start) / (peak - start)
    return amplitude


@njit(cache=True, inline="always")
def random_speed(t, amplitude, omega, phase):
    """Paper eq. 4 with R folded into ``amplitude``: V_nmax R cos(ω_n t + φ_n)."""
    return amplitude * math.cos(omega * t + phase)


@njit(cache=True, inline="always")
def eog_speed(t, start, period, amplitude):
    """IEC 61400-1 extreme operating gust: −0.37 V_gust sin(3πτ/T)(1 − cos(2πτ/T))."""
    if t < start or t > start + period:
        return 0.0
    tau = (t - start) / period
    return -0.37 * amplitude * math.sin(3.0 * math.pi * tau) * (1.0 - math.cos(TWO_PI * tau))


@njit(cache=True, inline="always")
def _speed_without_random(w, t):
    v = w[L.W_BASE]
    for g in range(int(w[L.W_NGUST])):
        c = L.W_GUST + 3 * g
        v += gust_speed(t, w[c], w[c + 1], w[c + 2])
    if w[L.W_RAMP_AMP] != 0.0:
        v += ramp_speed(t, w[L.W_RAMP_START], w[L.W_RAMP_PEAK], w[L.W_RAMP_HOLD], w[L.W_RAMP_AMP])
    if w[L.W_EOG_AMP] != 0.0:
        v += eog_speed(t, w[L.W_EOG_START], w[L.W_EOG_PERIOD], w[L.W_EOG_AMP])
    return v


@njit(cache=True)
def wind_speed_one(w, t):
    """V(t) of one wind row, m/s (turbulence excluded)."""
    v = _speed_without_random(w, t)
    if w[L.W_RAND_AMP] != 0.0:
        v += random_speed(t, w[L.W_RAND_AMP], w[L.W_RAND_OMEGA], w[L.W_RAND_PHASE])
    return v


@njit(cache=True)
def wind_velocity_one(w, t, tu, tv, tw):
    """(V_wx, V_wy, V_wz, V) at time t given the turbulence (tu, tv, tw) there."""
    v = wind_speed_one(w, t)
    psi = w[L.W_HEADING] + w[L.W_TURN] * t
    c = math.cos(psi)
    s = math.sin(psi)
    along = v + tu
    return along * c - tv * s, along * s + tv * c, tw, v


@njit(cache=True, inline="always")
def fill_wind_samples(w, t0, h, nsub, dt, turb0, turb1, buf):
    """Wind velocity at t0 + i h/2, i = 0 … 2 nsub, into ``buf`` [3 i + axis] (flat).

    The turbulence goes linearly from ``turb0`` at t0 to ``turb1`` at t0 + dt. Same
    values as :func:`wind_velocity_one` at each sample time (to rounding), computed
    faster: a gust, ramp or extreme gust is evaluated only at samples inside its window,
    the random component's cosine advances by exact rotations and a constant heading is
    read from the row. Returns V(t) at the last sample (turbulence excluded).
    """
    hh = 0.5 * h
    n = 2 * nsub + 1
    t_end = t0 + hh * (n - 1)
    # Values read inside the loops are copied to locals first: ``buf`` might alias the
    # rows they come from, which would force a reload after every store.
    base = w[L.W_BASE]
    for i in range(n):  # V(t) without turbulence, accumulated in the x slots
        buf[3 * i] = base
    for g in range(int(w[L.W_NGUST])):
        c = L.W_GUST + 3 * g
        if w[c] <= t_end and w[c] + w[c + 1] >= t0:
            for i in range(n):
                buf[3 * i] += gust_speed(t0 + hh * i, w[c], w[c + 1], w[c + 2])
    if (
        w[L.W_RAMP_AMP] != 0.0
        and w[L.W_RAMP_START] <= t_end
        and (w[L.W_RAMP_PEAK] + w[L.W_RAMP_HOLD] >= t0)
    ):
        for i in range(n):
            buf[3 * i] += ramp_speed(
                t0 + hh * i, w[L.W_RAMP_START], w[L.W_RAMP_PEAK], w[L.W_RAMP_HOLD], w[L.W_RAMP_AMP]
            )
    if (
        w[L.W_EOG_AMP] != 0.0
        and w[L.W_EOG_START] <= t_end
        and (w[L.W_EOG_START] + w[L.W_EOG_PERIOD] >= t0)
    ):
        for i in range(n):
            buf[3 * i] += eog_speed(
                t0 + hh * i, w[L.W_EOG_START], w[L.W_EOG_PERIOD], w[L.W_EOG_AMP]
            )
    amp = w[L.W_RAND_AMP]
    if amp != 0.0:  # cos(ω t + φ) from t0 on, by exact rotations of ω h/2
        arg = w[L.W_RAND_OMEGA] * t0 + w[L.W_RAND_PHASE]
        rc, rs = math.cos(arg), math.sin(arg)
        dc, ds = w[L.W_RAND_DC], w[L.W_RAND_DS]
        for i in range(n):
            buf[3 * i] += amp * rc
            rc, rs = rc * dc - rs * ds, rs * dc + rc * ds
    speed = buf[3 * (n - 1)]
    # Turbulence, interpolated linearly over the control step, and the heading.
    step = hh / dt
    u0, v0, w0 = turb0[0], turb0[1], turb0[2]
    du, dv, dw = turb1[0] - u0, turb1[1] - v0, turb1[2] - w0
    turn = w[L.W_TURN]
    c, s = w[L.W_COS_HEADING], w[L.W_SIN_HEADING]
    psi0 = w[L.W_HEADING] + turn * t0
    for i in range(n):
        f = step * i
        if turn != 0.0:
            c, s = math.cos(psi0 + turn * hh * i), math.sin(psi0 + turn * hh * i)
        along = buf[3 * i] + u0 + f * du
        tv = v0 + f * dv
        buf[3 * i] = along * c - tv * s
        buf[3 * i + 1] = along * s + tv * c
        buf[3 * i + 2] = w0 + f * dw
    return speed


@njit(cache=True, inline="always")
def turbulence_step_one(w, x, noise, x_next, out):
    """Turbulence (u, v, w) at the next control-step node into ``out``, m/s.

    TURB_FILTER: per axis, the exact discrete step of its two-state filter from state
    ``x`` (6 floats) with the standard normals ``noise``, x⁺ = Φ x + G n, written to
    ``x_next``; ``out`` is C x⁺. TURB_SERIES: ``noise`` holds the node's values already.
    Without turbulence every coefficient is zero and so is ``out``.
    """
    if w[L.W_TURB_KIND] == L.TURB_SERIES:
        for j in range(3):
            out[j] = noise[j]
        return
    for j in range(3):
        f = L.W_TURB_FILTER + L.TF_SIZE * j
        x1, x2 = x[2 * j], x[2 * j + 1]
        n1, n2 = noise[2 * j], noise[2 * j + 1]
        y1 = w[f + L.TF_PHI] * x1 + w[f + L.TF_PHI + 1] * x2 + w[f + L.TF_CHOL] * n1
        y2 = (
            w[f + L.TF_PHI + 2] * x1
            + w[f + L.TF_PHI + 3] * x2
            + w[f + L.TF_CHOL + 1] * n1
            + w[f + L.TF_CHOL + 2] * n2
        )
        x_next[2 * j], x_next[2 * j + 1] = y1, y2
        out[j] = w[f + L.TF_OUT] * y1 + w[f + L.TF_OUT + 1] * y2


@njit(cache=True, inline="always")
def turbulence_start_one(w, noise, x, out):
    """Turbulence at node 0: the filter state drawn from its stationary law, x = S n.

    TURB_SERIES: ``noise`` holds the node's values. Writes the state ``x`` and (u, v, w).
    """
    if w[L.W_TURB_KIND] == L.TURB_SERIES:
        for j in range(3):
            out[j] = noise[j]
            x[2 * j] = x[2 * j + 1] = 0.0
        return
    for j in range(3):
        f = L.W_TURB_FILTER + L.TF_SIZE * j
        n1, n2 = noise[2 * j], noise[2 * j + 1]
        y1 = w[f + L.TF_START] * n1
        y2 = w[f + L.TF_START + 1] * n1 + w[f + L.TF_START + 2] * n2
        x[2 * j], x[2 * j + 1] = y1, y2
        out[j] = w[f + L.TF_OUT] * y1 + w[f + L.TF_OUT + 1] * y2


@njit(cache=True)
def _speed_series(w, t, out):
    for i in range(t.shape[0]):
        out[i] = wind_speed_one(w, t[i])


@njit(cache=True)
def _turbulence_chains(w, noise, stationary_start, out):
    x = np.zeros(6)
    x_next = np.zeros(6)
    for c in range(noise.shape[0]):
        x[:] = 0.0
        out[c, 0, :] = 0.0
        if stationary_start:
            turbulence_start_one(w, noise[c, 0], x, out[c, 0])
        for k in range(1, noise.shape[1]):
            turbulence_step_one(w, x, noise[c, k], x_next, out[c, k])
            x[:] = x_next


# ------------------------------------------------------------------ turbulence filters
def _exp_moments(b: float, tau: float) -> tuple[float, float, float]:
    """∫₀^τ s^k e^(−b s) ds for k = 0, 1, 2, accurate to rounding for any b τ ≥ 0.

    The closed forms cancel badly when b τ is small (a 10 ms step against a 13 s time
    constant), so there the power series τ^(k+1) Σ (−bτ)^n / (n! (n + k + 1)) is used.
    """
    x = b * tau
    if x < 0.5:
        acc = [0.0, 0.0, 0.0]
        term = 1.0
        for n in range(40):  # (1/2)^40 / 40! is far below rounding
            for k in range(3):
                acc[k] += term / (n + k + 1)
            term *= -x / (n + 1)
        return acc[0] * tau, acc[1] * tau**2, acc[2] * tau**3
    e = math.exp(-x)
    return (
        -math.expm1(-x) / b,
        (1.0 - e * (1.0 + x)) / b**2,
        (2.0 - e * (x * x + 2.0 * x + 2.0)) / b**3,
    )


def _chol2(a11: float, a21: float, a22: float) -> tuple[float, float, float]:
    g11 = math.sqrt(a11)
    g21 = a21 / g11
    return g11, g21, math.sqrt(max(a22 - g21 * g21, 0.0))


def dryden_filter(sigma: float, time_constant: float, dt: float, order: int) -> np.ndarray:
    """One axis's TF_SIZE filter coefficients (see :mod:`cable_env.layout`).

    ``order`` 1 (Dryden u): the Ornstein–Uhlenbeck process with spectrum
    S(f) = 4 σ² T / (1 + (2π f T)²), x⁺ = a x + σ √(1 − a²) n, a = e^(−dt/T).

    ``order`` 2 (Dryden v, w): H(s) = σ √T (1 + √3 T s)/(1 + T s)², one-sided spectrum
    S(f) = 2 σ² T (1 + 3 (2π f T)²)/(1 + (2π f T)²)², i.e. MIL-F-8785C's
    Φ(Ω) = σ² (L/π)(1 + 3 L²Ω²)/(1 + L²Ω²)² at Ω = 2π f/U, T = L/U. Realised as two
    cascaded lags, ż₂ = −z₂/T + n(t), ż₁ = −z₁/T + z₂ (A the Jordan block of −1/T),
    output σ √T ((1 − √3) z₁/T² + √3 z₂/T). Exactly discretised: Φ = e^(A dt) =
    e^(−dt/T) [[1, dt], [0, 1]] and Q_d = ∫₀^dt e^(As) B Bᵀ e^(Aᵀs) ds =
    [[M₂, M₁], [M₁, M₀]], M_k = ∫₀^dt s^k e^(−2s/T) ds; stationary covariance
    P = [[T³/4, T²/4], [T²/4, T/2]].
    """
    row = np.zeros(L.TF_SIZE)
    if sigma == 0.0 or not math.isfinite(time_constant):
        return row
    T = time_constant
    if order == 1:
        a = math.exp(-dt / T)
        row[L.TF_PHI] = a
        row[L.TF_CHOL] = sigma * math.sqrt(-math.expm1(-2.0 * dt / T))  # σ √(1 − a²)
        row[L.TF_OUT] = 1.0
        row[L.TF_START] = sigma
        return row
    a = math.exp(-dt / T)
    row[L.TF_PHI : L.TF_PHI + 4] = (a, a * dt, 0.0, a)
    m0, m1, m2 = _exp_moments(2.0 / T, dt)
    row[L.TF_CHOL : L.TF_CHOL + 3] = _chol2(m2, m1, m0)
    k = sigma * math.sqrt(T)
    row[L.TF_OUT : L.TF_OUT + 2] = (k * (1.0 - math.sqrt(3.0)) / T**2, k * math.sqrt(3.0) / T)
    row[L.TF_START : L.TF_START + 3] = _chol2(T**3 / 4.0, T**2 / 4.0, T / 2.0)
    return row


# --------------------------------------------------------------- Kaimal: spectral synthesis
def kaimal_variance_below(sigma: float, time_constant: float, f: np.ndarray) -> np.ndarray:
    """∫₀^f S(f') df' of S(f) = 4 σ² T/(1 + 6 f T)^(5/3), i.e. σ² (1 − (1 + 6 f T)^(−2/3))."""
    return sigma**2 * (1.0 - (1.0 + 6.0 * time_constant * np.asarray(f)) ** (-2.0 / 3.0))


def synthesis_length(nodes: int) -> int:
    """FFT length of an episode of ``nodes`` samples: a power of two ≥ 2 nodes.

    Twice the episode, so its last node is not tied to its first by the periodicity.
    """
    return max(2, 1 << (2 * int(nodes) - 1).bit_length())


def kaimal_amplitudes(
    sigma: np.ndarray, time_constants: np.ndarray, dt: float, nodes: int
) -> np.ndarray:
    """Fourier amplitudes (3, M/2 + 1) of an episode of ``nodes`` samples at step ``dt``.

    Bin k of the M-point inverse real FFT stands for frequencies within Δf/2 of k Δf,
    Δf = 1/(M dt), and gets exactly the variance the Kaimal spectrum puts there (its
    integral over the bin, in closed form), so Σ var = ∫₀^(f_N) S df. The zero bin is the
    content below Δf/2 (a random offset over the episode, as slower eddies look over
    ``M dt``); what lies above the Nyquist frequency f_N (under 3 % of σ² at dt = 10 ms
    for U ≥ 5 m/s) is left out.
    """
    m = synthesis_length(nodes)
    df = 1.0 / (m * dt)
    k = np.arange(m // 2 + 1)
    lo = np.maximum(k - 0.5, 0.0) * df
    hi = np.minimum(k + 0.5, m / 2) * df
    amp = np.zeros((3, k.size))
    for j in range(3):
        if sigma[j] == 0.0 or not math.isfinite(time_constants[j]):
            continue
        var = kaimal_variance_below(sigma[j], time_constants[j], hi) - kaimal_variance_below(
            sigma[j], time_constants[j], lo
        )
        amp[j] = 0.5 * m * np.sqrt(np.maximum(var, 0.0))
    # irfft: x_n = (1/M)(X_0 + 2 Re Σ X_k e^(2πikn/M) + X_{M/2} (−1)^n); a complex bin
    # X_k = (M/2) √var (a + ib) then has variance var, a real end bin needs M √var.
    amp[:, 0] *= 2.0
    amp[:, -1] *= 2.0
    return amp


def kaimal_series(amplitudes: np.ndarray, nodes: int, rng: np.random.Generator) -> np.ndarray:
    """One episode of Kaimal turbulence at the nodes, (nodes, 3) m/s, drawn from ``rng``.

    Gaussian Fourier coefficients (a + ib) scaled by ``amplitudes`` (from
    :func:`kaimal_amplitudes`), one inverse real FFT per axis. Draws (3, M/2 + 1, 2)
    standard normals; the imaginary parts of the zero and Nyquist bins are unused.
    """
    m = 2 * (amplitudes.shape[1] - 1)
    z = rng.standard_normal((3, amplitudes.shape[1], 2))
    coeff = amplitudes * (z[..., 0] + 1j * z[..., 1])
    coeff[:, 0] = coeff[:, 0].real
    coeff[:, -1] = coeff[:, -1].real
    return np.ascontiguousarray(np.fft.irfft(coeff, n=m, axis=1)[:, :nodes].T)


# ------------------------------------------------------------------------- components
def _check(ok: bool, owner: str, name: str, message: str) -> None:
    if not ok:
        raise ValueError(f"{owner}.{name}: {message}")


def _finite(value: float) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


@dataclass(frozen=True)
class Gust:
    """A (1 − cos) gust (paper eq. 2): ``amplitude`` m/s at its peak, ``period`` s long."""

    start: float  # t1, s
    period: float  # T_g, s
    amplitude: float  # V_gmax, m/s

    def __post_init__(self) -> None:
        for name in ("start", "period", "amplitude"):
            _check(_finite(getattr(self, name)), "Gust", name, "must be a finite number")
        _check(self.period > 0, "Gust", "period", "must be positive")

    def speed(self, t: np.ndarray) -> np.ndarray:
        """V_g(t), m/s."""
        return WindSpec(base=0.0, gusts=(self,)).speed(t)


@dataclass(frozen=True)
class Ramp:
    """A linear ramp (paper eq. 3): 0 at ``start``, ``amplitude`` at ``peak``, held ``hold`` s."""

    start: float  # t_r1, s
    peak: float  # t_r2, s
    hold: float  # t_r3, s
    amplitude: float  # V_rmax, m/s

    def __post_init__(self) -> None:
        for name in ("start", "peak", "hold", "amplitude"):
            _check(_finite(getattr(self, name)), "Ramp", name, "must be a finite number")
        _check(self.peak > self.start, "Ramp", "peak", f"must be after start = {self.start}")
        _check(self.hold >= 0, "Ramp", "hold", "must be non-negative")

    def speed(self, t: np.ndarray) -> np.ndarray:
        """V_r(t), m/s."""
        return WindSpec(base=0.0, ramp=self).speed(t)


@dataclass(frozen=True)
class RandomWind:
    """The random component (paper eq. 4): V_nmax R cos(ω_n t + φ_n), R and φ_n per episode."""

    amplitude: float  # V_nmax, m/s
    omega: float  # ω_n, rad/s

    def __post_init__(self) -> None:
        for name in ("amplitude", "omega"):
            _check(_finite(getattr(self, name)), "RandomWind", name, "must be a finite number")
        _check(self.amplitude >= 0, "RandomWind", "amplitude", "must be non-negative")

    def speed(self, t: np.ndarray, r: float, phase: float) -> np.ndarray:
        """V_n(t) for the episode draw (R = ``r``, φ_n = ``phase``), m/s."""
        return WindSpec(base=0.0, random=self).speed(t, random_r=r, random_phase=phase)


@dataclass(frozen=True)
class ExtremeOperatingGust:
    """IEC 61400-1 extreme operating gust of magnitude ``amplitude`` (V_gust), from ``start``."""

    start: float  # s
    amplitude: float  # V_gust, m/s
    period: float = 10.5  # T, s (IEC 61400-1)

    def __post_init__(self) -> None:
        for name in ("start", "amplitude", "period"):
            _check(
                _finite(getattr(self, name)),
                "ExtremeOperatingGust",
                name,
                "must be a finite number",
            )
        _check(self.period > 0, "ExtremeOperatingGust", "period", "must be positive")

    def speed(self, t: np.ndarray) -> np.ndarray:
        """V_eog(t), m/s."""
        return WindSpec(base=0.0, eog=self).speed(t)


TURBULENCE_MODELS = ("dryden", "kaimal", "none")
INTENSITIES = ("light", "moderate", "severe")
DRYDEN_W20_KT = {"light": 15.0, "moderate": 30.0, "severe": 45.0}  # MIL-F-8785C, kt
KAIMAL_IREF = {"light": 0.12, "moderate": 0.14, "severe": 0.16}  # IEC classes C, B, A
BASE_TOLERANCE = 0.05  # m/s: how far a file's base may sit from its Dryden class's W20


def dryden_height_factor(height: float) -> float:
    """(0.177 + 0.000823 h)^0.4 with h in feet: σ_w / σ_u of MIL-F-8785C at low altitude."""
    return (0.177 + 0.000823 * height / FOOT) ** 0.4


@dataclass(frozen=True)
class Turbulence:
    """Turbulence of a named model at ``height`` metres, coherent with the mean wind.

    The strength is set by at most one of ``intensity`` and ``w20``:

    - ``intensity`` a class name, ``light`` / ``moderate`` / ``severe``. For Dryden the
      class *is* a wind: W20 = 15 / 30 / 45 kt (7.72 / 15.43 / 23.15 m/s), and the mean
      wind V_b of the scenario must be that W20 (:attr:`class_mean_wind`; a scenario file
      that names a class gets it as its default ``base``). For Kaimal it is the IEC
      turbulence category I_ref = 0.12 / 0.14 / 0.16 (classes C / B / A), which the
      standard applies at any mean wind.
    - ``intensity`` a number: the turbulence intensity σ_u / V_b (σ_1 / V_b for Kaimal),
      the other axes in the model's own ratios.
    - ``w20`` (Dryden only): the wind at 20 ft, m/s, that sets σ_w = 0.1 W20.
    - neither: Dryden takes W20 = V_b, the scenario's own mean wind; Kaimal class B.

    Models:

    - ``dryden``: MIL-F-8785C low-altitude model. σ_w = 0.1 W20, σ_u = σ_v = σ_w/(0.177 +
      0.000823 h)^0.4, L_u = L_v = h/(0.177 + 0.000823 h)^1.2, L_w = h (h in feet). At
      10 m: L_u ≈ 67 m, L_w = 10 m, σ_u = 1.89 σ_w, so the classes give σ_u ≈ 1.46 /
      2.91 / 4.37 m/s. u has the first-order spectrum, v and w the second-order one.
    - ``kaimal``: IEC 61400-1 normal turbulence model, σ_1 = I_ref (0.75 V_b + 5.6 m/s),
      σ_2 = 0.8 σ_1, σ_3 = 0.5 σ_1, integral lengths 8.1, 2.7, 0.66 × Λ_1 with
      Λ_1 = 0.7 min(h, 60 m), spectrum S(f) = 4 σ² (L/U)/(1 + 6 f L/U)^(5/3).

    The class W20 is taken as the scenario's base wind itself, not carried from 20 ft to
    ``height`` along a log profile: the payload's references lie between 3.5 and 6.5 m,
    around the 6.1 m where W20 is defined, so the wind at 20 ft is the wind it meets (the
    MIL-HDBK-1797 log profile would add 10 % at 10 m, a height it never reaches).
    """

    model: str = "dryden"
    intensity: str | float | None = None  # class name, or σ_u / V_b (dimensionless)
    height: float = 10.0  # m above ground, sets L and the σ_u/σ_w ratio
    w20: float | None = None  # m/s, wind at 20 ft (Dryden only)

    def __post_init__(self) -> None:
        _check(
            self.model in TURBULENCE_MODELS,
            "Turbulence",
            "model",
            f"must be one of {', '.join(TURBULENCE_MODELS)}, got {self.model!r}",
        )
        if isinstance(self.intensity, str):
            _check(
                self.intensity in INTENSITIES,
                "Turbulence",
                "intensity",
                f"must be one of {', '.join(INTENSITIES)} or a number (σ_u/U), "
                f"got {self.intensity!r}",
            )
        elif self.intensity is not None:
            _check(
                _finite(self.intensity) and 0.0 <= self.intensity <= 1.0,
                "Turbulence",
                "intensity",
                f"a turbulence intensity σ_u/U must lie in [0, 1], got {self.intensity!r}",
            )
        if self.w20 is not None:
            _check(
                _finite(self.w20) and self.w20 >= 0.0,
                "Turbulence",
                "w20",
                f"must be a non-negative number of m/s, got {self.w20!r}",
            )
            _check(
                self.model == "dryden",
                "Turbulence",
                "w20",
                f"applies to model = 'dryden' only, not {self.model!r}",
            )
            _check(
                self.intensity is None,
                "Turbulence",
                "w20",
                "set either intensity or w20, not both",
            )
        _check(
            _finite(self.height) and self.height > 0,
            "Turbulence",
            "height",
            "must be a positive number",
        )

    @property
    def class_mean_wind(self) -> float | None:
        """The mean wind a named Dryden class belongs to (its W20), m/s; else None."""
        if self.model == "dryden" and isinstance(self.intensity, str):
            return DRYDEN_W20_KT[self.intensity] * KNOT
        return None

    def sigma(self, mean_wind: float) -> np.ndarray:
        """Standard deviations (σ_u, σ_v, σ_w), m/s, for the mean wind V_b (m/s)."""
        u = abs(mean_wind)
        if self.model == "dryden":
            ratio = dryden_height_factor(self.height)  # σ_w / σ_u
            if isinstance(self.intensity, str) or self.intensity is None:
                w20 = self.class_mean_wind if self.intensity is not None else self.w20
                sigma_w = 0.1 * (u if w20 is None else w20)
                sigma_u = sigma_w / ratio
            else:
                sigma_u = self.intensity * u
                sigma_w = sigma_u * ratio
            return np.array([sigma_u, sigma_u, sigma_w])
        if self.model == "kaimal":
            if isinstance(self.intensity, (int, float)):
                s1 = self.intensity * u
            else:
                s1 = KAIMAL_IREF[self.intensity or "moderate"] * (0.75 * u + 5.6)
            return np.array([s1, 0.8 * s1, 0.5 * s1])
        return np.zeros(3)

    def length_scales(self) -> np.ndarray:
        """Integral length scales (L_u, L_v, L_w), m."""
        if self.model == "dryden":
            h_ft = self.height / FOOT
            lu = h_ft / (0.177 + 0.000823 * h_ft) ** 1.2 * FOOT
            return np.array([lu, lu, self.height])
        lam = 0.7 * min(self.height, 60.0)
        return np.array([8.1 * lam, 2.7 * lam, 0.66 * lam])


@dataclass(frozen=True)
class WindSpec:
    """A whole wind field: base wind along a (possibly turning) heading plus components."""

    base: float = 0.0  # V_b, m/s (paper eq. 1; the paper's scenarios use 5 m/s)
    heading_deg: float = 0.0  # ψ_0, direction the wind blows toward, degrees from +x
    heading_rate_deg_s: float = 0.0  # ψ̇, degrees per second (turning wind)
    gusts: tuple[Gust, ...] = field(default_factory=tuple)
    ramp: Ramp | None = None
    random: RandomWind | None = None
    turbulence: Turbulence | None = None
    eog: ExtremeOperatingGust | None = None

    def __post_init__(self) -> None:
        for name in ("base", "heading_deg", "heading_rate_deg_s"):
            _check(_finite(getattr(self, name)), "WindSpec", name, "must be a finite number")
        object.__setattr__(self, "gusts", tuple(self.gusts))
        _check(
            len(self.gusts) <= L.MAX_GUSTS,
            "WindSpec",
            "gusts",
            f"at most {L.MAX_GUSTS} gusts are supported, got {len(self.gusts)}",
        )
        w20 = self.turbulence.class_mean_wind if self.turbulence is not None else None
        if w20 is not None:  # a named Dryden class is a wind speed, not a free setting
            _check(
                abs(self.base - w20) <= BASE_TOLERANCE,
                "WindSpec",
                "base",
                f"{self.base:g} m/s does not belong to Dryden intensity "
                f"{self.turbulence.intensity!r}, whose mean wind is W20 = {w20:.2f} m/s; "
                "leave base out, or give the intensity as a number (σ_u/U) or as w20",
            )

    @property
    def mean_speed(self) -> float:
        """U = max(V_b, 1 m/s), the speed that advects the turbulence."""
        return max(self.base, 1.0)

    @property
    def turbulent(self) -> bool:
        return self.turbulence is not None and self.turbulence.model != "none"

    def turbulence_sigma(self) -> np.ndarray:
        """(σ_u, σ_v, σ_w), m/s; zeros without turbulence."""
        if not self.turbulent:
            return np.zeros(3)
        return self.turbulence.sigma(self.base)

    def turbulence_time_constants(self) -> np.ndarray:
        """T = L/U per axis, s; infinite without turbulence."""
        if not self.turbulent:
            return np.full(3, np.inf)
        return self.turbulence.length_scales() / self.mean_speed

    def encode(self, dt: float, substeps: int = 10) -> np.ndarray:
        """The kernel's wind row for control step ``dt`` split into ``substeps`` RK4 steps.

        The random draw is left at R = 0; the environment sets it at each reset.
        """
        w = np.zeros(L.W_SIZE)
        w[L.W_BASE] = self.base
        w[L.W_HEADING] = math.radians(self.heading_deg)
        w[L.W_COS_HEADING] = math.cos(w[L.W_HEADING])
        w[L.W_SIN_HEADING] = math.sin(w[L.W_HEADING])
        w[L.W_TURN] = math.radians(self.heading_rate_deg_s)
        w[L.W_RAND_DC] = 1.0
        if self.random is not None:
            w[L.W_RAND_MAX] = self.random.amplitude
            w[L.W_RAND_OMEGA] = self.random.omega
            half = 0.5 * dt / substeps
            w[L.W_RAND_DC] = math.cos(self.random.omega * half)
            w[L.W_RAND_DS] = math.sin(self.random.omega * half)
        if self.ramp is not None:
            r = self.ramp
            w[L.W_RAMP_START : L.W_RAMP_AMP + 1] = (r.start, r.peak, r.hold, r.amplitude)
        if self.eog is not None:
            w[L.W_EOG_START : L.W_EOG_AMP + 1] = (
                self.eog.start,
                self.eog.period,
                self.eog.amplitude,
            )
        sigma = self.turbulence_sigma()
        w[L.W_TURB_SIGMA : L.W_TURB_SIGMA + 3] = sigma
        if self.turbulent:
            times = self.turbulence_time_constants()
            if self.turbulence.model == "kaimal":
                w[L.W_TURB_KIND] = L.TURB_SERIES
            else:  # Dryden: u first order, v and w second order
                w[L.W_TURB_KIND] = L.TURB_FILTER
                for j, order in enumerate((1, 2, 2)):
                    f = L.W_TURB_FILTER + L.TF_SIZE * j
                    w[f : f + L.TF_SIZE] = dryden_filter(sigma[j], times[j], dt, order)
        w[L.W_NGUST] = len(self.gusts)
        for g, gust in enumerate(self.gusts):
            c = L.W_GUST + 3 * g
            w[c : c + 3] = (gust.start, gust.period, gust.amplitude)
        return w

    def speed(self, t: np.ndarray, random_r: float = 0.0, random_phase: float = 0.0) -> np.ndarray:
        """V(t) along the heading for an episode's random draw, m/s (no turbulence)."""
        row = self.encode(0.01)
        row[L.W_RAND_AMP] = row[L.W_RAND_MAX] * random_r
        row[L.W_RAND_PHASE] = random_phase
        t = np.atleast_1d(np.asarray(t, dtype=float))
        out = np.empty(t.shape[0])
        _speed_series(row, np.ascontiguousarray(t), out)
        return out


def simulate_turbulence(
    spec: WindSpec,
    dt: float,
    steps: int,
    rng: np.random.Generator,
    chains: int = 1,
    stationary_start: bool = True,
) -> np.ndarray:
    """The turbulence (u, v, w) at ``steps`` control-step nodes, shape (chains, steps, 3), m/s.

    Node k is t = k dt. The environment's own primitives and draws: Dryden steps the
    compiled filter of :func:`turbulence_step_one` with (steps, 6) standard normals per
    chain, row 0 drawing the stationary start (or, without ``stationary_start``, unused
    and the chain starts at zero); Kaimal synthesises each chain as one episode of
    ``steps`` nodes with :func:`kaimal_series`. A chain drawn from a generator in the
    state the environment's reset leaves it (after the random component's R and φ_n) is
    that episode's turbulence, for a scenario of ``steps − 1`` control steps without
    sensor noise.
    """
    row = spec.encode(dt)
    out = np.zeros((chains, steps, 3))
    if row[L.W_TURB_KIND] == L.TURB_SERIES:
        amp = kaimal_amplitudes(
            row[L.W_TURB_SIGMA : L.W_TURB_SIGMA + 3], spec.turbulence_time_constants(), dt, steps
        )
        for c in range(chains):
            out[c] = kaimal_series(amp, steps, rng)
        return out
    noise = rng.standard_normal((chains, steps, L.N_TURB_SIZE))
    _turbulence_chains(row, noise, stationary_start, out)
    return out
