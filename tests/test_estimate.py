import numpy as np
import scipy.sparse as sp

from swarm.beams import beam_rows
from swarm.estimate import Reconstruction, plume_error


def test_lsqr_recovers_a_known_field_on_a_well_posed_system(open_world, rng):
    n = open_world.n_state
    truth = rng.random(n)
    rec = Reconstruction(n, r=1e-4, atol=1e-12, btol=1e-12, iter_lim=20000)
    # every voxel measured alone once plus random beams: full column rank
    eye = sp.identity(n, format="csr")
    for i in range(n):
        rec.add(eye[i], truth[i])
    ugv = np.c_[rng.integers(1, 19, 500) + 0.5, rng.integers(1, 19, 500) + 0.5, np.full(500, 0.5)]
    uav = np.c_[rng.integers(0, 20, 500) + 0.5, rng.integers(0, 20, 500) + 0.5, rng.integers(1, 10, 500) + 0.5]
    rows = beam_rows(open_world, ugv, uav, "exact")
    for i in np.flatnonzero(rows.valid):
        rec.add(rows.rows[i], float((rows.rows[i] @ truth)[0]))
    x = rec.solve()
    assert plume_error(x, truth) < 1e-5


def test_solution_is_the_stacked_regularised_least_squares(open_world, rng):
    n = open_world.n_state
    ugv = np.c_[rng.integers(1, 19, 300) + 0.5, rng.integers(1, 19, 300) + 0.5, np.full(300, 0.5)]
    uav = np.c_[rng.integers(0, 20, 300) + 0.5, rng.integers(0, 20, 300) + 0.5, np.full(300, 9.5)]
    rows = beam_rows(open_world, ugv, uav)
    y = rng.random(300) * 5
    r = 0.7
    rec = Reconstruction(n, r=r, atol=1e-12, btol=1e-12, iter_lim=50000)
    for i in range(150):
        rec.add(rows.rows[i], y[i])
    rec.solve()  # the later solve is warm-started from this one
    for i in range(150, 300):
        rec.add(rows.rows[i], y[i])
    x = rec.solve()
    m = rows.rows.toarray()
    direct = np.linalg.solve(m.T @ m + r * r * np.eye(n), m.T @ y)
    np.testing.assert_allclose(x, direct, atol=1e-6)
    assert rec.crossings.sum() == rows.rows.nnz


def test_variance_is_the_diagonal_of_the_inverse_normal_matrix(rng):
    rec = Reconstruction(6, r=0.5)
    m = sp.random(10, 6, density=0.5, random_state=1, format="csr")
    for i in range(10):
        rec.add(m[i], 1.0)
    dense = m.toarray()
    want = np.diag(np.linalg.inv(dense.T @ dense + 0.25 * np.eye(6)))
    np.testing.assert_allclose(rec.variance(), want, rtol=1e-10)


def test_plume_error_is_the_nrmse():
    truth = np.array([0.0, 1.0, 1.0, 0.0])
    est = np.array([0.5, 1.0, 0.0, 0.0])
    want = np.sqrt((0.25 + 1.0) / 4) / np.sqrt(2 / 4)
    assert abs(plume_error(est, truth) - want) < 1e-15
    assert plume_error(np.zeros(4), truth) == 1.0
    assert plume_error(truth, truth) == 0.0
