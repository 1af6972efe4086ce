"""Facial parts as pixel masks from 68 landmarks: the user's selection for a crop region."""

from __future__ import annotations

import numpy as np

from ..errors import InputError, UnknownNameError
from ..validate import check_array, check_size

__all__ = ["PARTS", "part_mask", "click_mask", "selection_mask", "hull_mask"]

# part -> landmark index lists, each a closed polygon (0-based iBUG-68).
PARTS: dict[str, tuple[tuple[int, ...], ...]] = {
    "mouth": (tuple(range(48, 60)),),
    "left_eye": (tuple(range(42, 48)),),
    "right_eye": (tuple(range(36, 42)),),
    "eyes": (tuple(range(36, 42)), tuple(range(42, 48))),
    "left_brow": (tuple(range(22, 27)),),
    "right_brow": (tuple(range(17, 22)),),
    "brows": (tuple(range(17, 22)), tuple(range(22, 27))),
}


def part_mask(landmarks, part: str, size, *, grow: float = 0.15) -> np.ndarray:
    """``(H, W)`` bool mask of a facial part, grown by ``grow`` x the inter-ocular distance.

    Parameters
    ----------
    landmarks : (68, 2) float, pixels
    part : one of :data:`PARTS` (``mouth``, ``eyes``, ``left_eye``, ``right_eye``, ``brows``, ...)
    size : int or (H, W)
    """
    import cv2

    lm = check_array("landmarks", landmarks, (68, 2))
    h, w = check_size("size", size)
    if part not in PARTS:
        raise UnknownNameError(f"unknown part {part!r}; known: {', '.join(PARTS)}")
    iod = float(np.linalg.norm(lm[36] - lm[45]))
    mask = np.zeros((h, w), np.uint8)
    for poly in PARTS[part]:
        pts = np.round(lm[list(poly)]).astype(np.int32)
        if "brow" in part:  # brows are open curves: draw thick lines
            cv2.polylines(mask, [pts], False, 1, thickness=max(1, int(round(0.12 * iod))))
        else:
            cv2.fillPoly(mask, [pts], 1)
    r = int(round(grow * iod))
    if r > 0:
        mask = cv2.dilate(mask, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1)))
    out = mask.astype(bool)
    if not out.any():
        raise InputError(f"part {part!r} lies outside the {w}x{h} image")
    return out


def click_mask(point, size, *, radius: int = 4) -> np.ndarray:
    """``(H, W)`` bool disk of ``radius`` px around a clicked pixel ``(x, y)``."""
    import cv2

    h, w = check_size("size", size)
    x, y = (float(v) for v in point)
    if not (0 <= x < w and 0 <= y < h):
        raise InputError(f"clicked point ({x:g}, {y:g}) lies outside the {w}x{h} image")
    mask = np.zeros((h, w), np.uint8)
    cv2.circle(mask, (int(round(x)), int(round(y))), radius, 1, -1)
    return mask.astype(bool)


def selection_mask(part, landmarks, size) -> np.ndarray:
    """The user's selection as an ``(H, W)`` bool seed mask.

    Parameters
    ----------
    part : str | (x, y) | (H, W) bool
        A part name (:func:`part_mask`, grown by 0.05 x the inter-ocular distance), a clicked
        pixel (:func:`click_mask`), or a mask used as it is.
    landmarks : (68, 2) float, px
    size : (H, W)
    """
    if isinstance(part, str):
        return part_mask(landmarks, part, size, grow=0.05)
    arr = np.asarray(part)
    if arr.shape == (2,):
        return click_mask(arr, size)
    if arr.shape == tuple(size):
        if not arr.astype(bool).any():
            raise InputError("the selection mask is empty")
        return arr.astype(bool)
    raise InputError(f"part: expected a part name, an (x, y) click or a {tuple(size)} mask, got shape {arr.shape}")


def hull_mask(landmarks, size) -> np.ndarray:
    """``(H, W)`` uint8 mask (1 inside) of the convex hull of ``landmarks (k, 2)`` px (rounded)."""
    import cv2

    h, w = check_size("size", size)
    hull = cv2.convexHull(np.round(np.asarray(landmarks)).astype(np.int32))
    return cv2.fillConvexPoly(np.zeros((h, w), np.uint8), hull, 1)
