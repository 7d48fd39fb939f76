"""Capacity margin of the wrench set, against linear programs solved by scipy."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog, lsq_linear

from cable_env.sim import geometry
from cable_env.sim import layout as L
from cable_env.sim.capacity import capacity_margin, capacity_margin_one, facet_normals
from cable_env.sim.params import PlantParams, plant_row

P = PlantParams()

positions = st.tuples(st.floats(0.5, 19.5), st.floats(0.5, 11.5), st.floats(0.5, 9.0))
forces = st.tuples(st.floats(-150, 150), st.floats(-150, 150), st.floats(-60, 500))
bounds = st.tuples(st.floats(1.0, 60.0), st.floats(10.0, 400.0))


def _plant(lo: float, width: float) -> PlantParams:
    return PlantParams(tension_min=lo, tension_max=lo + width)


def _support_lp(w: np.ndarray, n: np.ndarray, lo: float, hi: float) -> float:
    """h(n) = max n·W T over the tension box, by linprog."""
    res = linprog(-(n @ w), bounds=[(lo, hi)] * 4, method="highs")
    assert res.status == 0
    return -res.fun


def _feasible_lp(w: np.ndarray, f: np.ndarray, lo: float, hi: float) -> bool:
    res = linprog(np.zeros(4), A_eq=w, b_eq=f, bounds=[(lo, hi)] * 4, method="highs")
    return res.status == 0


def _ray_exit_lp(w: np.ndarray, f: np.ndarray, d: np.ndarray, lo: float, hi: float) -> float:
    """max t such that f + t d ∈ Z (variables T_1..T_4, t), by linprog."""
    a_eq = np.hstack([w, -d[:, None]])
    res = linprog(
        np.r_[np.zeros(4), -1.0],
        A_eq=a_eq,
        b_eq=f,
        bounds=[(lo, hi)] * 4 + [(None, None)],
        method="highs",
    )
    assert res.status == 0
    return -res.fun


def _facets_by_cross_products(w: np.ndarray) -> list[np.ndarray]:
    out = []
    for i in range(4):
        for j in range(i + 1, 4):
            n = np.cross(w[:, i], w[:, j])
            out.append(n / np.linalg.norm(n))
    return out


@settings(max_examples=150, deadline=None)
@given(positions, forces, bounds)
def test_sign_agrees_with_lp_feasibility(q, f, b):
    q, f = np.array(q), np.array(f)
    plant = _plant(*b)
    margin = capacity_margin(q, f, plant)[0]
    if abs(margin) < 1e-6:
        return  # on the boundary to rounding: either answer is right
    w = geometry.structure_matrix(q, plant)[0]
    assert (margin > 0) == _feasible_lp(w, f, plant.tension_min, plant.tension_max)


@settings(max_examples=100, deadline=None)
@given(positions, forces, bounds)
def test_inside_the_margin_is_the_distance_to_the_boundary(q, f, b):
    q, f = np.array(q), np.array(f)
    plant = _plant(*b)
    lo, hi = plant.tension_min, plant.tension_max
    margin = capacity_margin(q, f, plant)[0]
    if margin <= 1e-6:
        return
    w = geometry.structure_matrix(q, plant)[0]
    # The distance to the boundary of a polytope is the least facet-plane distance; the
    # facet planes' offsets come from LPs, not from the formula under test.
    normals = _facets_by_cross_products(w)
    slacks = [_support_lp(w, s * n, lo, hi) - s * n @ f for n in normals for s in (1.0, -1.0)]
    assert margin == pytest.approx(min(slacks), abs=1e-6 * (1 + hi))
    # No direction at all gets closer to the boundary than the margin.
    rng = np.random.default_rng(0)
    for d in rng.standard_normal((6, 3)):
        d /= np.linalg.norm(d)
        assert _ray_exit_lp(w, f, d, lo, hi) >= margin - 1e-6 * (1 + hi)
    # Along the binding facet's outward normal the boundary is exactly margin away.
    best = int(np.argmin(slacks))
    n = normals[best // 2] * (1.0 if best % 2 == 0 else -1.0)
    assert _ray_exit_lp(w, f, n, lo, hi) == pytest.approx(margin, abs=1e-6 * (1 + hi))


@settings(max_examples=100, deadline=None)
@given(positions, forces, bounds)
def test_outside_the_margin_is_a_lower_bound_of_the_distance(q, f, b):
    q, f = np.array(q), np.array(f)
    plant = _plant(*b)
    margin = capacity_margin(q, f, plant)[0]
    if margin >= -1e-6:
        return
    w = geometry.structure_matrix(q, plant)[0]
    best = lsq_linear(w, f, bounds=(plant.tension_min, plant.tension_max), method="bvls", tol=1e-12)
    distance = np.linalg.norm(w @ best.x - f)  # the exact distance from f to Z
    assert distance > 0
    assert -margin <= distance + 1e-6 * (1 + plant.tension_max)


@settings(max_examples=200, deadline=None)
@given(positions, forces, forces, bounds)
def test_margin_is_one_lipschitz_in_the_force(q, f1, f2, b):
    plant = _plant(*b)
    q, f1, f2 = np.array(q), np.array(f1), np.array(f2)
    m = capacity_margin(np.stack([q, q]), np.stack([f1, f2]), plant)
    assert abs(m[0] - m[1]) <= np.linalg.norm(f1 - f2) + 1e-9


def test_compiled_scalar_matches_the_batched_form():
    rng = np.random.default_rng(1)
    q = rng.uniform([0.5, 0.5, 0.5], [19.5, 11.5, 9.5], (500, 3))
    f = rng.normal([0.0, 0.0, 60.0], [80.0, 80.0, 100.0], (500, 3))
    plant = _plant(3.0, 300.0)
    row = plant_row(plant)
    one = np.array([capacity_margin_one(row, *q[i], *f[i]) for i in range(len(q))])
    batch = capacity_margin(q, f, plant)
    np.testing.assert_allclose(one, batch, rtol=1e-12, atol=1e-10)
    assert (batch > 0).any() and (batch < 0).any()


def test_facet_normals_are_unit_and_orthogonal_to_their_cables():
    q = np.array([[3.0, 4.0, 5.0], [10.0, 6.0, 2.0]])
    normals, valid = facet_normals(q, P)
    assert valid.all()
    np.testing.assert_allclose(np.linalg.norm(normals, axis=-1), 1.0)
    u = geometry.unit_vectors(q, P)
    for p, (i, j) in enumerate([(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)]):
        np.testing.assert_allclose(np.einsum("nj,nj->n", normals[:, p], u[:, i]), 0, atol=1e-12)
        np.testing.assert_allclose(np.einsum("nj,nj->n", normals[:, p], u[:, j]), 0, atol=1e-12)


def test_antiparallel_cables_in_the_pulley_plane():
    # Between pulleys B1 and B2 on the frame's edge: u_1 = −u_2, every cable in z = H. The
    # wrench set is flat, so any vertical force is outside by exactly its size.
    q = np.array([10.0, 0.0, 10.0])
    normals, valid = facet_normals(q, P)
    assert not valid[0, 0] and valid[0, 1:].all()
    np.testing.assert_array_equal(normals[0, 0], 0.0)
    for fz in (-30.0, 20.0):
        f = np.array([0.0, 100.0, fz])
        assert capacity_margin(q, f, P)[0] == pytest.approx(-abs(fz), abs=1e-9)
        assert capacity_margin_one(plant_row(P), *q, *f) == pytest.approx(-abs(fz), abs=1e-9)


def test_all_cables_parallel_gives_minus_the_distance_to_the_segment():
    row = plant_row(P)
    row[L.P_PULLEYS : L.P_PULLEYS + 12] = [0, 0, 10, 0, 0, 20, 0, 0, 30, 0, 0, 40]
    # Z is the segment from 4 T_min to 4 T_max along +z: [20, 1000] N.
    assert capacity_margin_one(row, 0.0, 0.0, 0.0, 3.0, 4.0, 500.0) == pytest.approx(-5.0)
    assert capacity_margin_one(row, 0.0, 0.0, 0.0, 0.0, 0.0, 1010.0) == pytest.approx(-10.0)
    assert capacity_margin_one(row, 0.0, 0.0, 0.0, 0.0, 0.0, 500.0) == pytest.approx(0.0)


def test_bad_input_is_named():
    with pytest.raises(ValueError, match="position must have shape"):
        capacity_margin(np.zeros((2, 2)), np.zeros(3), P)
    with pytest.raises(ValueError, match="force must be finite"):
        capacity_margin(np.ones(3), np.array([0.0, np.nan, 0.0]), P)
    with pytest.raises(ValueError, match="batches differ"):
        capacity_margin(np.ones((2, 3)), np.ones((3, 3)), P)
