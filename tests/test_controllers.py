"""The classical control laws against forces computed here from their formulas.

Each law of ``baselines/controllers.py`` is driven through ``ForceController.desired_force``
with raw (N, 22) observations packed here from the table in ``cable_env/task/observation.py``,
and its force is compared with the formula of ``docs/design.md`` §6 (paper eqs. 13–18) written
out in the test: random batches of robots with one gain per robot, nonzero velocities for
the drag term, and hand-made error sequences for the stateful laws (PID's clamped
integrator, MSMC's modes). The plant is not the default one (mass, gravity, air density,
drag coefficient and area all differ), so a law that reads a constant instead of
``PlantParams`` fails.

The constructor defaults of the gains (PD's kp = 200 and so on) are documented nowhere:
``docs/design.md`` §6 asks for the paper's preset and a tuned default, both of which live in
``baselines/registry.py``, so the defaults are not pinned here.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from baselines.controllers import CTC, MSMC, PD, PID, SMC
from cable_env.sim.params import PlantParams

# A plant unlike the default one in every term the laws read.
P = PlantParams(mass=7.5, gravity=9.81, air_density=1.2, drag_coefficient=1.1, area=0.8, dt=0.02)
DT = 0.02  # s, control step
N = 7  # robots per batch (not 3, so an (N,) array cannot broadcast against (N, 3) by accident)
MASS = P.mass  # kg
G_FORCE = np.array([0.0, 0.0, P.mass * P.gravity])  # N, G = m g e_z
DRAG_GAIN = 0.5 * P.air_density * P.drag_coefficient * P.area  # kg/m, ½ ρ C_d A (docs/design.md §1)


# ------------------------------------------------------------------ observations
def pack(f: dict[str, np.ndarray]) -> np.ndarray:
    """Raw observations (N, 22) from SI fields, by the table in ``cable_env.task.observation``."""
    n = len(f["error"])
    obs = np.zeros((n, 22))
    obs[:, 0:3] = f["error"]  # m
    obs[:, 3:6] = f["error_rate"]  # m/s
    obs[:, 6:9] = 0.1 * f["position"]  # ×10 m
    obs[:, 9:12] = f["velocity"]  # m/s
    obs[:, 12:15] = f["ref_velocity"]  # m/s
    obs[:, 15:18] = f["ref_acceleration"]  # m/s²
    obs[:, 18:22] = 0.01 * f["tensions"]  # ×100 N
    return obs


def random_fields(
    rng: np.random.Generator, n: int = N, error: float = 0.5, speed: float = 4.0
) -> dict[str, np.ndarray]:
    """Observation fields in SI units: errors up to ``error`` m, speeds up to ``speed`` m/s."""
    velocity = rng.uniform(-speed, speed, (n, 3))
    ref_velocity = rng.uniform(-speed, speed, (n, 3))
    return {
        "error": rng.uniform(-error, error, (n, 3)),
        "error_rate": ref_velocity - velocity,
        "position": rng.uniform([3.0, 2.0, 1.0], [17.0, 10.0, 8.0], (n, 3)),
        "velocity": velocity,
        "ref_velocity": ref_velocity,
        "ref_acceleration": rng.uniform(-2.0, 2.0, (n, 3)),
        "tensions": rng.uniform(10.0, 200.0, (n, 4)),
    }


def with_error(f: dict[str, np.ndarray], e: np.ndarray) -> dict[str, np.ndarray]:
    return {**f, "error": np.asarray(e, dtype=float)}


def per_robot(rng: np.random.Generator, lo: float, hi: float, n: int = N) -> np.ndarray:
    """One gain per robot, log-uniform in [lo, hi]."""
    return np.exp(rng.uniform(math.log(lo), math.log(hi), n))


def force_of(ctrl, f, episode_start=None) -> np.ndarray:
    """The controller's force for observation fields ``f``, through the raw observation."""
    u, _ = ctrl.desired_force(pack(f), episode_start)
    return u


def col(g) -> np.ndarray:
    """A scalar gain, or one per robot as a column against (N, 3)."""
    g = np.asarray(g, dtype=float)
    return g if g.ndim == 0 else g[:, None]


def assert_force(actual, expected) -> None:
    np.testing.assert_allclose(actual, expected, rtol=1e-12, atol=1e-9)


def sign(x: float) -> float:
    """sign(x) with sign(0) = 0, as in the paper's switching terms."""
    return float(x > 0) - float(x < 0)


# The controllers' target of ``scripts/mutation.py`` selects this file by its name
# (``-k "control_laws or baselines or msmc"``), and also by the classes' "Baselines".


# ----------------------------------------------------------------------------- PD
class TestBaselinesPD:
    """u = m q̈_d + K_p e + K_d ė + G."""

    @staticmethod
    def law(f, kp, kd):
        return (
            MASS * f["ref_acceleration"]
            + col(kp) * f["error"]
            + col(kd) * f["error_rate"]
            + G_FORCE
        )

    @pytest.mark.parametrize("seed", range(3))
    def test_force_is_the_documented_law_with_per_robot_gains(self, seed):
        rng = np.random.default_rng(seed)
        kp, kd = per_robot(rng, 20.0, 2000.0), per_robot(rng, 5.0, 500.0)
        ctrl = PD(P, DT, kp=kp, kd=kd)
        for _ in range(3):  # stateless: the same law at every step
            f = random_fields(rng)
            assert_force(force_of(ctrl, f), self.law(f, kp, kd))

    @settings(max_examples=60, deadline=None)
    @given(
        kp=st.floats(0.0, 5000.0),
        kd=st.floats(0.0, 500.0),
        seed=st.integers(0, 2**32 - 1),
    )
    def test_force_is_the_documented_law_for_scalar_gains(self, kp, kd, seed):
        f = random_fields(np.random.default_rng(seed), n=2)
        assert_force(force_of(PD(P, DT, kp=kp, kd=kd), f), self.law(f, kp, kd))


# ---------------------------------------------------------------------------- PID
class TestBaselinesPID:
    """u = m q̈_d + K_p e + K_i ∫e + K_d ė + G with |K_i ∫e| ≤ integral_limit per axis.

    The reference integrates the integral action itself, a ← clip(a + K_i dt e, ±limit):
    the same anti-windup law as storing the clamped ∫e, written without dividing by K_i.
    """

    @staticmethod
    def pd(f, kp, kd):
        return MASS * f["ref_acceleration"] + col(kp) * f["error"] + col(kd) * f["error_rate"]

    def test_force_over_random_errors_matches_a_clamped_integral_action(self):
        rng = np.random.default_rng(11)
        kp, kd = per_robot(rng, 20.0, 2000.0), per_robot(rng, 5.0, 500.0)
        ki, limit = per_robot(rng, 50.0, 2000.0), per_robot(rng, 5.0, 80.0)
        ki[3] = 0.0  # one robot without integral action
        ctrl = PID(P, DT, kp=kp, kd=kd, ki=ki, integral_limit=limit)
        action = np.zeros((N, 3))
        saturated_high = saturated_low = unwound = 0
        bias = rng.uniform(-1.0, 1.0, (N, 3))  # a persistent error drives the clamp
        for k in range(60):
            f = random_fields(rng, error=1.0)
            f["error"] = f["error"] + (bias if k < 40 else -bias)
            before = action
            raw = action + ki[:, None] * DT * f["error"]
            action = np.clip(raw, -limit[:, None], limit[:, None])
            saturated_high += int((raw > limit[:, None]).sum())
            saturated_low += int((raw < -limit[:, None]).sum())
            # After saturation a reversed error leaves the limit at once.
            unwound += int(((np.abs(before) == limit[:, None]) & (action != before)).sum())
            u = force_of(ctrl, f)
            assert_force(u, self.pd(f, kp, kd) + G_FORCE + action)
        np.testing.assert_array_equal(action[3], 0.0)
        # Non-vacuous: the clamp was hit on both sides and left again.
        assert saturated_high > 10 and saturated_low > 10 and unwound > 5

    def test_hand_made_sequence_saturates_on_both_sides_and_unwinds_at_once(self):
        # K_i dt e = 100 · 0.02 · (5, −5, 1.25) = (10, −10, 2.5) N per step, limit 60 N.
        ctrl = PID(P, DT, kp=0.0, kd=0.0, ki=100.0, integral_limit=60.0)
        f = random_fields(np.random.default_rng(0), n=1)
        f["ref_acceleration"] = np.zeros((1, 3))
        e = np.array([[5.0, -5.0, 1.25]])
        expected = [
            [10.0, -10.0, 2.5],
            [20.0, -20.0, 5.0],
            [30.0, -30.0, 7.5],
            [40.0, -40.0, 10.0],
            [50.0, -50.0, 12.5],
            [60.0, -60.0, 15.0],
            [60.0, -60.0, 17.5],  # x and y clamped: the integral does not wind up
            [60.0, -60.0, 20.0],
        ]
        for want in expected:
            u = force_of(ctrl, with_error(f, e))
            assert_force(u - G_FORCE, [want])
        # The stored integral is the clamped one: limit / K_i = 0.6 m·s on x and y.
        np.testing.assert_allclose(ctrl.integral, [[0.6, -0.6, 0.2]], rtol=1e-12)
        # Reversing the error unwinds from the limit at the first step.
        for want in ([50.0, -50.0, 17.5], [40.0, -40.0, 15.0]):
            u = force_of(ctrl, with_error(f, -e))
            assert_force(u - G_FORCE, [want])

    @pytest.mark.parametrize("seed", range(2))
    def test_zero_ki_gives_no_integral_action(self, seed):
        rng = np.random.default_rng(seed)
        kp, kd = per_robot(rng, 20.0, 2000.0), per_robot(rng, 5.0, 500.0)
        ctrl = PID(P, DT, kp=kp, kd=kd, ki=0.0, integral_limit=60.0)
        for _ in range(20):
            f = random_fields(rng, error=2.0)
            assert_force(force_of(ctrl, f), self.pd(f, kp, kd) + G_FORCE)

    def test_restart_zeroes_only_the_masked_robots(self):
        rng = np.random.default_rng(5)
        ki = per_robot(rng, 50.0, 500.0, n=4)
        ctrl = PID(P, DT, kp=30.0, kd=10.0, ki=ki, integral_limit=1e6)
        integral = np.zeros((4, 3))
        for _ in range(5):
            f = random_fields(rng, n=4)
            integral = integral + DT * f["error"]
            force_of(ctrl, f)
        np.testing.assert_allclose(ctrl.integral, integral, rtol=1e-12)
        # A new episode for robots 0 and 2: their integral starts again from zero.
        mask = np.array([True, False, True, False])
        f = random_fields(rng, n=4)
        u = force_of(ctrl, f, episode_start=mask)
        integral = np.where(mask[:, None], 0.0, integral) + DT * f["error"]
        np.testing.assert_allclose(ctrl.integral, integral, rtol=1e-12)
        assert_force(u, self.pd(f, 30.0, 10.0) + G_FORCE + ki[:, None] * integral)
        # restart() itself leaves the other robots' integrals alone.
        kept = ctrl.integral.copy()
        ctrl.restart(np.array([False, True, False, False]), f)
        np.testing.assert_array_equal(ctrl.integral[1], 0.0)
        np.testing.assert_array_equal(ctrl.integral[[0, 2, 3]], kept[[0, 2, 3]])


# ---------------------------------------------------------------------------- CTC
class TestBaselinesCTC:
    """u = m (q̈_d + K_p e + K_d ė) + G + ½ρC_dA ‖q̇‖ q̇ (still-air drag on the nominal model)."""

    @staticmethod
    def law(f, kp, kd):
        v = f["velocity"]
        speed = np.sqrt((v**2).sum(axis=1))[:, None]
        acc = f["ref_acceleration"] + col(kp) * f["error"] + col(kd) * f["error_rate"]
        return MASS * acc + G_FORCE + DRAG_GAIN * speed * v

    @pytest.mark.parametrize("n", [N, 3, 1])
    def test_force_includes_the_drag_of_the_measured_velocity(self, n):
        rng = np.random.default_rng(n)
        kp, kd = per_robot(rng, 5.0, 200.0, n), per_robot(rng, 1.0, 40.0, n)
        ctrl = CTC(P, DT, kp=kp, kd=kd)
        for _ in range(3):
            f = random_fields(rng, n=n)
            assert_force(force_of(ctrl, f), self.law(f, kp, kd))
            # Non-vacuous: the drag term is several newtons here.
            assert DRAG_GAIN * np.sum(f["velocity"] ** 2, axis=1).max() > 1.0

    def test_drag_compensation_opposes_still_air_drag(self):
        # Moving at 3 m/s along −y in still air the payload feels +k·9 N along y; the
        # law adds the opposite, −k·9 N, on top of the PD part (zero here).
        f = random_fields(np.random.default_rng(1), n=1)
        f.update(
            error=np.zeros((1, 3)),
            error_rate=np.zeros((1, 3)),
            ref_acceleration=np.zeros((1, 3)),
            velocity=np.array([[0.0, -3.0, 0.0]]),
        )
        u = force_of(CTC(P, DT, kp=40.0, kd=12.0), f)
        assert_force(u - G_FORCE, [[0.0, -9.0 * DRAG_GAIN, 0.0]])


# ---------------------------------------------------------------------------- SMC
class TestBaselinesSMC:
    """Paper eq. 18: s = c e + ė, u = m (q̈_d + c ė + n sign(s) + p s) + G, per axis."""

    @staticmethod
    def law(f, c, n, p):
        c, n, p = col(c), col(n), col(p)
        e, de = f["error"], f["error_rate"]
        s = c * e + de
        return MASS * (f["ref_acceleration"] + c * de + n * np.sign(s) + p * s) + G_FORCE

    @pytest.mark.parametrize("seed", range(3))
    def test_force_is_paper_eq_18_with_per_robot_gains(self, seed):
        rng = np.random.default_rng(seed)
        c, n, p = per_robot(rng, 0.5, 10.0), per_robot(rng, 1.0, 30.0), per_robot(rng, 0.5, 20.0)
        ctrl = SMC(P, DT, c=c, n=n, p=p)
        for _ in range(3):
            f = random_fields(rng, speed=0.5)
            s = c[:, None] * f["error"] + f["error_rate"]
            assert (s > 0).any() and (s < 0).any()  # both branches of the sign
            assert_force(force_of(ctrl, f), self.law(f, c, n, p))

    @settings(max_examples=60, deadline=None)
    @given(
        c=st.floats(0.01, 20.0),
        n=st.floats(0.0, 50.0),
        p=st.floats(0.0, 50.0),
        seed=st.integers(0, 2**32 - 1),
    )
    def test_force_is_paper_eq_18_for_scalar_gains(self, c, n, p, seed):
        f = random_fields(np.random.default_rng(seed), n=2)
        assert_force(force_of(SMC(P, DT, c=c, n=n, p=p), f), self.law(f, c, n, p))

    def test_no_switching_force_on_the_surface(self):
        # sign(0) = 0 (MATLAB's, in which eq. 18 is written): on z the robot sits on the
        # reference at rest relative to it, s = 0, and u_z is the feedforward alone.
        rng = np.random.default_rng(6)
        f = random_fields(rng)
        f["error"][:, 2] = 0.0
        f["error_rate"][:, 2] = 0.0
        u = force_of(SMC(P, DT, c=2.0, n=10.0, p=5.0), f)
        assert_force(u[:, 2], MASS * f["ref_acceleration"][:, 2] + G_FORCE[2])
        assert_force(u, self.law(f, 2.0, 10.0, 5.0))


# --------------------------------------------------------------------------- MSMC
class ReferenceMSMC:
    """MSMC of docs/design.md §6 written robot by robot, axis by axis (paper eqs. 13–17).

    Far: s1 = ė + μ e, u1 = m (q̈_d + μ ė) + G + d1 sign(s1) + d2 s1.
    Near: s2 = ė + μ1 e + μ2 ∫e, u2 = m (q̈_d + μ1 ė + μ2 e) + G + d3 s2/(|s2| + δ) + d4 s2.
    Enter near when ‖e‖ ≤ eps_in, with ∫e set so that s2 = s1; leave when ‖e‖ > eps_out;
    while near, ∫e gains dt e of the current step.
    """

    def __init__(self, gains: dict[str, np.ndarray], n: int) -> None:
        self.g = {k: np.broadcast_to(np.asarray(v, dtype=float), (n,)) for k, v in gains.items()}
        self.near = [False] * n
        self.integral = [[0.0, 0.0, 0.0] for _ in range(n)]

    def step(self, e, de, acc):
        n = len(e)
        u, switched = np.zeros((n, 3)), [False] * n
        for i in range(n):
            g = {k: float(v[i]) for k, v in self.g.items()}
            norm = math.sqrt(sum(x * x for x in e[i]))
            if not self.near[i] and norm <= g["eps_in"]:
                self.near[i], switched[i] = True, True
                self.integral[i] = [(g["mu"] - g["mu1"]) * x / g["mu2"] for x in e[i]]
            elif self.near[i] and norm > g["eps_out"]:
                self.near[i], switched[i] = False, True
            elif self.near[i]:
                self.integral[i] = [a + DT * x for a, x in zip(self.integral[i], e[i], strict=True)]
            for j in range(3):
                ff = MASS * acc[i][j] + G_FORCE[j]
                if self.near[i]:
                    s2 = de[i][j] + g["mu1"] * e[i][j] + g["mu2"] * self.integral[i][j]
                    u[i, j] = (
                        ff
                        + MASS * (g["mu1"] * de[i][j] + g["mu2"] * e[i][j])
                        + g["d3"] * s2 / (abs(s2) + g["delta"])
                        + g["d4"] * s2
                    )
                else:
                    s1 = de[i][j] + g["mu"] * e[i][j]
                    u[i, j] = ff + MASS * g["mu"] * de[i][j] + g["d1"] * sign(s1) + g["d2"] * s1
        return u, switched


MSMC_GAINS = {
    "mu": 2.5,
    "mu1": 1.5,  # μ1 ≠ μ, so the bumpless entry needs a nonzero ∫e
    "mu2": 0.8,
    "d1": 4.0,
    "d2": 15.0,
    "d3": 6.0,
    "d4": 25.0,
    "delta": 0.05,
    "eps_in": 0.05,
    "eps_out": 0.1,
}


def msmc_fields(rng: np.random.Generator, norms) -> dict[str, np.ndarray]:
    """Fields whose errors have the given norms along random directions."""
    norms = np.asarray(norms, dtype=float)
    f = random_fields(rng, n=len(norms), speed=0.3)
    direction = rng.normal(size=(len(norms), 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    f["error"] = norms[:, None] * direction
    return f


def axis_error(norms) -> np.ndarray:
    """Errors along x with exactly the given norms (√(x²) is x in floating point)."""
    e = np.zeros((len(norms), 3))
    e[:, 0] = norms
    return e


class TestBaselinesMSMC:
    def test_default_gains_are_admissible(self):
        # The defaults themselves must pass the law's own conditions: 0 < eps_in <=
        # eps_out and mu2 > 0 (checked by the constructor), d3, d4 > 0 (paper eq. 17) and
        # a smoothing width delta > 0, without which s2/(|s2| + delta) is unbounded.
        ctrl = MSMC(P, DT)
        gains = [ctrl.mu, ctrl.mu1, ctrl.mu2, ctrl.d1, ctrl.d2, ctrl.d3, ctrl.d4, ctrl.delta]
        assert all(float(g) > 0 for g in gains)
        assert 0 < ctrl.eps_in[0] <= ctrl.eps_out[0]

    def test_no_switching_force_on_the_far_surface(self):
        # Far off along x, on the reference along y and z: s1_y = s1_z = 0, and with
        # sign(0) = 0 the far law leaves only the feedforward there.
        rng = np.random.default_rng(12)
        ctrl, ref = MSMC(P, DT, **MSMC_GAINS), ReferenceMSMC(MSMC_GAINS, N)
        f = random_fields(rng, speed=0.3)
        f["error"] = axis_error(rng.uniform(0.2, 0.5, N))
        f["error_rate"][:, 1:] = 0.0
        u = force_of(ctrl, f)
        assert not ctrl.near.any()
        assert_force(u[:, 1:], MASS * f["ref_acceleration"][:, 1:] + G_FORCE[1:])
        assert_force(u, ref.step(f["error"], f["error_rate"], f["ref_acceleration"])[0])

    def test_follows_the_reference_over_random_errors_with_per_robot_gains(self):
        rng = np.random.default_rng(3)
        eps_in = rng.uniform(0.03, 0.08, N)
        eps_out = eps_in * rng.uniform(1.2, 2.5, N)
        eps_out[2] = eps_in[2]  # no band for one robot
        gains = {
            "mu": per_robot(rng, 0.5, 5.0),
            "mu1": per_robot(rng, 0.5, 5.0),
            "mu2": per_robot(rng, 0.2, 3.0),
            "d1": per_robot(rng, 0.5, 10.0),
            "d2": per_robot(rng, 5.0, 40.0),
            "d3": per_robot(rng, 0.5, 10.0),
            "d4": per_robot(rng, 5.0, 40.0),
            "delta": per_robot(rng, 0.01, 0.2),
            "eps_in": eps_in,
            "eps_out": eps_out,
        }
        ctrl, ref = MSMC(P, DT, **gains), ReferenceMSMC(gains, N)
        entries, stays, far_in_band = np.zeros(N, int), np.zeros(N, int), np.zeros(N, int)
        for _ in range(80):
            f = msmc_fields(rng, rng.uniform(0.0, 2.0, N) * eps_out)
            was_near = np.array(ref.near)
            want, switched = ref.step(f["error"], f["error_rate"], f["ref_acceleration"])
            u = force_of(ctrl, f)
            assert ctrl.near.tolist() == ref.near
            assert ctrl.switched.tolist() == switched
            assert_force(u, want)
            norm = np.linalg.norm(f["error"], axis=1)
            entries += ~was_near & np.array(ref.near)
            stays += was_near & np.array(ref.near)
            far_in_band += ~was_near & (norm > eps_in) & (norm <= eps_out)
        # Non-vacuous: every robot entered and stayed several times, and the robots with a
        # band were inside it in far mode (where hysteresis keeps u1).
        assert (entries >= 3).all() and (stays >= 3).all()
        assert (far_in_band[eps_out > eps_in] >= 1).all()

    def test_band_edges_enter_at_eps_in_and_stay_at_eps_out(self):
        ctrl, ref = MSMC(P, DT, **MSMC_GAINS), ReferenceMSMC(MSMC_GAINS, 1)
        f = random_fields(np.random.default_rng(2), n=1, speed=0.3)
        # ‖e‖ = eps_in enters, = eps_out stays, just above eps_out leaves, in the band
        # from far stays far, = eps_in enters again.
        sequence = [(0.2, False), (0.05, True), (0.1, True), (0.1000001, False)]
        sequence += [(0.07, False), (0.1, False), (0.05, True)]
        for norm, near in sequence:
            e = axis_error([norm])
            assert np.linalg.norm(e) == norm
            want, _ = ref.step(e, f["error_rate"], f["ref_acceleration"])
            u = force_of(ctrl, with_error(f, e))
            assert bool(ctrl.near[0]) is near, f"‖e‖ = {norm}: expected near = {near}"
            assert_force(u, want)

    def test_equal_eps_in_and_eps_out_is_accepted_without_a_band(self):
        gains = {**MSMC_GAINS, "eps_in": 0.05, "eps_out": 0.05}
        ctrl = MSMC(P, DT, **gains)
        f = random_fields(np.random.default_rng(4), n=1, speed=0.3)
        for norm, near in [(0.05, True), (0.05, True), (0.0500001, False), (0.05, True)]:
            force_of(ctrl, with_error(f, axis_error([norm])))
            assert bool(ctrl.near[0]) is near, f"‖e‖ = {norm}: expected near = {near}"

    @pytest.mark.parametrize(
        ("overrides", "match"),
        [
            ({"eps_in": 0.1, "eps_out": 0.05}, "eps_in <= eps_out"),
            ({"eps_in": 0.0, "eps_out": 0.1}, "0 < eps_in"),
            ({"eps_in": -0.05, "eps_out": 0.1}, "0 < eps_in"),
            ({"eps_in": [0.05, 0.05], "eps_out": [0.1, 0.04]}, "eps_in <= eps_out"),
            ({"eps_in": [0.05, 0.0], "eps_out": [0.1, 0.1]}, "0 < eps_in"),
            ({"mu2": 0.0}, "mu2 > 0"),
            ({"mu2": -1.0}, "mu2 > 0"),
            ({"mu2": [1.0, 0.0]}, "mu2 > 0"),
        ],
    )
    def test_rejects_a_bad_band_or_mu2(self, overrides, match):
        with pytest.raises(ValueError, match=match):
            MSMC(P, DT, **{**MSMC_GAINS, **overrides})

    def test_restart_puts_the_masked_robots_in_far_mode(self):
        rng = np.random.default_rng(8)
        ctrl, ref = MSMC(P, DT, **MSMC_GAINS), ReferenceMSMC(MSMC_GAINS, 4)
        for _ in range(4):  # all four enter near and accumulate ∫e
            f = msmc_fields(rng, [0.03, 0.02, 0.04, 0.01])
            want, _ = ref.step(f["error"], f["error_rate"], f["ref_acceleration"])
            assert_force(force_of(ctrl, f), want)
        assert ctrl.near.all()
        # Robots 0, 2 and 3 start a new episode; robot 1 carries on.
        mask = np.array([True, False, True, True])
        ctrl.restart(mask, f)
        assert ctrl.near.tolist() == [False, True, False, False]
        np.testing.assert_array_equal(ctrl.integral[mask], 0.0)
        # Next step: robot 0 far off (u1), robot 2 inside the band (far, so u1: a robot
        # left near would keep u2 there), robot 3 close (enters with the bumpless ∫e,
        # not an accumulated one), robot 1 stays near.
        f = msmc_fields(rng, [0.3, 0.02, 0.08, 0.03])
        ref.near = [False, True, False, False]
        for i in np.flatnonzero(mask):
            ref.integral[i] = [0.0, 0.0, 0.0]
        want, switched = ref.step(f["error"], f["error_rate"], f["ref_acceleration"])
        u = force_of(ctrl, f)
        assert ctrl.near.tolist() == [False, True, False, True]
        assert ctrl.switched.tolist() == switched == [False, False, False, True]
        assert_force(u, want)
        g = MSMC_GAINS
        s1 = f["error_rate"][3] + g["mu"] * f["error"][3]
        s2 = f["error_rate"][3] + g["mu1"] * f["error"][3] + g["mu2"] * ctrl.integral[3]
        np.testing.assert_allclose(s2, s1, atol=1e-12)

    def test_episode_start_restarts_through_the_policy_protocol(self):
        rng = np.random.default_rng(9)
        ctrl = MSMC(P, DT, **MSMC_GAINS)
        for _ in range(3):
            force_of(ctrl, msmc_fields(rng, [0.02, 0.02]))
        assert ctrl.near.all()
        # ‖e‖ in the band: robot 0 restarts far and stays far, robot 1 stays near.
        force_of(ctrl, msmc_fields(rng, [0.08, 0.08]), episode_start=np.array([True, False]))
        assert ctrl.near.tolist() == [False, True]


def test_the_leaderboard_pid_clamps_its_integral_at_the_documented_60_n():
    # README: the limit is fixed, not tuned, for both pid entries of the leaderboard.
    from baselines import make_policy

    for name in ("pid", "pid-dob"):
        assert np.all(make_policy(name, params=P, dt=DT).integral_limit == 60.0)
