"""Poisson blending of a region of one image into another (Perez et al. 2003), solved exactly.

OpenCV's ``seamlessClone`` was measured to flatten per-pixel texture (on white-noise texture
its result kept about a tenth of the source gradients), which is exactly the skin detail a face
composite needs, so the discrete Poisson equation is solved here with a sparse direct solver.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from ..validate import check_array

__all__ = ["poisson_blend"]


def poisson_blend(source, target, mask, *, mixed: bool = False) -> np.ndarray:
    """Blend ``source`` into ``target`` inside ``mask``; both aligned (same pixel grid).

    Solves, for every masked pixel p with 4-neighbours q,
    ``4 f_p - sum_{q in mask} f_q = sum_{q not in mask} target_q + sum_q v_pq`` with guidance
    ``v_pq = source_p - source_q`` (``mixed=True``: the larger in magnitude of the source's and
    the target's difference). Pixels on the image border are treated as outside the mask.

    Parameters
    ----------
    source, target : (H, W, 3) uint8 RGB, same size
    mask : (H, W) bool

    Returns
    -------
    (H, W, 3) uint8 RGB
    """
    from .laplacian import grid_laplacian

    src = check_array("source", source, (None, None, 3), np.uint8).astype(np.float64)
    dst = check_array("target", target, (None, None, 3), np.uint8)
    if src.shape != dst.shape:
        raise InputError(f"source and target differ in shape: {src.shape} vs {dst.shape}")
    m = np.asarray(mask, dtype=bool).copy()
    if m.shape != src.shape[:2]:
        raise InputError(f"mask: expected shape {src.shape[:2]}, got {m.shape}")
    m[[0, -1], :] = False
    m[:, [0, -1]] = False
    out = dst.copy()
    if not m.any():
        return out
    tgt = dst.astype(np.float64)
    # no mask pixel lies on the image border, so every row is 4 f_p - sum_{q in mask} f_q
    lap = grid_laplacian(m, offsets=((-1, 0), (1, 0), (0, -1), (0, 1)))
    ys, xs = lap.ys, lap.xs
    rhs = np.zeros((lap.n, 3))
    for _rows, qy, qx, inside in lap.neighbours:  # rows = all unknowns, in order
        guide = src[ys, xs] - src[qy, qx]
        if mixed:
            alt = tgt[ys, xs] - tgt[qy, qx]
            guide = np.where(np.abs(alt) > np.abs(guide), alt, guide)
        rhs += guide
        rhs[~inside] += tgt[qy[~inside], qx[~inside]]
    f = lap.solve(rhs)
    out[ys, xs] = np.clip(np.round(f), 0, 255).astype(np.uint8)
    return out
