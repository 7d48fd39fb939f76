"""The geometry module's contracts (:mod:`cable_env.sim.geometry`)."""

from __future__ import annotations

import numpy as np
import pytest
from formulas import OFF_CENTRE, PULLEYS

import cable_env  # noqa: F401  (registers CableRobot-v0)
from cable_env.sim import geometry
from cable_env.sim.params import PlantParams

P = PlantParams()


# ------------------------------------------------------------ geometry's contracts
def test_geometry_takes_one_position_or_a_batch_and_an_explicit_pulley_array():
    q = np.array([4.0, 3.0, 2.0])
    lengths = np.linalg.norm(PULLEYS - q, axis=1)
    np.testing.assert_allclose(geometry.cable_lengths(q, P), lengths[None], atol=1e-12)
    np.testing.assert_allclose(geometry.cable_lengths(q, PULLEYS), lengths[None], atol=1e-12)
    units = (PULLEYS - q) / lengths[:, None]
    np.testing.assert_allclose(geometry.unit_vectors(q, PULLEYS)[0], units, atol=1e-12)
    np.testing.assert_allclose(geometry.structure_matrix(q[None], P)[0], units.T, atol=1e-12)


@pytest.mark.parametrize(
    "q", [np.float64(3.0), np.zeros((2, 2)), np.zeros((2, 4)), np.zeros((2, 3, 3))]
)
def test_geometry_rejects_positions_of_the_wrong_shape(q):
    with pytest.raises(ValueError, match="positions must have shape"):
        geometry.cable_lengths(q, P)


@pytest.mark.parametrize("shape", [(4, 4), (3, 3), (12,)])
def test_geometry_rejects_a_pulley_array_of_the_wrong_shape(shape):
    with pytest.raises(ValueError, match="pulleys must have shape"):
        geometry.cable_lengths(np.array([10.0, 6.0, 5.0]), np.zeros(shape))


def test_geometry_null_vector_is_a_unit_vector_of_the_kernel():
    q = np.array(OFF_CENTRE)
    w = geometry.structure_matrix(q, P)
    h = geometry.null_vector(w)
    np.testing.assert_allclose(np.linalg.norm(h, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", w, h), 0.0, atol=1e-12)
    # The same direction as numpy's SVD null space, up to sign.
    for i in range(len(q)):
        ref = np.linalg.svd(w[i])[2][-1]
        assert abs(abs(ref @ h[i]) - 1.0) < 1e-12
