"""The sparse 5-point grid Laplacian over a pixel mask, shared by the harmonic fill of
:func:`facegeo.flow.harmonic_fill` and the Poisson blend of :func:`facegeo.imageops.blend.poisson_blend`.

The unknowns are the pixels of a mask. Row ``p`` of the matrix is ``deg_p f_p - sum_q f_q``
over the 4-neighbours ``q`` of ``p`` that lie inside the image, ``deg_p`` their count (so the
image edge is a free, Neumann, edge; a mask that leaves out the image's border pixels gives the
plain ``4 f_p - sum_q f_q``) and the sum runs over the neighbours that are unknowns too. The
other neighbours are the caller's Dirichlet values: :attr:`GridLaplacian.neighbours` lists them
per stencil direction, so each caller adds its own boundary and guidance terms to the right-hand
side.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..validate import check_array

__all__ = ["STENCIL", "GridLaplacian", "grid_laplacian"]

STENCIL = ((0, 1), (0, -1), (1, 0), (-1, 0))
"""The 4-neighbour offsets ``(dy, dx)``, in the order :func:`grid_laplacian` lists them by default."""


@dataclass(frozen=True)
class GridLaplacian:
    """A 5-point Laplacian over the ``n`` pixels of a mask, with what callers need for the right-hand side.

    Attributes
    ----------
    matrix : (n, n) scipy.sparse.csc_matrix, float64
        ``deg_p`` on the diagonal, -1 between 4-adjacent unknowns (symmetric, positive
        semi-definite; definite where every connected part of the mask touches a Dirichlet pixel).
    index : (H, W) int64
        Row of each unknown pixel, -1 elsewhere.
    ys, xs : (n,) int64
        Row and column of each unknown (row-major order).
    neighbours : tuple of (rows, qy, qx, unknown)
        One entry per stencil offset: the unknowns ``rows (k,)`` whose neighbour ``(qy, qx)``
        (``(k,)`` each) at that offset lies in the image, and ``unknown (k,)`` bool, whether that
        neighbour is an unknown too (False: a Dirichlet neighbour).
    """

    matrix: object
    index: np.ndarray
    ys: np.ndarray
    xs: np.ndarray
    neighbours: tuple

    @property
    def n(self) -> int:
        """Number of unknowns."""
        return len(self.ys)

    def solve(self, rhs) -> np.ndarray:
        """``matrix^-1 rhs`` by sparse LU (minimum-degree ordering on ``A^T + A``, which suits the
        5-point stencil); ``rhs`` is ``(n,)`` or ``(n, k)`` float64."""
        from scipy.sparse.linalg import splu

        return splu(self.matrix, permc_spec="MMD_AT_PLUS_A").solve(rhs)


def grid_laplacian(mask, offsets=STENCIL) -> GridLaplacian:
    """The 5-point Laplacian over the pixels of ``mask`` (see the module docstring).

    Parameters
    ----------
    mask : (H, W) bool
        The unknown pixels.
    offsets : sequence of 4 (dy, dx)
        The order in which :attr:`GridLaplacian.neighbours` lists the stencil directions (it fixes
        the order in which a caller sums its right-hand side).

    Returns
    -------
    GridLaplacian
    """
    import scipy.sparse as sp

    m = check_array("mask", mask, (None, None), np.bool_)
    h, w = m.shape
    ys, xs = np.nonzero(m)
    n = len(ys)
    index = np.full((h, w), -1, np.int64)
    index[ys, xs] = np.arange(n)
    diag = np.zeros(n)
    rows, cols, neighbours = [], [], []
    for dy, dx in offsets:
        qy, qx = ys + dy, xs + dx
        inside = (qy >= 0) & (qy < h) & (qx >= 0) & (qx < w)
        diag += inside
        src = np.nonzero(inside)[0]
        qy, qx = qy[inside], qx[inside]
        q = index[qy, qx]
        unknown = q >= 0
        rows.append(src[unknown])
        cols.append(q[unknown])
        neighbours.append((src, qy, qx, unknown))
    r = np.concatenate(rows)
    c = np.concatenate(cols)
    matrix = sp.csc_matrix((np.concatenate([diag, -np.ones(len(r))]),
                            (np.concatenate([np.arange(n), r]), np.concatenate([np.arange(n), c]))), shape=(n, n))
    return GridLaplacian(matrix, index, ys, xs, tuple(neighbours))
