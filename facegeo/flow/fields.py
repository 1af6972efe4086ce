"""Flow and backward-map fields: the identity map, conversions, composition, Jacobians, folds.

A *backward map* ``m`` is ``(H, W, 2)`` float32 absolute source coordinates (x, y) in pixels:
the output pixel ``(x, y)`` takes the source image value at ``m[y, x]``
(:func:`facegeo.imageops.warp`, ``cv2.remap``). A *flow* ``f`` is ``(H, W, 2)`` float32
displacement (dx, dy); as a backward map it means ``m = identity + f``. Pixel centres are
integer coordinates, the top-left one is (0, 0). :data:`OUTSIDE` is the source coordinate of a
pixel that has no source.

Image resampling (``warp``, ``sample``) stays in :mod:`facegeo.imageops.warp`, one layer below.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError, ShapeError, UnknownNameError
from ..imageops.warp import OUTSIDE, sample
from ..validate import check_array, check_size

__all__ = ["OUTSIDE", "identity_map", "flow_to_map", "map_to_flow", "compose_maps", "jacobian_determinant",
           "is_fold_free"]


def _field(name: str, value, finite: bool = True) -> np.ndarray:
    return check_array(name, value, (None, None, 2), np.float32, finite=finite)


def identity_map(size) -> np.ndarray:
    """``(H, W, 2)`` float32 backward map that copies the image: ``m[y, x] = (x, y)``.

    ``size`` is an int (square) or ``(height, width)``.
    """
    h, w = check_size("size", size)
    m = np.empty((h, w, 2), np.float32)
    m[..., 0] = np.arange(w, dtype=np.float32)[None, :]
    m[..., 1] = np.arange(h, dtype=np.float32)[:, None]
    return m


def flow_to_map(flow) -> np.ndarray:
    """Displacement ``(H, W, 2)`` -> backward map ``identity + flow`` (float32)."""
    f = _field("flow", flow)
    return identity_map(f.shape[:2]) + f


def map_to_flow(backward_map) -> np.ndarray:
    """Backward map ``(H, W, 2)`` -> displacement ``map - identity`` (float32)."""
    m = _field("backward_map", backward_map)
    return m - identity_map(m.shape[:2])


def compose_maps(a, b) -> np.ndarray:
    """Backward map of "warp by ``b``, then warp the result by ``a``".

    ``warp(warp(img, b), a)[x] = img(b(a(x)))``, so the result is ``c(x) = b(a(x))``: the map
    ``b`` sampled (bilinearly, full float precision) at the positions ``a(x)``. Where ``a(x)``
    falls outside ``b``'s grid, ``b``'s displacement at the nearest edge pixel is used.

    Parameters
    ----------
    a : (H, W, 2) float32 backward map (output grid of the result)
    b : (h, w, 2) float32 backward map (its source grid is the image's)

    Returns
    -------
    (H, W, 2) float32 backward map.
    """
    am = _field("a", a)
    fb = map_to_flow(b)
    return (am + sample(fb, am).astype(np.float32)).astype(np.float32)


def _diffs(field):
    """One-sided differences along x and y: forward and backward, NaN where not defined."""
    f = field.astype(np.float64)
    h, w = f.shape[:2]
    fx = np.full_like(f, np.nan)
    fy = np.full_like(f, np.nan)
    fx[:, : w - 1] = f[:, 1:] - f[:, :-1]  # forward x at column j (j -> j+1)
    fy[: h - 1] = f[1:] - f[:-1]
    bx = np.full_like(f, np.nan)
    by = np.full_like(f, np.nan)
    bx[:, 1:] = fx[:, : w - 1]
    by[1:] = fy[: h - 1]
    return fx, bx, fy, by


def jacobian_determinant(field, *, kind: str = "map", scheme: str = "central") -> np.ndarray:
    """Determinant of the Jacobian of a backward map or flow at every pixel.

    Parameters
    ----------
    field : (H, W, 2) float
        Backward map (``kind="map"``) or displacement (``kind="flow"``; the map is identity + flow).
    kind : {"map", "flow"}
    scheme : {"central", "min"}
        "central": central differences (one-sided on the image edge), ``numpy.gradient``.
        "min": the smallest of the four one-sided Jacobians (forward/backward in x, forward/
        backward in y), i.e. the signed area ratio of the four grid triangles around the pixel;
        positive everywhere iff the map, linear on those triangles, preserves orientation.

    Returns
    -------
    (H, W) float64; > 0 where the map is locally orientation preserving (no fold), 1 for identity.
    """
    if kind not in ("map", "flow"):
        raise UnknownNameError(f"unknown kind {kind!r}; known: map, flow")
    f = _field("field", field, finite=False)
    if f.shape[0] < 2 or f.shape[1] < 2:
        raise ShapeError(f"field: expected at least 2 x 2 pixels, got {f.shape[:2]}")
    m = f if kind == "map" else f.astype(np.float64) + identity_map(f.shape[:2])
    m = m.astype(np.float64)
    if scheme == "central":
        gy, gx = np.gradient(m, axis=(0, 1))
        return gx[..., 0] * gy[..., 1] - gx[..., 1] * gy[..., 0]
    if scheme != "min":
        raise UnknownNameError(f"unknown scheme {scheme!r}; known: central, min")
    fx, bx, fy, by = _diffs(m)
    dets = [dx[..., 0] * dy[..., 1] - dx[..., 1] * dy[..., 0] for dx in (fx, bx) for dy in (fy, by)]
    return np.fmin.reduce(dets)  # NaN (edge) entries are ignored


def is_fold_free(field, *, kind: str = "map", mask=None, eps: float = 0.0) -> bool:
    """True if the map has no fold: ``jacobian_determinant(..., scheme="min") > eps`` at every pixel.

    Parameters
    ----------
    field : (H, W, 2) float, backward map or flow (``kind``)
    mask : (H, W) bool, optional
        Check only these pixels (default: all).
    eps : float
        Smallest determinant accepted.
    """
    det = jacobian_determinant(field, kind=kind, scheme="min")
    if mask is not None:
        mk = check_array("mask", mask, det.shape, np.bool_)
        det = det[mk]
    if det.size == 0:
        return True
    if np.isnan(det).all():
        raise InputError("field: determinants not defined (NaN)")
    return bool(np.all(det > eps))
