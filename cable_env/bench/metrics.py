"""Per-episode metrics of a tracking run and their aggregation over seeds (§9).

Every function takes time series with the step axis first. The position error is
e_k = q_ref,k − q_k at the end of control step k (k = 1 … K, t_k = k dt).

An episode that fails (terminates early) is scored over the scenario's whole length:
its last position and velocity errors are held for the steps it did not live, so failing
early costs more than failing late and never less than tracking badly to the end. The
tension, feasibility and energy metrics cover the steps actually taken.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "HF_CUTOFF_HZ",
    "METRICS",
    "SETTLING_BAND_M",
    "EpisodeTrace",
    "aggregate",
    "episode_metrics",
]

SETTLING_BAND_M = 0.05  # settled once ‖e‖ stays within 5 cm to the end of the episode
HF_CUTOFF_HZ = 5.0  # tension power above this counts as chattering
SATURATION_TOL_N = 1e-6

# name -> (unit, description); the order is the order of tables and files.
METRICS = {
    "rmse_m": ("m", "RMS of ‖q − q_d‖"),
    "rmse_x_m": ("m", "RMS of the x error"),
    "rmse_y_m": ("m", "RMS of the y error"),
    "rmse_z_m": ("m", "RMS of the z error"),
    "max_error_m": ("m", "largest ‖q − q_d‖"),
    "iae_m_s": ("m·s", "∫‖e‖ dt"),
    "itae_m_s2": ("m·s²", "∫ t ‖e‖ dt"),
    "vel_rmse_m_s": ("m/s", "RMS of ‖q̇ − q̇_d‖"),
    "settling_time_s": ("s", f"first time after which ‖e‖ ≤ {SETTLING_BAND_M} m to the end"),
    "tension_tv_n_per_s": ("N/s", "Σ_k Σ_cables |ΔT_cmd| / duration (chattering)"),
    "tension_hf_fraction": ("1", f"share of commanded-tension power above {HF_CUTOFF_HZ} Hz"),
    "tension_min_n": ("N", "smallest applied tension"),
    "tension_max_n": ("N", "largest applied tension"),
    "saturation_fraction": ("1", "share of tension commands at a bound"),
    "infeasible_fraction": ("1", "share of steps whose force allocation was infeasible"),
    "cable_energy_j": ("J", "∫ Σ_k |T_k L̇_k| dt"),
    "failure_rate": ("1", "episode terminated early (left the frame, fell, strayed 2 m)"),
    "return": ("1", "sum of rewards"),
}


@dataclass
class EpisodeTrace:
    """Time series of one episode, steps first (K steps)."""

    dt: float  # s
    error: np.ndarray  # (K, 3) q_ref − q, m
    velocity_error: np.ndarray  # (K, 3) q̇_ref − q̇, m/s
    tensions: np.ndarray  # (K, 4) applied, N
    tensions_cmd: np.ndarray  # (K, 4) commanded, N
    previous_cmd: np.ndarray  # (4,) command in force before the first step, N
    length_rates: np.ndarray  # (K, 4) L̇ = J q̇, m/s
    infeasible: np.ndarray  # (K,) bool
    rewards: np.ndarray  # (K,)
    failed: bool
    tension_min: float  # the plant's bounds, N
    tension_max: float
    total_steps: int = 0  # the scenario's length in steps (0: the steps taken)


def settling_time(err_norm: np.ndarray, dt: float, band: float = SETTLING_BAND_M) -> float:
    """Earliest t_k after which ‖e‖ ≤ band for every later step; t_K if it never settles."""
    outside = np.flatnonzero(err_norm > band)
    if outside.size == 0:
        return 0.0
    return float((outside[-1] + 1) * dt)


def high_frequency_fraction(signal: np.ndarray, dt: float, cutoff: float = HF_CUTOFF_HZ) -> float:
    """Share of the power of ``signal`` (K, channels), mean removed, above ``cutoff`` Hz."""
    if len(signal) < 4:
        return 0.0
    x = signal - signal.mean(axis=0)
    power = np.abs(np.fft.rfft(x, axis=0)) ** 2
    freqs = np.fft.rfftfreq(len(x), dt)
    total = power[1:].sum()
    if total <= 0:
        return 0.0
    return float(power[freqs > cutoff].sum() / total)


def _held(x: np.ndarray, length: int) -> np.ndarray:
    """``x`` extended to ``length`` steps by repeating its last row."""
    if length <= len(x):
        return x
    return np.concatenate([x, np.repeat(x[-1:], length - len(x), axis=0)])


def episode_metrics(tr: EpisodeTrace) -> dict[str, float]:
    """All metrics of :data:`METRICS` for one episode."""
    dt = tr.dt
    duration = len(tr.error) * dt  # lived
    scored = max(tr.total_steps, len(tr.error)) if tr.failed else len(tr.error)
    error = _held(tr.error, scored)
    velocity_error = _held(tr.velocity_error, scored)
    t = dt * np.arange(1, scored + 1)
    norm = np.linalg.norm(error, axis=1)
    cmd = np.vstack([tr.previous_cmd[None], tr.tensions_cmd])
    at_bound = (tr.tensions_cmd <= tr.tension_min + SATURATION_TOL_N) | (
        tr.tensions_cmd >= tr.tension_max - SATURATION_TOL_N
    )
    return {
        "rmse_m": float(np.sqrt(np.mean(norm**2))),
        "rmse_x_m": float(np.sqrt(np.mean(error[:, 0] ** 2))),
        "rmse_y_m": float(np.sqrt(np.mean(error[:, 1] ** 2))),
        "rmse_z_m": float(np.sqrt(np.mean(error[:, 2] ** 2))),
        "max_error_m": float(norm.max()),
        "iae_m_s": float(norm.sum() * dt),
        "itae_m_s2": float((t * norm).sum() * dt),
        "vel_rmse_m_s": float(np.sqrt(np.mean(np.sum(velocity_error**2, axis=1)))),
        "settling_time_s": settling_time(norm, dt),
        "tension_tv_n_per_s": float(np.abs(np.diff(cmd, axis=0)).sum() / duration),
        "tension_hf_fraction": high_frequency_fraction(tr.tensions_cmd, dt),
        "tension_min_n": float(tr.tensions.min()),
        "tension_max_n": float(tr.tensions.max()),
        "saturation_fraction": float(at_bound.mean()),
        "infeasible_fraction": float(np.mean(tr.infeasible)),
        "cable_energy_j": float(np.abs(tr.tensions * tr.length_rates).sum() * dt),
        "failure_rate": float(tr.failed),
        "return": float(tr.rewards.sum()),
    }


def bootstrap_ci(
    values: np.ndarray, rng: np.random.Generator, resamples: int = 2000, level: float = 0.95
) -> tuple[float, float]:
    """Percentile bootstrap interval of the mean."""
    values = np.asarray(values, dtype=float)
    if len(values) == 1:
        return float(values[0]), float(values[0])
    idx = rng.integers(0, len(values), size=(resamples, len(values)))
    means = values[idx].mean(axis=1)
    lo, hi = np.quantile(means, [(1 - level) / 2, 1 - (1 - level) / 2])
    return float(lo), float(hi)


def aggregate(per_episode: list[dict[str, float]], seed: int = 0) -> dict[str, dict]:
    """Mean, std (ddof 1; 0 for one episode) and 95 % bootstrap interval per metric.

    The bootstrap uses its own fixed seed, so the same episodes give the same interval.
    """
    rng = np.random.default_rng(seed)
    out = {}
    for name in METRICS:
        values = np.array([m[name] for m in per_episode], dtype=float)
        std = float(values.std(ddof=1)) if len(values) > 1 else 0.0
        lo, hi = bootstrap_ci(values, rng)
        out[name] = {"mean": float(values.mean()), "std": std, "ci95": [lo, hi]}
        if not all(math.isfinite(x) for x in (out[name]["mean"], std, lo, hi)):
            raise ValueError(f"metric {name} is not finite")
    return out
