"""Image resampling: warping images by backward maps, and bilinear samples of fields.

A *backward map* ``m`` is ``(H, W, 2)`` float32 absolute source coordinates (x, y) in pixels:
the output pixel ``(x, y)`` takes the source image value at ``m[y, x]`` (``cv2.remap``).
Pixel centres are integer coordinates, the top-left one is (0, 0). The field types and
operations on maps and flows (identity, flow <-> map, composition, Jacobians, fold checks) are
in :mod:`facegeo.flow.fields`; :data:`OUTSIDE` is defined here, at the lowest layer that needs
it, and re-exported there.
"""

from __future__ import annotations

import numpy as np

from ..errors import ShapeError, UnknownNameError
from ..validate import check_array

__all__ = ["OUTSIDE", "warp", "sample"]

OUTSIDE = -1000.0
"""Source coordinate of a backward-map pixel that has no source ("outside"): far off any image,
so :func:`warp` fills it with its border value (``cv2.remap`` treats NaN unpredictably)."""

_INTERP = {"nearest": 0, "bilinear": 1, "bicubic": 2}  # cv2.INTER_* values
_BORDER = {"constant": 0, "replicate": 1, "reflect": 4}  # cv2.BORDER_CONSTANT/REPLICATE/REFLECT_101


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
    m = check_array("backward_map", backward_map, (None, None, 2), np.float32, finite=False)
    if not np.isfinite(m).all():  # cv2.remap gives arbitrary values for NaN coordinates
        m = np.where(np.isfinite(m), m, np.float32(OUTSIDE))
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
