"""The 2D baseline alignment: a similarity from landmarks, refined by ECC on the images."""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from ..validate import check_array

__all__ = ["similarity_from_landmarks", "ecc_refine", "align_2d"]


def similarity_from_landmarks(source_landmarks, target_landmarks) -> np.ndarray:
    """``(2, 3)`` least-squares similarity mapping source points onto target points (Umeyama)."""
    src = check_array("source_landmarks", source_landmarks, (None, 2))
    dst = check_array("target_landmarks", target_landmarks, (len(src), 2))
    ms, md = src.mean(0), dst.mean(0)
    a, b = src - ms, dst - md
    u, s, vt = np.linalg.svd(b.T @ a)
    d = np.sign(np.linalg.det(u @ vt))
    r = u @ np.diag([1.0, d]) @ vt
    scale = (s * [1.0, d]).sum() / (a ** 2).sum()
    m = np.zeros((2, 3))
    m[:, :2] = scale * r
    m[:, 2] = md - scale * r @ ms
    return m


def ecc_refine(source, target, warp, *, mask=None, motion: str = "affine", iterations: int = 100,
               eps: float = 1e-5) -> np.ndarray:
    """Refine a ``(2, 3)`` warp (source -> target coordinates) by ECC maximisation (OpenCV).

    ``mask`` (H, W) bool on the target restricts the correlation (e.g. the face region). If ECC
    does not converge the start warp is returned unchanged.
    """
    import cv2

    modes = {"euclidean": cv2.MOTION_EUCLIDEAN, "affine": cv2.MOTION_AFFINE}
    if motion not in modes:
        raise InputError(f"motion must be one of {sorted(modes)}, got {motion!r}")
    gray = lambda im: cv2.cvtColor(im, cv2.COLOR_RGB2GRAY).astype(np.float32) / 255.0 if im.ndim == 3 else im.astype(np.float32)
    s, t = gray(np.asarray(source)), gray(np.asarray(target))
    # findTransformECC warps the input (source) onto the template (target) with the inverse map.
    inv = cv2.invertAffineTransform(np.asarray(warp, np.float64)).astype(np.float32)
    m = None if mask is None else np.asarray(mask, np.uint8)
    try:
        _, inv = cv2.findTransformECC(t, s, inv, modes[motion],
                                      (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, iterations, eps), m, 5)
    except cv2.error:
        return np.asarray(warp, np.float64)
    return cv2.invertAffineTransform(inv.astype(np.float64))


def align_2d(source, target, source_landmarks, target_landmarks, *, mask=None, refine: bool = True):
    """Warp ``source`` into ``target``'s frame: similarity from landmarks, then ECC.

    Returns
    -------
    warped : (H, W, 3) uint8, the source in the target's frame
    warp : (2, 3) float64, source -> target
    """
    import cv2

    warp = similarity_from_landmarks(source_landmarks, target_landmarks)
    if refine:
        warp = ecc_refine(source, target, warp, mask=mask)
    h, w = np.asarray(target).shape[:2]
    warped = cv2.warpAffine(np.asarray(source), warp, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return warped, warp
