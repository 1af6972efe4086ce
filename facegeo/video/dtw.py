"""Dynamic time warping of expression trajectories (thesis 4.3, Fig. 4.6).

The desired trajectory ``beta'`` (one row per output frame) is aligned to the trajectory of the
input video ``beta`` (one row per source frame) under the distance
``D(i, j) = |beta'_i - beta_j|_2``: the alignment is a path of cells ``(i, j)`` from ``(0, 0)`` to
``(M - 1, N - 1)`` whose steps are ``(1, 0)``, ``(0, 1)`` or ``(1, 1)`` (monotone and continuous)
and whose summed distance is least. :func:`source_frames` turns the path into one source frame
per output frame, the frame the expression editor warps (:mod:`facegeo.apps.video_edit`).

The accumulated cost is filled row by row in numpy: within a row,
``A(i, j) = C(i, j) + min(A(i-1, j-1), A(i-1, j), A(i, j-1))`` unrolls into a prefix minimum,
``A(i, j) = S_j + min_{k <= j} (C(i, k) + min(A(i-1, k-1), A(i-1, k)) - S_k)`` with ``S`` the
running sum of the row's distances, so a row is a handful of vectorised operations.

>>> import numpy as np
>>> src = np.linspace(0, 1, 6)[:, None]
>>> source_frames(src[::2], src).tolist()
[0, 2, 4]
"""

from __future__ import annotations

import numpy as np

from ..errors import ShapeError
from ..validate import check_array

__all__ = ["dtw_path", "source_frames", "accumulated_cost"]


def _sequences(desired, source) -> tuple[np.ndarray, np.ndarray]:
    d = np.asarray(desired, dtype=np.float64)
    s = np.asarray(source, dtype=np.float64)
    d = d[:, None] if d.ndim == 1 else d
    s = s[:, None] if s.ndim == 1 else s
    d = check_array("desired", d, (None, None))
    s = check_array("source", s, (None, d.shape[1]))
    if len(d) == 0 or len(s) == 0:
        raise ShapeError(f"desired and source need at least one frame each, got {len(d)} and {len(s)}")
    return d, s


def accumulated_cost(cost) -> np.ndarray:
    """``(M, N)`` float64 least summed distance of a monotone, continuous path from ``(0, 0)`` to each cell.

    Parameters
    ----------
    cost : (M, N) float, finite, >= 0
        Local distances.
    """
    c = check_array("cost", cost, (None, None))
    m, n = c.shape
    acc = np.empty((m, n))
    acc[0] = np.cumsum(c[0])
    for i in range(1, m):
        row = c[i]
        prev = acc[i - 1]
        # best predecessor from the row above: (i-1, j) or (i-1, j-1)
        above = prev.copy()
        np.minimum(above[1:], prev[:-1], out=above[1:])
        run = np.cumsum(row)
        start = row + above - run   # a path entering row i at k, then moving right to j
        acc[i] = run + np.minimum.accumulate(start)
    return acc


def dtw_path(desired, source) -> tuple[np.ndarray, np.ndarray]:
    """Least-distance monotone alignment of ``desired (M, E)`` to ``source (N, E)``.

    Parameters
    ----------
    desired : (M, E) float
        The wanted expression coefficients, one row per output frame (1-D: E = 1).
    source : (N, E) float
        The expression coefficients of the input frames.

    Returns
    -------
    path : (K, 2) int64
        Cells ``(i, j)`` (output frame, source frame), from ``(0, 0)`` to ``(M - 1, N - 1)``; each
        step increases ``i``, ``j`` or both by one; ``max(M, N) <= K <= M + N - 1``. Among equal
        costs the diagonal step is preferred, so equal sequences give the diagonal.
    cost : (M, N) float64
        The distance matrix ``D(i, j) = |desired_i - source_j|_2`` (Fig. 4.6's background).

    Raises
    ------
    ShapeError
        Not 2-D, different numbers of columns, an empty sequence; ``ValueError`` for non-finite values.
    """
    from scipy.spatial.distance import cdist

    d, s = _sequences(desired, source)
    cost = cdist(d, s)
    acc = accumulated_cost(cost)
    i, j = len(d) - 1, len(s) - 1
    steps = [(i, j)]
    while i > 0 or j > 0:
        if i == 0:
            j -= 1
        elif j == 0:
            i -= 1
        else:
            diag, up, left = acc[i - 1, j - 1], acc[i - 1, j], acc[i, j - 1]
            if diag <= up and diag <= left:
                i, j = i - 1, j - 1
            elif up <= left:
                i -= 1
            else:
                j -= 1
        steps.append((i, j))
    return np.asarray(steps[::-1], dtype=np.int64), cost


def source_frames(desired, source) -> np.ndarray:
    """One source frame per output frame: ``(M,)`` int64, non-decreasing.

    Along :func:`dtw_path`, an output frame ``i`` may be paired with a run of source frames; the
    one of least distance is taken (the first among equals).

    Parameters
    ----------
    desired : (M, E) float; source : (N, E) float (see :func:`dtw_path`)
    """
    path, cost = dtw_path(desired, source)
    d = cost[path[:, 0], path[:, 1]]
    # sort by (i, distance, j) and keep the first cell of each i
    order = np.lexsort((path[:, 1], d, path[:, 0]))
    first = np.r_[True, np.diff(path[order, 0]) > 0]
    return path[order[first], 1].copy()
