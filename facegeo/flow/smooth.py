"""Smoothing a projected flow to remove noise (thesis section 3.2.3: "The flow is further smoothed").

Mask-aware Gaussian smoothing by normalized convolution: ``(G * (m f)) / (G * m)`` on the mask
``m``, so values outside the face neither leak in nor pull the face boundary towards zero.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from ..validate import check_array

__all__ = ["smooth_flow"]


def smooth_flow(flow, mask=None, sigma: float = 2.0) -> np.ndarray:
    """Gaussian-smooth ``flow`` within ``mask`` (normalized convolution).

    Parameters
    ----------
    flow : (H, W, 2) float, pixels (values outside ``mask`` are ignored; may be NaN)
    mask : (H, W) bool, optional (default: where the flow is finite)
    sigma : float
        Gaussian standard deviation in pixels; 0 returns the input unchanged (as float32).

    Returns
    -------
    (H, W, 2) float32; smoothed on ``mask``, the input values elsewhere.
    """
    import cv2

    f = check_array("flow", flow, (None, None, 2), np.float32, finite=False)
    ok = np.isfinite(f).all(-1)
    m = ok if mask is None else check_array("mask", mask, f.shape[:2], np.bool_) & ok
    if not sigma >= 0:
        raise InputError(f"sigma: expected a non-negative number of pixels, got {sigma}")
    if sigma == 0 or not m.any():
        return f.copy()
    k = int(np.ceil(3 * sigma)) * 2 + 1
    w = m.astype(np.float32)
    num = cv2.GaussianBlur(np.where(m[..., None], f, 0).astype(np.float32), (k, k), sigma,
                           borderType=cv2.BORDER_CONSTANT)
    den = cv2.GaussianBlur(w, (k, k), sigma, borderType=cv2.BORDER_CONSTANT)
    out = f.copy()
    out[m] = num[m] / np.maximum(den[m], 1e-12)[:, None]
    return out
