"""Turbulence of the wind field (``docs/design.md`` §2): the Dryden filters and the Kaimal
spectral synthesis, the :class:`Turbulence` component and its intensity classes.

u, v, w are the along-wind, cross-wind and vertical turbulence, frozen eddies advected at
U = max(V_b, 1 m/s), so T = L/U; their strength follows the scenario's own mean wind V_b.
They are produced at the control-step nodes t_k = k dt (the wind field,
:mod:`cable_env.sim.wind`, interpolates them linearly in between):

- Dryden (MIL-F-8785C): u is first order (an Ornstein–Uhlenbeck process), v and w are
  second order, H(s) ∝ (1 + √3 T s)/(1 + T s)²; each axis is a two-state linear filter
  driven by white noise and discretised exactly (x⁺ = Φ x + G n, G the Cholesky factor of
  the exact discrete covariance), started in its stationary law (:func:`dryden_filter`).
- Kaimal (IEC 61400-1): S(f) = 4 σ² T/(1 + 6 f T)^(5/3), synthesised at reset for the
  whole episode from Gaussian Fourier coefficients and one inverse FFT per axis
  (:func:`kaimal_series`).

The compiled steps (:func:`turbulence_step_one`, :func:`turbulence_start_one`) read the
filter coefficients from the wind row (:mod:`cable_env.sim.layout`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from cable_env.sim import layout as L
from cable_env.sim.checks import is_finite_number, require

__all__ = [
    "BASE_TOLERANCE",
    "DRYDEN_W20_KT",
    "INTENSITIES",
    "KAIMAL_IREF",
    "TURBULENCE_MODELS",
    "Turbulence",
    "dryden_filter",
    "dryden_height_factor",
    "kaimal_amplitudes",
    "kaimal_series",
    "kaimal_variance_below",
    "synthesis_length",
    "turbulence_chains",
    "turbulence_start_one",
    "turbulence_step_one",
]

KNOT = 0.514444  # m/s
FOOT = 0.3048  # m


# ------------------------------------------------------------ compiled filter steps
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
def turbulence_chains(w, noise, stationary_start, out):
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
    """One axis's TF_SIZE filter coefficients (see :mod:`cable_env.sim.layout`).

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


# ------------------------------------------------------------------------ the component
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
        require(
            self.model in TURBULENCE_MODELS,
            "Turbulence",
            "model",
            f"must be one of {', '.join(TURBULENCE_MODELS)}, got {self.model!r}",
        )
        if isinstance(self.intensity, str):
            require(
                self.intensity in INTENSITIES,
                "Turbulence",
                "intensity",
                f"must be one of {', '.join(INTENSITIES)} or a number (σ_u/U), "
                f"got {self.intensity!r}",
            )
        elif self.intensity is not None:
            require(
                is_finite_number(self.intensity) and 0.0 <= self.intensity <= 1.0,
                "Turbulence",
                "intensity",
                f"a turbulence intensity σ_u/U must lie in [0, 1], got {self.intensity!r}",
            )
        if self.w20 is not None:
            require(
                is_finite_number(self.w20) and self.w20 >= 0.0,
                "Turbulence",
                "w20",
                f"must be a non-negative number of m/s, got {self.w20!r}",
            )
            require(
                self.model == "dryden",
                "Turbulence",
                "w20",
                f"applies to model = 'dryden' only, not {self.model!r}",
            )
            require(
                self.intensity is None,
                "Turbulence",
                "w20",
                "set either intensity or w20, not both",
            )
        require(
            is_finite_number(self.height) and self.height > 0,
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
