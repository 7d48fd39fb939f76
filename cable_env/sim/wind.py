"""The wind field: the paper's four components plus turbulence and the IEC extreme gust.

Wind velocity at time t (``docs/design.md`` §2, paper eqs. 1–4):

    V_w(t) = (V(t) + u(t)) d̂(t) + v(t) ĉ(t) + w(t) e_z,
    V(t)   = V_b + Σ V_g(t) + V_r(t) + V_n(t) + V_eog(t),

with heading ψ(t) = ψ_0 + ψ̇ t (the direction the wind blows toward), d̂ = (cos ψ, sin ψ, 0)
and ĉ = (−sin ψ, cos ψ, 0). u, v, w are the along-wind, cross-wind and vertical
turbulence (Dryden or Kaimal), produced at the control-step nodes t_k = k dt by
:mod:`cable_env.sim.turbulence` and interpolated linearly in between.

The random component draws R ~ U(−1, 1) and φ_n ~ U(0, 2π) once per episode from the
environment's generator: redrawing R every step would make it white noise whose strength
depends on the step size.

Each component is a small frozen dataclass; :class:`WindSpec` composes them and encodes
them into the float row the compiled kernel reads (:mod:`cable_env.sim.layout`). The scalar
``*_speed`` functions are the single implementation of each formula.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from cable_env.sim import layout as L
from cable_env.sim.checks import is_finite_number, require
from cable_env.sim.turbulence import (
    BASE_TOLERANCE,
    Turbulence,
    dryden_filter,
    kaimal_amplitudes,
    kaimal_series,
    turbulence_chains,
)

__all__ = [
    "ExtremeOperatingGust",
    "Gust",
    "Ramp",
    "RandomWind",
    "WindSpec",
    "fill_wind_samples",
    "simulate_turbulence",
    "wind_speed_one",
    "wind_velocity_one",
]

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


@njit(cache=True)
def _speed_series(w, t, out):
    for i in range(t.shape[0]):
        out[i] = wind_speed_one(w, t[i])


# ------------------------------------------------------------------------- components
@dataclass(frozen=True)
class Gust:
    """A (1 − cos) gust (paper eq. 2): ``amplitude`` m/s at its peak, ``period`` s long."""

    start: float  # t1, s
    period: float  # T_g, s
    amplitude: float  # V_gmax, m/s

    def __post_init__(self) -> None:
        for name in ("start", "period", "amplitude"):
            require(is_finite_number(getattr(self, name)), "Gust", name, "must be a finite number")
        require(self.period > 0, "Gust", "period", "must be positive")

    def speed(self, t: np.ndarray) -> np.ndarray:
        """V_g(t), m/s."""
        return WindSpec(base=0.0, gusts=(self,)).speed(t)


@dataclass(frozen=True)
class Ramp:
    """A linear ramp (paper eq. 3): 0 at ``start``, ``amplitude`` at ``peak``, held ``hold`` s."""

    start: float  # t_r1, s
    peak: float  # t_r2, s
    hold: float = field(metadata={"file_default": 0.0})  # t_r3, s
    amplitude: float  # V_rmax, m/s

    def __post_init__(self) -> None:
        for name in ("start", "peak", "hold", "amplitude"):
            require(is_finite_number(getattr(self, name)), "Ramp", name, "must be a finite number")
        require(self.peak > self.start, "Ramp", "peak", f"must be after start = {self.start}")
        require(self.hold >= 0, "Ramp", "hold", "must be non-negative")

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
            require(
                is_finite_number(getattr(self, name)), "RandomWind", name, "must be a finite number"
            )
        require(self.amplitude >= 0, "RandomWind", "amplitude", "must be non-negative")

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
            require(
                is_finite_number(getattr(self, name)),
                "ExtremeOperatingGust",
                name,
                "must be a finite number",
            )
        require(self.period > 0, "ExtremeOperatingGust", "period", "must be positive")

    def speed(self, t: np.ndarray) -> np.ndarray:
        """V_eog(t), m/s."""
        return WindSpec(base=0.0, eog=self).speed(t)


@dataclass(frozen=True)
class WindSpec:
    """A whole wind field: base wind along a (possibly turning) heading plus components."""

    base: float = 0.0  # V_b, m/s (paper eq. 1; the paper's scenarios use 5 m/s)
    heading_deg: float = 0.0  # ψ_0, direction the wind blows toward, degrees from +x
    heading_rate_deg_s: float = 0.0  # ψ̇, degrees per second (turning wind)
    gusts: tuple[Gust, ...] = field(default_factory=tuple, metadata={"toml": "gust"})
    ramp: Ramp | None = None
    random: RandomWind | None = None
    turbulence: Turbulence | None = None
    eog: ExtremeOperatingGust | None = None

    def __post_init__(self) -> None:
        for name in ("base", "heading_deg", "heading_rate_deg_s"):
            require(
                is_finite_number(getattr(self, name)), "WindSpec", name, "must be a finite number"
            )
        object.__setattr__(self, "gusts", tuple(self.gusts))
        require(
            len(self.gusts) <= L.MAX_GUSTS,
            "WindSpec",
            "gusts",
            f"at most {L.MAX_GUSTS} gusts are supported, got {len(self.gusts)}",
        )
        w20 = self.turbulence.class_mean_wind if self.turbulence is not None else None
        if w20 is not None:  # a named Dryden class is a wind speed, not a free setting
            require(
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
        heading = math.radians(self.heading_deg)
        v = {
            "base": self.base,
            "heading": heading,
            "cos_heading": math.cos(heading),
            "sin_heading": math.sin(heading),
            "turn": math.radians(self.heading_rate_deg_s),
            "rand_dc": 1.0,
        }
        if self.random is not None:
            half = 0.5 * dt / substeps
            v["rand_max"] = self.random.amplitude
            v["rand_omega"] = self.random.omega
            v["rand_dc"] = math.cos(self.random.omega * half)
            v["rand_ds"] = math.sin(self.random.omega * half)
        if self.ramp is not None:
            r = self.ramp
            v.update(ramp_start=r.start, ramp_peak=r.peak, ramp_hold=r.hold, ramp_amp=r.amplitude)
        if self.eog is not None:
            e = self.eog
            v.update(eog_start=e.start, eog_period=e.period, eog_amp=e.amplitude)
        sigma = self.turbulence_sigma()
        v["turb_sigma"] = sigma
        if self.turbulent:
            times = self.turbulence_time_constants()
            if self.turbulence.model == "kaimal":
                v["turb_kind"] = L.TURB_SERIES
            else:  # Dryden: u first order, v and w second order
                v["turb_kind"] = L.TURB_FILTER
                v["turb_filter"] = np.concatenate(
                    [
                        dryden_filter(sigma[j], times[j], dt, order)
                        for j, order in enumerate((1, 2, 2))
                    ]
                )
        v["ngust"] = len(self.gusts)
        gusts = np.zeros((L.MAX_GUSTS, 3))
        for g, gust in enumerate(self.gusts):
            gusts[g] = (gust.start, gust.period, gust.amplitude)
        v["gust"] = gusts
        return L.WIND.pack(v)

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
    turbulence_chains(row, noise, stationary_start, out)
    return out
