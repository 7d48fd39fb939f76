"""MSMC's modes (:mod:`baselines.controllers`) on hand-made error sequences."""

from __future__ import annotations

import numpy as np

import cable_env  # noqa: F401  (registers CableRobot-v0)
from baselines.controllers import MSMC
from cable_env.sim.params import PlantParams

P = PlantParams()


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
