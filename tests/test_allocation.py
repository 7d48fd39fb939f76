"""Tension distribution: property tests against independent scipy solutions."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog, lsq_linear

from cable_env.sim import geometry
from cable_env.sim.allocation import distribute_tensions
from cable_env.sim.params import PlantParams

P = PlantParams()

positions = st.tuples(st.floats(0.5, 19.5), st.floats(0.5, 11.5), st.floats(0.5, 9.0))
forces = st.tuples(st.floats(-150, 150), st.floats(-150, 150), st.floats(-60, 400))
bounds = st.tuples(st.floats(1.0, 60.0), st.floats(10.0, 400.0))


def _feasible_by_lp(w, f, lo, hi) -> bool:
    res = linprog(np.zeros(4), A_eq=w, b_eq=f, bounds=[(lo, hi)] * 4, method="highs")
    return res.status == 0


@settings(max_examples=400, deadline=None)
@given(positions, forces, bounds)
def test_bounds_hold_and_force_is_met_whenever_possible(q, f, b):
    q, f = np.array(q), np.array(f)
    lo, hi = b[0], b[0] + b[1]
    alloc = distribute_tensions(q, f, P, lo, hi)
    t = alloc.tensions[0]
    assert (t >= lo).all() and (t <= hi).all()
    w = geometry.structure_matrix(q, P)[0]
    residual = np.linalg.norm(w @ t - f)
    assert residual == pytest.approx(alloc.wrench_error[0], abs=1e-9)
    scale = 1.0 + np.linalg.norm(f)
    if alloc.feasible[0]:
        assert residual < 1e-8 * scale
    if _feasible_by_lp(w, f, lo, hi):
        assert residual < 1e-6 * scale
    else:
        assert not alloc.feasible[0]
        best = lsq_linear(w, f, bounds=(lo, hi), method="bvls", tol=1e-12)
        assert residual <= np.linalg.norm(w @ best.x - f) + 1e-7 * scale


@settings(max_examples=300, deadline=None)
@given(positions, forces)
def test_feasible_solution_is_nearest_to_the_mid_tension(q, f):
    """KKT on the null-space line: moving along ±h toward T_mid must break a bound."""
    q, f = np.array(q), np.array(f)
    alloc = distribute_tensions(q, f, P)
    if not alloc.feasible[0]:
        return
    t = alloc.tensions[0]
    w = geometry.structure_matrix(q, P)[0]
    h = np.linalg.svd(w)[2][-1]  # independent null vector
    assert np.abs(w @ h).max() < 1e-12
    mid = 0.5 * (P.tension_min + P.tension_max)
    slope = h @ (t - mid)  # d/dλ of ½‖T + λh − T_mid‖² at λ = 0
    tol = 1e-7
    if slope > 1e-6:  # moving along −h would get closer: a bound must block it
        blocked = ((h > 1e-9) & (t <= P.tension_min + tol)) | (
            (h < -1e-9) & (t >= P.tension_max - tol)
        )
        assert blocked.any()
    elif slope < -1e-6:
        blocked = ((h > 1e-9) & (t >= P.tension_max - tol)) | (
            (h < -1e-9) & (t <= P.tension_min + tol)
        )
        assert blocked.any()


def test_batch_matches_one_by_one_and_parallel_path():
    rng = np.random.default_rng(3)
    n = 600  # above the parallel threshold
    q = rng.uniform([1, 1, 1], [19, 11, 8.5], size=(n, 3))
    f = rng.uniform([-200, -200, -100], [200, 200, 600], size=(n, 3))
    batch = distribute_tensions(q, f, P)
    assert 0 < batch.feasible.sum() < n  # both branches exercised
    for i in range(0, n, 37):
        one = distribute_tensions(q[i], f[i], P)
        np.testing.assert_array_equal(one.tensions[0], batch.tensions[i])
        assert one.feasible[0] == batch.feasible[i]


def test_infeasible_pull_downward_saturates_and_flags():
    # Cables only pull upward-ish: a large downward force is impossible; all cables go slack.
    alloc = distribute_tensions(np.array([10.0, 6.0, 5.0]), np.array([0.0, 0.0, -500.0]), P)
    assert not alloc.feasible[0]
    np.testing.assert_allclose(alloc.tensions[0], P.tension_min)
    assert alloc.wrench_error[0] > 400


def test_payload_in_pulley_plane_is_infeasible_but_bounded():
    alloc = distribute_tensions(np.array([10.0, 6.0, 10.0]), np.array([0.0, 0.0, 49.0]), P)
    assert not alloc.feasible[0]
    assert (alloc.tensions >= P.tension_min).all() and (alloc.tensions <= P.tension_max).all()


def test_non_finite_input_is_rejected():
    with pytest.raises(ValueError, match="finite"):
        distribute_tensions(np.array([np.nan, 6, 5]), np.array([0, 0, 49.0]), P)


def test_shapes_other_than_three_columns_are_named():
    for q, f in [(np.ones(2), np.ones(3)), (np.ones(4), np.ones(3)), (np.ones(3), np.ones(2))]:
        with pytest.raises(ValueError, match="must have 3 columns"):
            distribute_tensions(q, f, P)
