"""Warping images by backward maps, composing maps, and checking maps for folds.

A *backward map* ``m`` is ``(H, W, 2)`` float32 absolute source coordinates (x, y) in pixels:
the output pixel ``(x, y)`` takes the source image value at ``m[y, x]`` (``cv2.remap``).
A *flow* ``f`` is ``(H, W, 2)`` float32 displacement (dx, dy); as a backward map it means
``m = identity + f``. Pixel centres are integer coordinates, the top-left one is (0, 0).
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError, ShapeError, UnknownNameError
from ..validate import check_array

__all__ = ["warp", "identity_map", "flow_to_map", "map_to_flow", "compose_maps", "sample",
           "jacobian_determinant", "is_fold_free"]

_INTERP = {"nearest": 0, "bilinear": 1, "bicubic": 2}  # cv2.INTER_* values
_BORDER = {"constant": 0, "replicate": 1, "reflect": 4}  # cv2.BORDER_CONSTANT/REPLICATE/REFLECT_101


def _field(name: str, value, finite: bool = True) -> np.ndarray:
    return check_array(name, value, (None, None, 2), np.float32, finite=finite)


def identity_map(size) -> np.ndarray:
    """``(H, W, 2)`` float32 backward map that copies the image: ``m[y, x] = (x, y)``.

    ``size`` is an int (square) or ``(height, width)``.
    """
    from ..validate import check_size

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


def warp(image, backward_map, *, interpolation: str = "bilinear", border: str = "constant",
         border_value=0, out: np.ndarray | None = None) -> np.ndarray:
    """Resample ``image`` at the source coordinates of ``backward_map`` (``cv2.remap``).

    Parameters
    ----------
    image : (h, w) or (h, w, c) array, uint8 / uint16 / float32 / float64
        Source image; any number of channels.
    backward_map : (H, W, 2) float32
        Absolute source coordinates (x, y) in pixels for every output pixel; non-finite ones
        count as outside the source.
    interpolation : {"bilinear", "bicubic", "nearest"}
    border : {"constant", "replicate", "reflect"}
        Values for coordinates outside the source ("reflect" mirrors without repeating the edge).
    border_value : scalar or sequence
        Fill value for ``border="constant"``.
    out : (H, W[, c]) array, optional
        Output buffer of the image's dtype to reuse.

    Returns
    -------
    (H, W) or (H, W, c) array of the image's dtype.

    Notes
    -----
    OpenCV resolves sub-pixel positions to 1/32 pixel in bilinear and bicubic modes.
    """
    import cv2

    if interpolation not in _INTERP:
        raise UnknownNameError(f"unknown interpolation {interpolation!r}; known: {', '.join(_INTERP)}")
    if border not in _BORDER:
        raise UnknownNameError(f"unknown border {border!r}; known: {', '.join(_BORDER)}")
    img = np.asarray(image)
    if img.ndim not in (2, 3) or img.shape[0] == 0 or img.shape[1] == 0:
        raise ShapeError(f"image: expected shape (h, w) or (h, w, c), got {img.shape}")
    if img.dtype == np.bool_:
        img = img.astype(np.uint8)
    if img.dtype not in (np.uint8, np.uint16, np.int16, np.float32, np.float64):
        img = img.astype(np.float32)
    m = _field("backward_map", backward_map, finite=False)
    if not np.isfinite(m).all():  # cv2.remap gives arbitrary values for NaN coordinates
        m = np.where(np.isfinite(m), m, np.float32(-1000.0))
    bv = border_value
    if np.ndim(bv) == 0:
        bv = (float(bv),) * 4
    args = dict(interpolation=_INTERP[interpolation], borderMode=_BORDER[border],
                borderValue=tuple(float(v) for v in bv))
    channels = 1 if img.ndim == 2 else img.shape[2]
    if channels <= 4:
        res = cv2.remap(np.ascontiguousarray(img), m, None, dst=out, **args)
        if img.ndim == 3 and res.ndim == 2:
            res = res[..., None]
        return res
    res = np.empty(m.shape[:2] + (channels,), img.dtype) if out is None else out
    for c0 in range(0, channels, 4):
        c1 = min(c0 + 4, channels)
        part = cv2.remap(np.ascontiguousarray(img[..., c0:c1]), m, None, **args)
        res[..., c0:c1] = part.reshape(m.shape[:2] + (c1 - c0,))
    return res


def sample(field, points, *, mode: str = "nearest") -> np.ndarray:
    """Bilinear samples of ``field (H, W, k)`` at ``points (..., 2)`` (x, y) in full float precision.

    ``mode`` is how positions outside the grid are handled ("nearest" extends the edge values,
    "constant" gives 0). Returns ``(..., k)`` float64.
    """
    from scipy.ndimage import map_coordinates

    f = np.asarray(field)
    if f.ndim == 2:
        f = f[..., None]
    if f.ndim != 3:
        raise ShapeError(f"field: expected shape (H, W) or (H, W, k), got {np.shape(field)}")
    p = np.asarray(points, dtype=np.float64)
    if p.shape[-1:] != (2,):
        raise ShapeError(f"points: expected shape (..., 2), got {p.shape}")
    coords = np.stack([p[..., 1].ravel(), p[..., 0].ravel()])
    res = np.stack([map_coordinates(f[..., k].astype(np.float64), coords, order=1, mode=mode)
                    for k in range(f.shape[2])], axis=-1)
    return res.reshape(p.shape[:-1] + (f.shape[2],))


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
