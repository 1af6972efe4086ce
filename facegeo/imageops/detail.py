"""Wavelet detail enhancement of a crop region (thesis Sec. 3.2.4): sharpen what warping blurred."""

from __future__ import annotations

import numpy as np

from ..validate import check_array

__all__ = ["enhance_details"]


def enhance_details(image, *, gain: float = 1.6, levels: int = 2, wavelet: str = "db2",
                    mask=None, feather: float = 3.0) -> np.ndarray:
    """Amplify the finest ``levels`` wavelet detail bands of the luminance by ``gain``.

    Works on the L channel of CIE Lab so colours do not shift.

    Parameters
    ----------
    image : (H, W, 3) uint8 RGB
    gain : float, >= 1 sharpens, 1 leaves the image unchanged
    mask : (H, W) bool, optional; enhancement applies inside it, feathered by ``feather`` px

    Returns
    -------
    (H, W, 3) uint8 RGB
    """
    import cv2
    import pywt

    img = check_array("image", image, (None, None, 3), np.uint8)
    lab = cv2.cvtColor(img, cv2.COLOR_RGB2LAB).astype(np.float64)
    lum = lab[..., 0]
    coeffs = pywt.wavedec2(lum, wavelet, level=levels, mode="symmetric")
    boosted = [coeffs[0]] + [tuple(gain * d for d in band) for band in coeffs[1:]]
    sharp = pywt.waverec2(boosted, wavelet, mode="symmetric")[: lum.shape[0], : lum.shape[1]]
    m = np.ones(lum.shape)
    if mask is not None:
        m = np.asarray(mask, dtype=np.float64)
        if feather > 0:
            m = cv2.GaussianBlur(m, (0, 0), feather)
        sharp = m * sharp + (1 - m) * lum
    lab[..., 0] = np.clip(sharp, 0, 255)
    out = cv2.cvtColor(np.round(lab).astype(np.uint8), cv2.COLOR_LAB2RGB)
    untouched = m < 1e-3  # the uint8 Lab round trip is lossy: keep those pixels bit-exact
    out[untouched] = img[untouched]
    return out
