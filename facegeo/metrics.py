"""Image-comparison metrics over a region: PSNR and SSIM."""

from __future__ import annotations

import numpy as np

from .errors import InputError

__all__ = ["psnr", "ssim"]


def _pair(a, b, mask):
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if a.shape != b.shape:
        raise InputError(f"images differ in shape: {a.shape} vs {b.shape}")
    m = np.ones(a.shape[:2], bool) if mask is None else np.asarray(mask, dtype=bool)
    if m.shape != a.shape[:2]:
        raise InputError(f"mask: expected shape {a.shape[:2]}, got {m.shape}")
    if not m.any():
        raise InputError("mask selects no pixel")
    return a, b, m


def psnr(a, b, mask=None, *, peak: float = 255.0) -> float:
    """Peak signal-to-noise ratio (dB) of two images over ``mask`` (all channels); inf if equal."""
    a, b, m = _pair(a, b, mask)
    mse = float(np.mean((a[m] - b[m]) ** 2))
    return float("inf") if mse == 0 else 10.0 * np.log10(peak ** 2 / mse)


def ssim(a, b, mask=None, *, peak: float = 255.0, sigma: float = 1.5) -> float:
    """Mean structural similarity (Wang et al. 2004, Gaussian window ``sigma`` px) over ``mask``.

    Colour images are compared on their channel mean (luma-like grey).
    """
    import cv2

    a, b, m = _pair(a, b, mask)
    if a.ndim == 3:
        a, b = a.mean(axis=2), b.mean(axis=2)
    c1, c2 = (0.01 * peak) ** 2, (0.03 * peak) ** 2
    blur = lambda x: cv2.GaussianBlur(x, (0, 0), sigma)
    mu_a, mu_b = blur(a), blur(b)
    var_a = blur(a * a) - mu_a ** 2
    var_b = blur(b * b) - mu_b ** 2
    cov = blur(a * b) - mu_a * mu_b
    s = ((2 * mu_a * mu_b + c1) * (2 * cov + c2)) / ((mu_a ** 2 + mu_b ** 2 + c1) * (var_a + var_b + c2))
    return float(s[m].mean())
