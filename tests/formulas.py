"""Formulas the tests write out apart from the code: the paper's wind (eqs. 2–3), the IEC
extreme operating gust, and the cable force of the pulleys as the paper numbers them."""

from __future__ import annotations

import numpy as np

A_FRAME, B_FRAME, H_PULLEY = 20.0, 12.0, 10.0  # m, the frame of docs/design.md §1
# The pulleys as the paper's Fig. 2 numbers them, written out independently.
PULLEYS = np.array(
    [
        [0.0, 0.0, H_PULLEY],
        [A_FRAME, 0.0, H_PULLEY],
        [A_FRAME, B_FRAME, H_PULLEY],
        [0.0, B_FRAME, H_PULLEY],
    ]
)

# Payload positions off the frame's centre, m (no symmetry hides a swapped cable there).
OFF_CENTRE = [
    [4.0, 3.0, 2.0],
    [16.0, 9.0, 7.5],
    [2.0, 10.0, 4.0],
    [12.0, 1.5, 8.0],
    [7.0, 8.0, 6.0],
]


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


def hand_cable_force(q: np.ndarray, tension: np.ndarray) -> np.ndarray:
    d = PULLEYS - q
    return (d / np.linalg.norm(d, axis=1, keepdims=True)).T @ tension
