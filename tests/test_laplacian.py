"""facegeo.imageops.laplacian: the 5-point grid Laplacian shared by the harmonic fill and the Poisson blend."""

import numpy as np
import pytest

from facegeo.errors import ShapeError
from facegeo.imageops import grid_laplacian


def _dense(mask):
    """Independent loop construction: deg_p on the diagonal (in-image neighbours), -1 to masked neighbours."""
    h, w = mask.shape
    pix = [(i, j) for i in range(h) for j in range(w) if mask[i, j]]
    row = {p: k for k, p in enumerate(pix)}
    a = np.zeros((len(pix), len(pix)))
    for k, (i, j) in enumerate(pix):
        for di, dj in ((0, 1), (0, -1), (1, 0), (-1, 0)):
            q = (i + di, j + dj)
            if 0 <= q[0] < h and 0 <= q[1] < w:
                a[k, k] += 1
                if q in row:
                    a[k, row[q]] -= 1
    return a


def test_matrix_matches_a_loop_construction_with_neumann_image_edge():
    rng = np.random.default_rng(5)
    mask = rng.random((7, 9)) < 0.6
    mask[0, 0] = mask[6, 4] = True  # a corner (2 neighbours) and an edge pixel (3)
    lap = grid_laplacian(mask)
    a = lap.matrix.toarray()
    np.testing.assert_array_equal(a, _dense(mask))
    np.testing.assert_array_equal(a, a.T)
    assert a[lap.index[0, 0], lap.index[0, 0]] == 2 and a[lap.index[6, 4], lap.index[6, 4]] == 3
    assert lap.n == mask.sum() and (lap.index[mask] == np.arange(lap.n)).all() and (lap.index[~mask] == -1).all()
    np.testing.assert_array_equal(mask[lap.ys, lap.xs], True)


def test_neighbours_list_every_in_image_neighbour_once_per_direction():
    mask = np.zeros((5, 6), bool)
    mask[1:4, 0:3] = True
    offsets = ((-1, 0), (1, 0), (0, -1), (0, 1))
    lap = grid_laplacian(mask, offsets)
    assert len(lap.neighbours) == 4
    for (dy, dx), (rows, qy, qx, unknown) in zip(offsets, lap.neighbours):
        np.testing.assert_array_equal(qy, lap.ys[rows] + dy)
        np.testing.assert_array_equal(qx, lap.xs[rows] + dx)
        np.testing.assert_array_equal(unknown, mask[qy, qx])
    # column 0 has no left neighbour: that direction lists only the other 6 unknowns
    assert len(lap.neighbours[2][0]) == 6 and len(lap.neighbours[3][0]) == 9


def test_solve_reproduces_a_discrete_harmonic_function():
    # u = x + 2y is discretely harmonic: Dirichlet values from it on a ring give it back inside
    h, w = 12, 15
    y, x = np.mgrid[0:h, 0:w].astype(float)
    u = x + 2 * y
    mask = np.zeros((h, w), bool)
    mask[1:-1, 1:-1] = True
    lap = grid_laplacian(mask)
    rhs = np.zeros(lap.n)
    for rows, qy, qx, unknown in lap.neighbours:
        rhs[rows[~unknown]] += u[qy[~unknown], qx[~unknown]]
    np.testing.assert_allclose(lap.solve(rhs), u[mask], atol=1e-10)


def test_bad_mask():
    with pytest.raises(ShapeError):
        grid_laplacian(np.zeros((3, 3, 2), bool))
